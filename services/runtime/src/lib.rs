//! The aorta service runtime: everything a service binary needs around its pure library.
//!
//! * [`config`] — configuration from a TOML file, the environment and CLI flags, with the
//!   precedence *defaults < file < environment < flags*; unknown keys are errors naming the key.
//! * [`node`] — a zenoh session opened from that configuration (retrying with backoff while the
//!   router is unreachable), the service's liveliness token `alive/<service>`, link monitoring
//!   (`connected` / `disconnected`), and typed publishers, subscribers, queryables and queries that
//!   encode, decode and validate protobuf messages and count what they reject.
//! * [`files`] — private (0600) database files.
//! * [`shutdown`] — graceful shutdown on SIGINT / SIGTERM.
//! * [`stats`] — counters of received, rejected and published messages with rate-limited warnings.

pub mod config;
pub mod files;
pub mod node;
pub mod shm;
pub mod shutdown;
pub mod stats;

pub use config::{ConfigError, Mode, NoSettings, NodeArgs, NodeConfig, ServiceConfig};
pub use node::{AliveWatch, LinkState, Node, PendingQuery, QueryError, RuntimeError, Subscription, TypedPublisher};
pub use shutdown::Shutdown;
pub use stats::{NodeStats, TopicCounters, percentile};

/// Installs the `tracing` subscriber for a service process. `filter` is an `EnvFilter` directive
/// such as `info` or `aorta_runtime=debug,info`; `RUST_LOG`, when set, wins.
pub fn init_logging(filter: &str) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env()
        .or_else(|_| EnvFilter::try_new(filter))
        .unwrap_or_else(|_| EnvFilter::new("info"));
    // A second call (tests, in-process tools) keeps the first subscriber.
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_target(true).with_writer(std::io::stderr).try_init();
}

/// Wall-clock time in nanoseconds since the Unix epoch, for message headers.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}
