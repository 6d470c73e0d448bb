//! Service configuration.
//!
//! Every service reads the same layout (`deploy/*/*.toml` are examples):
//!
//! ```toml
//! site = "local"            # key prefix aorta/<site>/<cell>/
//! cell = "cell0"
//!
//! [zenoh]
//! mode = "client"           # client | peer | router
//! connect = ["tcp/127.0.0.1:7447"]
//! listen = []
//! multicast_scouting = false
//! reconnect_initial_ms = 250
//! reconnect_max_ms = 4000
//! open_timeout_s = 0        # give up opening the session after this long (0: keep trying)
//! # config_file = "deploy/router/loopback.json5"   # optional zenoh json5 base
//!
//! [zenoh.tls]               # optional; needed for quic/ and tls/ endpoints
//! root_ca_certificate = "certs/ca.pem"
//! certificate = "certs/robot.pem"
//! private_key = "certs/robot.key"
//! mutual = true
//!
//! [log]
//! level = "info"            # tracing EnvFilter directive
//!
//! [service]                 # settings of this service only (none for skeletons)
//! ```
//!
//! **Precedence** (later wins): built-in defaults < the TOML file (`--config FILE` or
//! `AORTA_CONFIG`) < environment variables ([`ENV_VARS`]) < command-line flags (`--site`,
//! `--connect`, … and `--set path=value`). Unknown keys in the file, unknown `AORTA_*` variables and
//! unknown `--set` paths are errors that name the key.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Default router endpoint in loopback mode.
pub const LOOPBACK_ROUTER: &str = "tcp/127.0.0.1:7447";

/// Environment variables read by every service, with the config path each one sets.
/// List-valued paths take comma-separated values.
pub const ENV_VARS: &[(&str, &str)] = &[
    ("AORTA_SITE", "site"),
    ("AORTA_CELL", "cell"),
    ("AORTA_ZENOH_MODE", "zenoh.mode"),
    ("AORTA_ZENOH_CONNECT", "zenoh.connect"),
    ("AORTA_ZENOH_LISTEN", "zenoh.listen"),
    ("AORTA_ZENOH_CONFIG_FILE", "zenoh.config_file"),
    ("AORTA_LOG", "log.level"),
];

/// Environment variable naming the configuration file (same as `--config`).
pub const ENV_CONFIG_FILE: &str = "AORTA_CONFIG";

/// What went wrong while building the configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or has unknown / mistyped keys.
    #[error("config file {path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// The TOML error, which names the key and line.
        message: String,
    },
    /// An `AORTA_*` environment variable that no setting reads.
    #[error("unknown environment variable {0} (known: AORTA_CONFIG, {known})", known = ENV_VARS.iter().map(|(k, _)| *k).collect::<Vec<_>>().join(", "))]
    UnknownEnv(String),
    /// A `--set` argument that is not `path=value`.
    #[error("--set {0:?}: expected path=value, e.g. zenoh.mode=peer")]
    BadSet(String),
    /// After layering, a key is unknown or a value has the wrong type.
    #[error("{origin}: {message}")]
    Layer {
        /// Which layer: "environment" or "command line".
        origin: &'static str,
        /// The deserialisation error, which names the key.
        message: String,
    },
    /// A value is well-typed but not acceptable.
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

/// Zenoh session mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Connects to one router; all traffic goes through it (and its access control).
    Client,
    /// Talks to peers directly as well as to routers.
    Peer,
    /// A zenoh router.
    Router,
}

impl Mode {
    /// zenoh's name for the mode.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Client => "client",
            Mode::Peer => "peer",
            Mode::Router => "router",
        }
    }
}

