//! Test probe: a service on the aorta runtime (`alive/echo`) that
//! * republishes every valid `robot/cmd/twist` as a `robot/state` whose `ee_twist` is the command
//!   and whose header `seq` is the command's, and
//! * answers `exam/command` queries with an accepted [`ExamReply`] whose `exam_id` echoes the
//!   requester and whose `message` reports how many invalid messages this node has rejected.
//!
//! Usage: `aorta-echo --connect tcp/127.0.0.1:PORT` (any service flag).

use std::process::ExitCode;

use aorta_proto::{Topic, samples, v1};
use aorta_runtime::{Node, NodeArgs, NodeConfig, Shutdown};

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("aorta-echo: {e}");
            return ExitCode::FAILURE;
        }
    };
    let config = match NodeConfig::load(NodeConfig::default(), &args, std::env::vars()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("aorta-echo: {e}");
            return ExitCode::FAILURE;
        }
    };
    aorta_runtime::init_logging(&config.log.level);
    let rt = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("aorta-echo: {e}");
            return ExitCode::FAILURE;
        }
    };
    match rt.block_on(serve(config)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("aorta-echo: {e}");
            ExitCode::FAILURE
        }
    }
}

fn parse_args() -> Result<NodeArgs, String> {
    let mut args = NodeArgs::default();
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--connect" => args.connect.push(value()?),
            "--site" => args.site = Some(value()?),
            "--cell" => args.cell = Some(value()?),
            "--log" => args.log = Some(value()?),
            "--set" => args.set.push(value()?),
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(args)
}

async fn serve(config: NodeConfig) -> Result<(), aorta_runtime::RuntimeError> {
    let shutdown = Shutdown::with_signals().map_err(|e| aorta_runtime::RuntimeError::Zenoh(e.to_string()))?;
    let node = Node::start("echo", &config, shutdown.clone()).await?;
    let state = node.publisher::<v1::RobotState>(Topic::RobotState).await?;
    let (_sub, mut twists) = node.subscribe_queue::<v1::TwistCommand>(Topic::TwistCommand, 64).await?;
    let mut queries = node.queryable::<v1::ExamCommand, v1::ExamReply>(Topic::ExamCommand, 16).await?;
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            Some(cmd) = twists.recv() => {
                let mut s = samples::robot_state();
                s.header = cmd.header.clone();
                s.ee_twist = cmd.twist;
                s.driver = "echo".into();
                if let Err(e) = state.put(&s).await {
                    tracing::warn!("echo publish: {e}");
                }
            }
            Some(q) = queries.recv() => {
                let reply = v1::ExamReply {
                    header: samples::header(aorta_runtime::now_ns(), 1),
                    accepted: true,
                    exam_id: q.request.requested_by.clone(),
                    message: format!("rejected={}", node.stats().total_rejected()),
                };
                if let Err(e) = q.reply(&reply).await {
                    tracing::warn!("echo reply: {e}");
                }
            }
        }
    }
    node.close().await;
    Ok(())
}
