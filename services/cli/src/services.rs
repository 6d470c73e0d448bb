//! Running one service process: configuration layers, logging, signals, the service's `run`.

use std::process::ExitCode;

use anyhow::Context;
use aorta_runtime::{NodeArgs, NodeConfig, RuntimeError, ServiceConfig, Shutdown};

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

    async fn serve(self, config: NodeConfig, shutdown: Shutdown) -> Result<(), RuntimeError> {
        match self {
            Service::Robot => {
                let ServiceConfig { site, cell, zenoh, log, .. } = config;
                let config =
                    ServiceConfig { site, cell, zenoh, log, service: aorta_robot::service::Settings::default() };
                aorta_robot::service::run(config, shutdown).await
            }
            Service::Perception => {
                let ServiceConfig { site, cell, zenoh, log, .. } = config;
                let service = aorta_perception::service::Settings::default();
                aorta_perception::service::run(ServiceConfig { site, cell, zenoh, log, service }, shutdown).await
            }
            Service::Planner => {
                let ServiceConfig { site, cell, zenoh, log, .. } = config;
                let service = aorta_planner::service::Settings::default();
                aorta_planner::service::run(ServiceConfig { site, cell, zenoh, log, service }, shutdown).await
            }
            Service::Mpc => {
                let ServiceConfig { site, cell, zenoh, log, .. } = config;
                let service = aorta_mpc::service::Settings::default();
                aorta_mpc::service::run(ServiceConfig { site, cell, zenoh, log, service }, shutdown).await
            }
            Service::Tracker => {
                let ServiceConfig { site, cell, zenoh, log, .. } = config;
                let service = aorta_tracker::service::Settings::default();
                aorta_tracker::service::run(ServiceConfig { site, cell, zenoh, log, service }, shutdown).await
            }
            Service::Gateway => aorta_gateway::service::run(config, shutdown).await,
            Service::Recorder => {
                let ServiceConfig { site, cell, zenoh, log, .. } = config;
                let service = aorta_recorder::service::Settings::default();
                aorta_recorder::service::run(ServiceConfig { site, cell, zenoh, log, service }, shutdown).await
            }
        }
    }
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

pub fn run(service: Service, args: NodeArgs) -> anyhow::Result<ExitCode> {
    if service == Service::Robot {
        let Some(config) = load_config(ServiceConfig::<aorta_robot::service::Settings>::default(), &args)? else {
            return Ok(ExitCode::SUCCESS);
        };
        return serve(service.name(), config, aorta_robot::service::run);
    }
    if service == Service::Perception {
        let defaults = ServiceConfig::<aorta_perception::service::Settings>::default();
        let Some(config) = load_config(defaults, &args)? else {
            return Ok(ExitCode::SUCCESS);
        };
        return serve(service.name(), config, aorta_perception::service::run);
    }
    if service == Service::Planner {
        let defaults = ServiceConfig::<aorta_planner::service::Settings>::default();
        let Some(config) = load_config(defaults, &args)? else {
            return Ok(ExitCode::SUCCESS);
        };
        return serve(service.name(), config, aorta_planner::service::run);
    }
    if service == Service::Recorder {
        let defaults = ServiceConfig::<aorta_recorder::service::Settings>::default();
        let Some(config) = load_config(defaults, &args)? else {
            return Ok(ExitCode::SUCCESS);
        };
        return serve(service.name(), config, aorta_recorder::service::run);
    }
    if service == Service::Mpc {
        let defaults = ServiceConfig::<aorta_mpc::service::Settings>::default();
        let Some(config) = load_config(defaults, &args)? else {
            return Ok(ExitCode::SUCCESS);
        };
        return serve(service.name(), config, aorta_mpc::service::run);
    }
    if service == Service::Tracker {
        let defaults = ServiceConfig::<aorta_tracker::service::Settings>::default();
        let Some(config) = load_config(defaults, &args)? else {
            return Ok(ExitCode::SUCCESS);
        };
        return serve(service.name(), config, aorta_tracker::service::run);
    }
    let Some(config) = load_config(NodeConfig::default(), &args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    serve(service.name(), config, async move |c, s| service.serve(c, s).await)
}

pub fn run_router(args: NodeArgs) -> anyhow::Result<ExitCode> {
    let Some(config) = load_config(aorta_router::default_config(), &args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    serve(aorta_router::service::NAME, config, aorta_router::service::run)
}