/// Certificates for `quic/` and `tls/` endpoints (TLS 1.3 with rustls; zenoh's QUIC transport
/// takes the same files). Between hosts use `quic/`: zenoh 1.10.2's `tls/` link reads and
/// writes one rustls connection from two tasks at once (eclipse-zenoh/zenoh#2557), which fails
/// writes with "handshake not complete" and can crash the process (deploy/README.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsSettings {
    /// CA certificate (PEM) that signed every peer's certificate.
    pub root_ca_certificate: PathBuf,
    /// This node's certificate chain (PEM).
    pub certificate: PathBuf,
    /// This node's private key (PEM).
    pub private_key: PathBuf,
    /// Require and verify the other side's certificate (mutual TLS).
    #[serde(default = "yes")]
    pub mutual: bool,
}

fn yes() -> bool {
    true
}

/// How the node joins the zenoh network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSettings {
    /// Session mode.
    pub mode: Mode,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// UDP multicast scouting (off: deployments name their endpoints).
    pub multicast_scouting: bool,
    /// First wait before retrying an unreachable router, ms (doubles up to `reconnect_max_ms`).
    pub reconnect_initial_ms: u64,
    /// Longest wait between retries, ms.
    pub reconnect_max_ms: u64,
    /// Give up opening the session after this long, s; 0 keeps trying (services: the router
    /// may be restarting). Command-line tools default to 10 s, so that a router that is down
    /// or refuses sessions (it accepts at most `transport.unicast.max_sessions`) gives an error
    /// instead of a silent hang.
    pub open_timeout_s: f64,
    /// Optional zenoh json5 configuration used as the base; `mode` and `multicast_scouting` always
    /// override it, `connect` / `listen` override it when non-empty.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub config_file: Option<PathBuf>,
    /// Certificates, needed for `quic/` and `tls/` endpoints.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls: Option<TlsSettings>,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            mode: Mode::Client,
            connect: vec![LOOPBACK_ROUTER.to_owned()],
            listen: Vec::new(),
            multicast_scouting: false,
            reconnect_initial_ms: 250,
            reconnect_max_ms: 4000,
            open_timeout_s: 0.0,
            config_file: None,
            tls: None,
        }
    }
}

/// Logging.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogSettings {
    /// `tracing` EnvFilter directive.
    pub level: String,
}

impl Default for LogSettings {
    fn default() -> Self {
        Self { level: "info".to_owned() }
    }
}

/// Settings of a service that has none of its own; `[service]` must then be empty.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoSettings {}

/// The whole configuration of one service: the node part shared by every service plus the
/// service's own `[service]` table `S`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default, bound(deserialize = "S: Default + Deserialize<'de>"))]
pub struct ServiceConfig<S> {
    /// Site (clinic) name in key expressions.
    pub site: String,
    /// Cell (robot station) name in key expressions.
    pub cell: String,
    /// Zenoh session.
    pub zenoh: ZenohSettings,
    /// Logging.
    pub log: LogSettings,
    /// Settings of this service.
    pub service: S,
}

/// Configuration of a service without settings of its own.
pub type NodeConfig = ServiceConfig<NoSettings>;

impl<S: Default> Default for ServiceConfig<S> {
    fn default() -> Self {
        Self {
            site: aorta_proto::keys::DEFAULT_SITE.to_owned(),
            cell: aorta_proto::keys::DEFAULT_CELL.to_owned(),
            zenoh: ZenohSettings::default(),
            log: LogSettings::default(),
            service: S::default(),
        }
    }
}

/// Flags every service subcommand accepts.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct NodeArgs {
    /// TOML configuration file (also `AORTA_CONFIG`).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Site name (key prefix aorta/<site>/<cell>/).
    #[arg(long)]
    pub site: Option<String>,
    /// Cell name.
    #[arg(long)]
    pub cell: Option<String>,
    /// Zenoh mode.
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Log filter, e.g. debug or aorta_runtime=debug,info.
    #[arg(long, value_name = "FILTER")]
    pub log: Option<String>,
    /// Override any setting: --set zenoh.reconnect_max_ms=1000 (repeatable).
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub set: Vec<String>,
    /// Print the effective configuration (after every layer) as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
}

