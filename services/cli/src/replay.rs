//! `aorta replay FILE.mcap [--speed X]`: a recorded exam back on zenoh.

use std::path::PathBuf;
use std::process::ExitCode;

use aorta_runtime::{Node, NodeArgs, NodeConfig, Shutdown};

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The recording (written by `aorta recorder`).
    file: PathBuf,
    /// Playback speed (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    #[command(flatten)]
    node: NodeArgs,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let Some(config) = crate::services::load_config(NodeConfig::default(), &args.node)? else {
        return Ok(ExitCode::SUCCESS);
    };
    aorta_runtime::init_logging(&config.log.level);
    let rt = crate::services::runtime()?;
    rt.block_on(async move {
        let shutdown = Shutdown::with_signals()?;
        let node = Node::start("replay", &config, shutdown.clone()).await?;
        let counts = tokio::select! {
            r = aorta_recorder::service::replay(&args.file, args.speed, &node) => r.map_err(anyhow::Error::msg)?,
            _ = shutdown.wait() => anyhow::bail!("interrupted"),
        };
        node.close().await;
        println!(
            "{}",
            serde_json::json!({
                "file": args.file,
                "published": counts.published,
                "commands_skipped": counts.commands_skipped,
                "unknown_skipped": counts.unknown_skipped,
            })
        );
        Ok(ExitCode::SUCCESS)
    })
}
