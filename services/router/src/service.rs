//! The `aorta router` process.

use aorta_runtime::{ConfigError, Mode, Node, RuntimeError, ServiceConfig, Shutdown};
use serde::{Deserialize, Serialize};

/// `deploy/router/loopback.json5`, the default router configuration.
pub const LOOPBACK_JSON5: &str = include_str!("../../../deploy/router/loopback.json5");

/// Default configuration of `aorta router`: router mode, listening on the loopback endpoint.
pub fn default_config() -> ServiceConfig<Settings> {
    let mut c = ServiceConfig::<Settings>::default();
    c.zenoh.mode = Mode::Router;
    c.zenoh.connect.clear();
    c.zenoh.listen = vec![aorta_runtime::config::LOOPBACK_ROUTER.to_owned()];
    c
}

/// Liveliness name of the router (`alive/router`).
pub const NAME: &str = "router";

/// Settings of the router's `[service]` table.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Enforce [`crate::acl::access_control`] for this router's cell: default deny, grants by
    /// the clients' certificate common names. Needs `quic/` (or `tls/`) listen endpoints only and
    /// mutual TLS (`[zenoh.tls] mutual = true`), or a client without a certificate would be "anyone".
    pub access_control: bool,
}

impl Settings {
    /// Checks the settings against the node part of the configuration.
    pub fn check(&self, config: &ServiceConfig<Settings>) -> Result<(), ConfigError> {
        if !self.access_control {
            return Ok(());
        }
        let z = &config.zenoh;
        if !z.tls.as_ref().is_some_and(|t| t.mutual) {
            return Err(ConfigError::Invalid(
                "service.access_control needs [zenoh.tls] with mutual = true (subjects are certificate common names)"
                    .to_owned(),
            ));
        }
        if z.listen.is_empty() {
            return Err(ConfigError::Invalid(
                "service.access_control needs explicit quic/ or tls/ listen endpoints (zenoh.listen)".to_owned(),
            ));
        }
        if let Some(e) = z.listen.iter().find(|e| !(e.starts_with("quic/") || e.starts_with("tls/"))) {
            return Err(ConfigError::Invalid(format!(
                "service.access_control: listen endpoint {e:?} is neither quic/ nor tls/ (clients there would have no identity)"
            )));
        }
        Ok(())
    }
}

/// The zenoh configuration of the router: the json5 base (`zenoh.config_file`, else the
/// embedded loopback file), the settings over it, and the access control when enabled.
pub fn zenoh_config(config: &ServiceConfig<Settings>) -> Result<zenoh::Config, ConfigError> {
    config.service.check(config)?;
    let mut config = config.clone();
    config.zenoh.mode = Mode::Router;
    let base = match config.zenoh.config_file.take() {
        Some(path) => zenoh::Config::from_file(&path)
            .map_err(|e| ConfigError::File { path: path.clone(), message: e.to_string() })?,
        None => zenoh::Config::from_json5(LOOPBACK_JSON5)
            .map_err(|e| ConfigError::Invalid(format!("embedded loopback.json5: {e}")))?,
    };
    let mut c = config.zenoh_config_over(Some(base))?;
    if config.service.access_control {
        let acl = crate::acl::access_control(&config.keys());
        c.insert_json5("access_control", &acl.to_string())
            .map_err(|e| ConfigError::Invalid(format!("access_control: {e}")))?;
    }
    Ok(c)
}

/// Runs the router until `shutdown`.
pub async fn run(mut config: ServiceConfig<Settings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    config.zenoh.mode = Mode::Router;
    let zconfig = zenoh_config(&config)?;
    let file = config.zenoh.config_file.take();
    let node = Node::start_with_base(NAME, &config, Some(zconfig), shutdown.clone()).await?;
    tracing::info!(
        listen = ?config.zenoh.listen,
        config_file = ?file,
        access_control = config.service.access_control,
        "router listening"
    );
    shutdown.wait().await;
    node.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use aorta_runtime::config::TlsSettings;

    fn acl_config(listen: &[&str], mutual: bool) -> ServiceConfig<Settings> {
        let mut c = default_config();
        c.service.access_control = true;
        c.zenoh.listen = listen.iter().map(|s| (*s).to_owned()).collect();
        c.zenoh.tls = Some(TlsSettings {
            root_ca_certificate: "certs/ca.pem".into(),
            certificate: "certs/router.pem".into(),
            private_key: "certs/router.key".into(),
            mutual,
        });
        c
    }

    #[test]
    fn access_control_needs_mutual_tls_on_every_listen_endpoint() {
        let err = |c: &ServiceConfig<Settings>| zenoh_config(c).expect_err("refused").to_string();
        assert!(err(&acl_config(&["tls/0.0.0.0:7447"], false)).contains("mutual = true"));
        assert!(err(&acl_config(&["tls/0.0.0.0:7447", "tcp/127.0.0.1:7447"], true)).contains("\"tcp/127.0.0.1:7447\""));
        let mut no_tls = acl_config(&["tls/0.0.0.0:7447"], true);
        no_tls.zenoh.tls = None;
        assert!(err(&no_tls).contains("[zenoh.tls]"));
        assert!(err(&acl_config(&["quic/0.0.0.0:7447", "udp/0.0.0.0:7448"], true)).contains("\"udp/0.0.0.0:7448\""));
        zenoh_config(&acl_config(&["quic/0.0.0.0:7447", "tls/0.0.0.0:7448"], true))
            .expect("QUIC and TLS both carry identities");
        let ok = zenoh_config(&acl_config(&["tls/0.0.0.0:7447"], true)).expect("valid");
        assert_eq!(ok.get_json("access_control/enabled").expect("acl"), "true");
        assert_eq!(ok.get_json("access_control/default_permission").expect("acl"), "\"deny\"");
        // Loopback: no access control unless asked for.
        let plain = zenoh_config(&default_config()).expect("loopback");
        assert_ne!(plain.get_json("access_control/enabled").unwrap_or_default(), "true");
    }
}