fn parse_file<S: DeserializeOwned + Default>(path: &Path) -> Result<toml::Table, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
    // Deserialising the file alone first gives errors with line numbers and key names.
    toml::from_str::<ServiceConfig<S>>(&text)
        .map_err(|e| ConfigError::File { path: path.to_owned(), message: e.to_string() })?;
    toml::from_str::<toml::Table>(&text)
        .map_err(|e| ConfigError::File { path: path.to_owned(), message: e.to_string() })
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Parses a raw override value: a TOML literal when it is one (`true`, `42`, `"x"`, `[..]`),
/// otherwise a plain string; list paths split on commas.
fn parse_value(raw: &str, list: bool) -> toml::Value {
    if list && !raw.trim_start().starts_with('[') {
        return toml::Value::Array(
            raw.split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .map(|s| toml::Value::String(s.to_owned()))
                .collect(),
        );
    }
    toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_owned()))
}

fn set_path(table: &mut toml::Table, path: &str, value: toml::Value) {
    let mut parts: Vec<&str> = path.split('.').collect();
    let last = parts.pop().unwrap_or_default();
    let mut t = table;
    for p in parts {
        let entry = t.entry(p.to_owned()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if !entry.is_table() {
            *entry = toml::Value::Table(toml::Table::new());
        }
        match entry {
            toml::Value::Table(inner) => t = inner,
            _ => return,
        }
    }
    t.insert(last.to_owned(), value);
}

fn is_list_path(path: &str) -> bool {
    matches!(path, "zenoh.connect" | "zenoh.listen")
}

fn deserialize_layer<S: DeserializeOwned + Default>(
    table: &toml::Table,
    origin: &'static str,
) -> Result<ServiceConfig<S>, ConfigError> {
    toml::Value::Table(table.clone())
        .try_into::<ServiceConfig<S>>()
        .map_err(|e| ConfigError::Layer { origin, message: e.to_string().trim().to_owned() })
}

impl<S> ServiceConfig<S>
where
    S: Serialize + DeserializeOwned + Default + Clone,
{
    /// Builds the effective configuration over `defaults`, reading the file named by `--config`
    /// or `AORTA_CONFIG`, the `AORTA_*` variables in `env`, and the flags in `args`.
    pub fn load(
        defaults: Self,
        args: &NodeArgs,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Self, ConfigError> {
        let env: Vec<(String, String)> = env.into_iter().filter(|(k, _)| k.starts_with("AORTA_")).collect();
        let mut table = toml::Table::try_from(&defaults).map_err(|e| ConfigError::Invalid(e.to_string()))?;

        let file = args
            .config
            .clone()
            .or_else(|| env.iter().find(|(k, _)| k == ENV_CONFIG_FILE).map(|(_, v)| PathBuf::from(v)));
        if let Some(path) = file {
            merge(&mut table, parse_file::<S>(&path)?);
        }

        for (key, value) in &env {
            if key == ENV_CONFIG_FILE {
                continue;
            }
            let Some((_, path)) = ENV_VARS.iter().find(|(k, _)| k == key) else {
                return Err(ConfigError::UnknownEnv(key.clone()));
            };
            set_path(&mut table, path, parse_value(value, is_list_path(path)));
        }
        deserialize_layer::<S>(&table, "environment")?;

        let mut flags: Vec<(String, toml::Value)> = Vec::new();
        if let Some(v) = &args.site {
            flags.push(("site".into(), toml::Value::String(v.clone())));
        }
        if let Some(v) = &args.cell {
            flags.push(("cell".into(), toml::Value::String(v.clone())));
        }
        if let Some(m) = args.mode {
            flags.push(("zenoh.mode".into(), toml::Value::String(m.as_str().into())));
        }
        if !args.connect.is_empty() {
            flags.push(("zenoh.connect".into(), parse_value(&args.connect.join(","), true)));
        }
        if !args.listen.is_empty() {
            flags.push(("zenoh.listen".into(), parse_value(&args.listen.join(","), true)));
        }
        if let Some(v) = &args.log {
            flags.push(("log.level".into(), toml::Value::String(v.clone())));
        }
        for s in &args.set {
            let (path, raw) = s.split_once('=').ok_or_else(|| ConfigError::BadSet(s.clone()))?;
            let path = path.trim();
            if path.is_empty() || path.split('.').any(str::is_empty) {
                return Err(ConfigError::BadSet(s.clone()));
            }
            flags.push((path.to_owned(), parse_value(raw.trim(), is_list_path(path))));
        }
        for (path, value) in flags {
            set_path(&mut table, &path, value);
        }
        let cfg = deserialize_layer::<S>(&table, "command line")?;
        cfg.check()?;
        Ok(cfg)
    }

    /// A configuration from TOML text alone (missing keys take their defaults), checked; for
    /// embedders such as the C shim that have no command line. Errors name the key.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Layer {
            origin: "configuration string",
            message: e.to_string().trim().to_owned(),
        })?;
        cfg.check()?;
        Ok(cfg)
    }

    /// Checks values that are well-typed but unusable.
    pub fn check(&self) -> Result<(), ConfigError> {
        aorta_proto::KeySpace::new(&self.site, &self.cell).map_err(|e| ConfigError::Invalid(e.to_string()))?;
        let z = &self.zenoh;
        for e in z.connect.iter().chain(&z.listen) {
            if !e.contains('/') {
                return Err(ConfigError::Invalid(format!(
                    "zenoh endpoint {e:?} has no protocol: write e.g. tcp/127.0.0.1:7447"
                )));
            }
            if (e.starts_with("tls/") || e.starts_with("quic/")) && z.tls.is_none() {
                return Err(ConfigError::Invalid(format!("zenoh endpoint {e:?} needs a [zenoh.tls] section")));
            }
        }
        if z.mode == Mode::Client && z.connect.is_empty() && !z.multicast_scouting {
            return Err(ConfigError::Invalid(
                "zenoh.mode = \"client\" needs zenoh.connect (or multicast_scouting = true)".into(),
            ));
        }
        if z.reconnect_initial_ms == 0 || z.reconnect_max_ms < z.reconnect_initial_ms {
            return Err(ConfigError::Invalid(
                "zenoh.reconnect_initial_ms must be > 0 and ≤ zenoh.reconnect_max_ms".into(),
            ));
        }
        if !(z.open_timeout_s.is_finite() && (0.0..=86_400.0).contains(&z.open_timeout_s)) {
            return Err(ConfigError::Invalid(format!(
                "zenoh.open_timeout_s = {} must be within [0, 86400] s (0: keep trying)",
                z.open_timeout_s
            )));
        }
        Ok(())
    }

    /// The effective configuration as TOML (for `--print-config`).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot render configuration: {e}\n"))
    }

    /// The key space `aorta/<site>/<cell>`.
    pub fn keys(&self) -> aorta_proto::KeySpace {
        // `check` ran in `load`; a hand-built config with bad names falls back to the defaults'
        // shape only through this error path, so report it instead of guessing.
        aorta_proto::KeySpace::new(&self.site, &self.cell).unwrap_or_default()
    }

    /// The zenoh configuration these settings describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, ConfigError> {
        self.zenoh_config_over(None)
    }

    /// The zenoh configuration these settings describe, over `base` when `zenoh.config_file` is
    /// not set (a service's embedded default), else over that file.
    pub fn zenoh_config_over(&self, base: Option<zenoh::Config>) -> Result<zenoh::Config, ConfigError> {
        let z = &self.zenoh;
        let has_base = z.config_file.is_some() || base.is_some();
        let mut c = match (&z.config_file, base) {
            (Some(path), _) => zenoh::Config::from_file(path)
                .map_err(|e| ConfigError::File { path: path.clone(), message: e.to_string() })?,
            (None, Some(base)) => base,
            (None, None) => zenoh::Config::default(),
        };
        let set = |c: &mut zenoh::Config, key: &str, json: String| {
            c.insert_json5(key, &json).map_err(|e| ConfigError::Invalid(format!("zenoh setting {key} = {json}: {e}")))
        };
        set(&mut c, "mode", json(&z.mode.as_str()))?;
        set(&mut c, "scouting/multicast/enabled", json(&z.multicast_scouting))?;
        if !z.connect.is_empty() {
            set(&mut c, "connect/endpoints", json(&z.connect))?;
        }
        if !z.listen.is_empty() {
            set(&mut c, "listen/endpoints", json(&z.listen))?;
        } else if !has_base && z.mode != Mode::Router {
            // Clients and peers accept no inbound links unless asked to.
            set(&mut c, "listen/endpoints", "[]".to_owned())?;
        }
        let retry = format!(
            "{{ period_init_ms: {}, period_max_ms: {}, period_increase_factor: 2 }}",
            z.reconnect_initial_ms, z.reconnect_max_ms
        );
        set(&mut c, "connect/retry", retry)?;
        if let Some(tls) = &z.tls {
            let path = |p: &Path| json(&p.display().to_string());
            set(&mut c, "transport/link/tls/root_ca_certificate", path(&tls.root_ca_certificate))?;
            set(&mut c, "transport/link/tls/listen_certificate", path(&tls.certificate))?;
            set(&mut c, "transport/link/tls/listen_private_key", path(&tls.private_key))?;
            set(&mut c, "transport/link/tls/connect_certificate", path(&tls.certificate))?;
            set(&mut c, "transport/link/tls/connect_private_key", path(&tls.private_key))?;
            set(&mut c, "transport/link/tls/enable_mtls", json(&tls.mutual))?;
        }
        Ok(c)
    }
}

