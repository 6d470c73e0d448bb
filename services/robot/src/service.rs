//! The `aorta robot` process.

use aorta_runtime::{NoSettings, RuntimeError, ServiceConfig, Shutdown};

/// Liveliness name of this service (`alive/robot`).
pub const NAME: &str = "robot";

/// Settings of the `[service]` table (none yet).
pub type Settings = NoSettings;

/// Runs the service until `shutdown`.
pub async fn run(config: ServiceConfig<Settings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    aorta_runtime::run_skeleton(NAME, crate::STATUS, &config, shutdown).await
}
