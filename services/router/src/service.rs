//! The `aorta router` process.

use aorta_runtime::{Mode, NoSettings, Node, RuntimeError, ServiceConfig, Shutdown};

/// Liveliness name of the router (`alive/router`).
pub const NAME: &str = "router";

/// Settings of the `[service]` table (none).
pub type Settings = NoSettings;

/// Runs the router until `shutdown`.
pub async fn run(mut config: ServiceConfig<Settings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    config.zenoh.mode = Mode::Router;
    let base = match &config.zenoh.config_file {
        Some(_) => None,
        None => Some(
            zenoh::Config::from_json5(crate::LOOPBACK_JSON5)
                .map_err(|e| RuntimeError::Zenoh(format!("embedded loopback.json5: {e}")))?,
        ),
    };
    let node = Node::start_with_base(NAME, &config, base, shutdown.clone()).await?;
    tracing::info!(listen = ?config.zenoh.listen, config_file = ?config.zenoh.config_file, "router listening");
    shutdown.wait().await;
    node.close().await;
    Ok(())
}