/// JSON text of a value, for `zenoh::Config::insert_json5`.
fn json<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Demo {
        rate_hz: f64,
    }

    fn env(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs.iter().map(|(k, v)| ((*k).to_owned(), (*v).to_owned())).collect()
    }

    fn file(text: &str) -> tempfile::NamedTempFile {
        let f = tempfile::NamedTempFile::new().expect("temp file");
        std::fs::write(f.path(), text).expect("write");
        f
    }

    #[test]
    fn defaults_are_loopback_client_without_multicast() {
        let c = NodeConfig::load(NodeConfig::default(), &NodeArgs::default(), env(&[])).expect("load");
        assert_eq!(c.zenoh.mode, Mode::Client);
        assert_eq!(c.zenoh.connect, vec![LOOPBACK_ROUTER]);
        assert!(!c.zenoh.multicast_scouting);
        assert_eq!(c.keys().prefix(), "aorta/local/cell0");
    }

    #[test]
    fn precedence_is_defaults_file_env_flags() {
        let f = file("site = \"fromfile\"\ncell = \"c1\"\n[service]\nrate_hz = 5.0\n[log]\nlevel = \"debug\"\n");
        let args = NodeArgs { config: Some(f.path().into()), ..Default::default() };
        let c = ServiceConfig::<Demo>::load(Default::default(), &args, env(&[])).expect("load");
        assert_eq!((c.site.as_str(), c.cell.as_str(), c.service.rate_hz), ("fromfile", "c1", 5.0));

        let e = env(&[("AORTA_SITE", "fromenv"), ("AORTA_ZENOH_CONNECT", "tcp/127.0.0.1:1,tcp/127.0.0.1:2")]);
        let c = ServiceConfig::<Demo>::load(Default::default(), &args, e.clone()).expect("load");
        assert_eq!(c.site, "fromenv");
        assert_eq!(c.zenoh.connect, vec!["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]);
        assert_eq!(c.log.level, "debug", "file value kept where env is silent");

        let args = NodeArgs {
            site: Some("fromflag".into()),
            set: vec!["service.rate_hz=66".into(), "zenoh.mode=peer".into()],
            ..args
        };
        let c = ServiceConfig::<Demo>::load(Default::default(), &args, e).expect("load");
        assert_eq!(c.site, "fromflag");
        assert_eq!(c.service.rate_hz, 66.0);
        assert_eq!(c.zenoh.mode, Mode::Peer);
    }

    #[test]
    fn unknown_file_key_is_named() {
        let f = file("[zenoh]\nmdoe = \"peer\"\n");
        let args = NodeArgs { config: Some(f.path().into()), ..Default::default() };
        let e = NodeConfig::load(NodeConfig::default(), &args, env(&[])).unwrap_err().to_string();
        assert!(e.contains("mdoe"), "{e}");
        assert!(e.contains(&f.path().display().to_string()), "{e}");

        let f = file("[service]\nrate_hz = 1.0\n");
        let args = NodeArgs { config: Some(f.path().into()), ..Default::default() };
        let e = NodeConfig::load(NodeConfig::default(), &args, env(&[])).unwrap_err().to_string();
        assert!(e.contains("rate_hz"), "a skeleton's [service] takes no keys: {e}");
    }

    #[test]
    fn wrong_types_and_bad_values_are_named() {
        let f = file("[zenoh]\nmode = \"satellite\"\n");
        let args = NodeArgs { config: Some(f.path().into()), ..Default::default() };
        let e = NodeConfig::load(NodeConfig::default(), &args, env(&[])).unwrap_err().to_string();
        assert!(e.contains("satellite"), "{e}");

        let e = NodeConfig::load(NodeConfig::default(), &NodeArgs::default(), env(&[("AORTA_SITE", "a/b")]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("site"), "{e}");

        let args = NodeArgs { connect: vec!["127.0.0.1:7447".into()], ..Default::default() };
        let e = NodeConfig::load(NodeConfig::default(), &args, env(&[])).unwrap_err().to_string();
        assert!(e.contains("no protocol"), "{e}");
    }

    #[test]
    fn unknown_env_and_set_paths_are_named() {
        let e = NodeConfig::load(NodeConfig::default(), &NodeArgs::default(), env(&[("AORTA_ZENOH_MDOE", "peer")]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("AORTA_ZENOH_MDOE"), "{e}");
        let args = NodeArgs { set: vec!["zenoh.bogus=1".into()], ..Default::default() };
        let e = NodeConfig::load(NodeConfig::default(), &args, env(&[])).unwrap_err().to_string();
        assert!(e.contains("bogus"), "{e}");
        let args = NodeArgs { set: vec!["novalue".into()], ..Default::default() };
        assert!(matches!(NodeConfig::load(NodeConfig::default(), &args, env(&[])), Err(ConfigError::BadSet(_))));
    }

    #[test]
    fn unreadable_or_broken_file_is_reported() {
        let args = NodeArgs { config: Some("/nonexistent/aorta.toml".into()), ..Default::default() };
        let e = NodeConfig::load(NodeConfig::default(), &args, env(&[])).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/aorta.toml"), "{e}");
        let f = file("site = \n");
        let args = NodeArgs { config: Some(f.path().into()), ..Default::default() };
        assert!(matches!(NodeConfig::load(NodeConfig::default(), &args, env(&[])), Err(ConfigError::File { .. })));
    }

    #[test]
    fn print_config_round_trips() {
        let c = ServiceConfig::<Demo> { site: "s1".into(), ..Default::default() };
        let text = c.to_toml();
        let back: ServiceConfig<Demo> = toml::from_str(&text).expect("parse");
        assert_eq!(back, c);
    }

    #[test]
    fn zenoh_config_applies_settings() {
        let c = NodeConfig::default().zenoh_config().expect("zenoh config");
        let mode = c.get_json("mode").expect("mode");
        assert_eq!(mode, "\"client\"");
        let mc = c.get_json("scouting/multicast/enabled").expect("multicast");
        assert_eq!(mc, "false");
        assert!(c.get_json("connect/endpoints").expect("connect").contains("127.0.0.1:7447"));
    }
}
