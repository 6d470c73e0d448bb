//! Running one service process: configuration layers, logging, signals, the service's `run`.

use std::process::ExitCode;

use anyhow::Context;
use aorta_runtime::{NodeArgs, RuntimeError, ServiceConfig, Shutdown};

/// The services `aorta up` starts after the router, in start order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Service {
    Robot,
    Perception,
    Planner,
    Mpc,
    Tracker,
    Gateway,
    Recorder,
}

impl Service {
    pub const ALL: [Service; 7] = [
        Service::Robot,
        Service::Perception,
        Service::Mpc,
        Service::Tracker,
        Service::Planner,
        Service::Recorder,
        Service::Gateway,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Service::Robot => aorta_robot::service::NAME,
            Service::Perception => aorta_perception::service::NAME,
            Service::Planner => aorta_planner::service::NAME,
            Service::Mpc => aorta_mpc::service::NAME,
            Service::Tracker => aorta_tracker::service::NAME,
            Service::Gateway => aorta_gateway::service::NAME,
            Service::Recorder => aorta_recorder::service::NAME,
        }
    }

    pub fn status(self) -> &'static str {
        match self {
            Service::Robot => aorta_robot::STATUS,
            Service::Perception => aorta_perception::STATUS,
            Service::Planner => aorta_planner::STATUS,
            Service::Mpc => aorta_mpc::STATUS,
            Service::Tracker => aorta_tracker::STATUS,
            Service::Gateway => aorta_gateway::STATUS,
            Service::Recorder => aorta_recorder::STATUS,
        }
    }
}

/// The log filter of command-line tools: warnings, without zenoh's per-attempt transport
/// errors while it cannot open a session (the tool's own error says why, once).
pub const TOOL_LOG: &str = "warn,zenoh=error,zenoh_transport=off";

/// How long a command-line tool tries to open its zenoh session before it says why it cannot,
/// s (`zenoh.open_timeout_s`; services keep trying).
pub const TOOL_OPEN_TIMEOUT_S: f64 = 10.0;

/// The defaults of a command-line tool's node: those of a service, but giving up opening the
/// session after [`TOOL_OPEN_TIMEOUT_S`].
pub fn tool_defaults() -> aorta_runtime::NodeConfig {
    let mut c = aorta_runtime::NodeConfig::default();
    c.zenoh.open_timeout_s = TOOL_OPEN_TIMEOUT_S;
    c
}

/// Loads the layered configuration; `Ok(None)` when `--print-config` printed it.
pub fn load_config<S>(defaults: ServiceConfig<S>, args: &NodeArgs) -> anyhow::Result<Option<ServiceConfig<S>>>
where
    S: serde::Serialize + serde::de::DeserializeOwned + Default + Clone,
{
    let config = ServiceConfig::<S>::load(defaults, args, std::env::vars())?;
    if args.print_config {
        print!("{}", config.to_toml());
        return Ok(None);
    }
    Ok(Some(config))
}

pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("cannot start the async runtime")
}

fn serve<S>(
    name: &str,
    config: ServiceConfig<S>,
    body: impl AsyncFnOnce(ServiceConfig<S>, Shutdown) -> Result<(), RuntimeError>,
) -> anyhow::Result<ExitCode> {
    aorta_runtime::init_logging(&config.log.level);
    let rt = runtime()?;
    rt.block_on(async move {
        let shutdown = Shutdown::with_signals().context("cannot install signal handlers")?;
        match body(config, shutdown).await {
            Ok(()) | Err(RuntimeError::ShutDown) => Ok(ExitCode::SUCCESS),
            Err(e) => Err(anyhow::Error::new(e).context(format!("{name} failed"))),
        }
    })
}

/// Loads `S`'s layered configuration and serves `body` with it.
fn run_with<S>(
    name: &str,
    args: &NodeArgs,
    body: impl AsyncFnOnce(ServiceConfig<S>, Shutdown) -> Result<(), RuntimeError>,
) -> anyhow::Result<ExitCode>
where
    S: serde::Serialize + serde::de::DeserializeOwned + Default + Clone,
{
    let Some(config) = load_config(ServiceConfig::<S>::default(), args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    serve(name, config, body)
}

/// The planner's picture of an exam's best frame: the perception overlay, as PNG.
fn best_frame_png(f: &aorta_proto::v1::UltrasoundFrame, m: &aorta_proto::v1::AortaMeasurement) -> Option<Vec<u8>> {
    let (w, h) = (f.width as usize, f.height as usize);
    if f.pixels.len() != w * h {
        return None;
    }
    let p = |p: &Option<aorta_proto::v1::Point2>| p.as_ref().map_or([0.0; 2], |p| [p.x, p.y]);
    let meas = aorta_perception::segment::Measurement {
        detected: m.detected,
        center_px: p(&m.center_px),
        center_mm: p(&m.center_mm),
        offset_mm: p(&m.offset_mm),
        mec_diameter_mm: m.mec_diameter_mm,
        ellipse_major_mm: m.ellipse_major_mm,
        minor_diameter_mm: m.minor_diameter_mm,
        ellipse_angle_rad: m.ellipse_angle_rad,
        confidence: m.confidence,
        area_px: 0.0,
    };
    aorta_perception::overlay::preview(&f.pixels, w, h, f.mm_per_px, &meas).png().ok()
}

/// `aorta sim scanner`.
pub fn run_scanner(args: &NodeArgs) -> anyhow::Result<ExitCode> {
    run_with(aorta_sim::service::NAME, args, aorta_sim::service::run)
}

pub fn run(service: Service, args: NodeArgs) -> anyhow::Result<ExitCode> {
    let name = service.name();
    match service {
        Service::Robot => run_with(name, &args, aorta_robot::service::run),
        Service::Perception => run_with(name, &args, aorta_perception::service::run),
        Service::Planner => run_with(name, &args, async |c, s| aorta_planner::service::run(c, s, best_frame_png).await),
        Service::Mpc => run_with(name, &args, aorta_mpc::service::run),
        Service::Tracker => run_with(name, &args, aorta_tracker::service::run),
        Service::Gateway => run_with(name, &args, aorta_gateway::service::run),
        Service::Recorder => run_with(name, &args, aorta_recorder::service::run),
    }
}

pub fn run_router(args: NodeArgs) -> anyhow::Result<ExitCode> {
    let Some(config) = load_config(aorta_router::default_config(), &args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    serve(aorta_router::service::NAME, config, aorta_router::service::run)
}
