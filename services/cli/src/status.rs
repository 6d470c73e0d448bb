//! `aorta status`: the services whose liveliness token is visible on the zenoh network.
//!
//! With `--expect SERVICE` it is a health check (a container's `HEALTHCHECK`, a monitoring
//! probe): exit status 1, naming what is missing, unless every expected service of this cell has
//! its token.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use aorta_proto::KeySpace;
use aorta_runtime::NodeArgs;

#[derive(clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    node: NodeArgs,
    /// Every site and cell, not only this one.
    #[arg(long)]
    all: bool,
    /// How long to collect answers, ms.
    #[arg(long, default_value_t = 1000)]
    timeout_ms: u64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Exit with status 1 unless this service of this cell is alive (repeatable): a health check.
    #[arg(long, value_name = "SERVICE")]
    expect: Vec<String>,
}

pub fn run(args: StatusArgs) -> anyhow::Result<ExitCode> {
    let Some(config) = crate::services::load_config(crate::services::tool_defaults(), &args.node)? else {
        return Ok(ExitCode::SUCCESS);
    };
    aorta_runtime::init_logging(crate::services::TOOL_LOG);
    let rt = crate::services::runtime()?;
    rt.block_on(async move {
        let zconfig = config.zenoh_config()?;
        let t = config.zenoh.open_timeout_s;
        let limit = Duration::from_secs_f64(if t > 0.0 { t } else { 86_400.0 });
        let session = tokio::time::timeout(limit, zenoh::open(zconfig))
            .await
            .map_err(|_| {
                anyhow::anyhow!(
                    "no answer within {:.0} s: is the router running, and does it accept another session? \
                     (it accepts at most transport.unicast.max_sessions)",
                    limit.as_secs_f64()
                )
            })
            .and_then(|r| {
                r.map_err(|e| {
                    anyhow::anyhow!(
                        "{e}: is the router running, and does it accept another session? (it accepts at most \
                         transport.unicast.max_sessions)"
                    )
                })
            })
            .with_context(|| format!("cannot reach the zenoh network at {:?}", config.zenoh.connect))?;
        let selector = if args.all { KeySpace::alive_everywhere() } else { config.keys().alive_all() };
        let tokens =
            aorta_runtime::node::alive_tokens(&session, &selector, Duration::from_millis(args.timeout_ms)).await?;
        let _ = session.close().await;
        let here = (config.site.as_str(), config.cell.as_str());
        let missing: Vec<&str> = args
            .expect
            .iter()
            .map(String::as_str)
            .filter(|e| {
                !tokens.iter().any(|(site, cell, service)| (site.as_str(), cell.as_str()) == here && service == e)
            })
            .collect();
        if args.json {
            let list: Vec<_> = tokens
                .iter()
                .map(|(site, cell, service)| serde_json::json!({"site": site, "cell": cell, "service": service}))
                .collect();
            println!("{}", serde_json::to_string_pretty(&list)?);
        } else if tokens.is_empty() {
            println!("no live services under {selector}");
        } else {
            println!("{:<10} {:<10} SERVICE", "SITE", "CELL");
            for (site, cell, service) in &tokens {
                println!("{site:<10} {cell:<10} {service}");
            }
        }
        if missing.is_empty() {
            Ok(ExitCode::SUCCESS)
        } else {
            eprintln!(
                "not alive in {}/{} (no liveliness token within {} ms): {}",
                here.0,
                here.1,
                args.timeout_ms,
                missing.join(", ")
            );
            Ok(ExitCode::FAILURE)
        }
    })
}
