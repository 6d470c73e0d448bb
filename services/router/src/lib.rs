//! The aorta zenoh router: a zenoh session in router mode built from the same `zenoh` crate as
//! every service (no separately installed `zenohd`), configured from `deploy/router/*.json5`.
//!
//! Configuration: the json5 file named by `zenoh.config_file` (default: the embedded
//! [`LOOPBACK_JSON5`], i.e. `deploy/router/loopback.json5`) is the base; `zenoh.listen` /
//! `zenoh.connect` override its endpoints when non-empty, `zenoh.mode` is always `router`.

/// Access control with certificate common names as subjects.
pub mod acl;
/// The clinic CA and per-identity certificates (`aorta certs`).
pub mod certs;
pub mod service;

pub use service::{LOOPBACK_JSON5, default_config};

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "zenoh router";

#[cfg(test)]
mod tests {
    use super::*;
    use aorta_runtime::Mode;

    #[test]
    fn embedded_loopback_config_parses_and_is_a_loopback_router() {
        let c = zenoh::Config::from_json5(LOOPBACK_JSON5).expect("deploy/router/loopback.json5 parses");
        assert_eq!(c.get_json("mode").expect("mode"), "\"router\"");
        assert_eq!(c.get_json("scouting/multicast/enabled").expect("multicast"), "false");
        let listen = c.get_json("listen/endpoints").expect("listen");
        assert!(listen.contains("tcp/127.0.0.1:7447"), "{listen}");
    }

    #[test]
    fn defaults_listen_on_loopback_in_router_mode() {
        let c = default_config();
        assert_eq!(c.zenoh.mode, Mode::Router);
        assert!(c.zenoh.connect.is_empty());
        c.check().expect("valid");
    }
}
