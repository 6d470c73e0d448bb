//! The `aorta` command — one binary for every service, the loopback launcher and the tools.
//!
//! * `aorta up` — the whole system on 127.0.0.1 (router + every service as child processes).
//! * `aorta status` — live services as seen from the zenoh network.
//! * `aorta router|robot|perception|planner|mpc|tracker|gateway|recorder` — one service.
//! * `aorta certs` — the clinic's CA and per-identity TLS certificates.
//! * `aorta bench transport` — zenoh round-trip latency and throughput, as JSON.

mod bench;
mod certs;
mod dicom;
mod exam;
mod exam_cmd;
mod gateway;
mod mpc;
mod perception;
mod plots;
mod replay;
mod robot;
mod services;
mod sim;
mod status;
mod up;
mod vegan;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "aorta", version, about = "Autonomous robotic ultrasound screening of the abdominal aorta")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole system in loopback mode: router and every service on 127.0.0.1.
    Up(up::UpArgs),
    /// List the services alive on the zenoh network (liveliness tokens).
    Status(status::StatusArgs),
    /// Virtual patients and simulated ultrasound.
    #[command(subcommand)]
    Sim(sim::SimCommand),
    /// Start, abort or resume an exam on the running system (the planner's exam/command).
    #[command(subcommand)]
    Exam(exam_cmd::ExamCommand),
    /// One screening exam in-process in simulated time (sim robot, scanner, perception, planner).
    SimulateExam(exam::SimulateExamArgs),
    /// `simulate-exam` for every patient of a folder: results table and summary statistics.
    SimulateCohort(exam::SimulateCohortArgs),
    /// Republish a recorded exam (MCAP) on zenoh, paced by its time stamps (commands are never replayed).
    Replay(replay::ReplayArgs),
    /// Benchmarks that print JSON.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The clinic's TLS certificates: a CA and one certificate per zenoh identity.
    Certs(certs::CertsArgs),
    /// An exam's DICOM objects: ultrasound image, cine and structured report.
    #[command(subcommand)]
    Dicom(dicom::DicomCommand),
    /// The zenoh router (configured from deploy/router/*.json5).
    Router(aorta_runtime::NodeArgs),
    /// The screening-robot service, or a kinematics tool (`aorta robot fk|jacobian`).
    Robot(RobotArgs),
    /// The perception service, or a geometry tool (`aorta perception geometry`).
    Perception(PerceptionArgs),
    /// The planner (exam) service.
    Planner(aorta_runtime::NodeArgs),
    /// The MPC service, or a solver tool (`aorta mpc solve|modulate`).
    Mpc(MpcArgs),
    /// The human tracker service.
    Tracker(aorta_runtime::NodeArgs),
    /// The dashboard gateway service, or its accounts (`aorta gateway user add`).
    Gateway(GatewayArgs),
    /// The MCAP recorder service.
    Recorder(aorta_runtime::NodeArgs),
    /// VEGAN (thesis ch. 3): synthetic ultrasound from masks — dataset, train, generate.
    #[command(subcommand)]
    Vegan(vegan::VeganCommand),
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
struct RobotArgs {
    #[command(subcommand)]
    tool: Option<robot::RobotTool>,
    #[command(flatten)]
    node: aorta_runtime::NodeArgs,
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
struct PerceptionArgs {
    #[command(subcommand)]
    tool: Option<perception::PerceptionTool>,
    #[command(flatten)]
    node: aorta_runtime::NodeArgs,
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
struct GatewayArgs {
    #[command(subcommand)]
    tool: Option<gateway::GatewayTool>,
    #[command(flatten)]
    node: aorta_runtime::NodeArgs,
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
struct MpcArgs {
    #[command(subcommand)]
    tool: Option<mpc::MpcTool>,
    #[command(flatten)]
    node: aorta_runtime::NodeArgs,
}

/// `aorta bench …`: each benchmark lives with what it measures; this only dispatches.
#[derive(clap::Subcommand)]
enum BenchCommand {
    /// Round-trip latency (median, p99) and throughput for 64 B and 256 KiB payloads.
    Transport(bench::TransportArgs),
    /// Simulated B-mode frames: frames/s and single-frame latency at 512×512.
    Sim(bench::SimArgs),
    /// Robot kinematics (FK, Jacobian, IK) and the 1 kHz loop's period jitter under the sim.
    Robot(robot::RobotBenchArgs),
    /// One-way latency of a 512×512 ultrasound frame: iceoryx2 shared memory vs zenoh.
    Frames(bench::FramesArgs),
    /// Segmentation latency and frames/s at 256×256 (batch 1), the whole measurement, the
    /// running service end to end (frame stamp → perception/aorta), frame transports.
    Perception(perception::PerceptionBenchArgs),
    /// MPC solve times (mean, p99) of layer 1 (MBAL) and layer 2 (SQP) at ph 1, 10, 50.
    Mpc(mpc::MpcBenchArgs),
    /// The whole-body distance query: every link against every human capsule (p50, p99, max).
    Safety(robot::SafetyBenchArgs),
    /// One exam's DICOM export (512² best frame, 30-frame cine, SR) and its C-STORE to a PACS.
    Dicom(dicom::BenchArgs),
    /// VEGAN at 128² on the CPU: training iterations (images/s, ms median and p90) and
    /// generation frames/s.
    Vegan(vegan::VeganBenchArgs),
}

fn run_bench(cmd: BenchCommand) -> anyhow::Result<std::process::ExitCode> {
    match cmd {
        BenchCommand::Transport(args) => bench::run_transport(args),
        BenchCommand::Sim(args) => bench::run_sim(args),
        BenchCommand::Robot(args) => robot::bench(args),
        BenchCommand::Frames(args) => bench::run_frames(args),
        BenchCommand::Perception(args) => perception::bench(args),
        BenchCommand::Mpc(args) => mpc::bench(args),
        BenchCommand::Dicom(args) => dicom::bench(args),
        BenchCommand::Safety(args) => robot::bench_safety(args),
        BenchCommand::Vegan(args) => vegan::vegan_bench(args),
    }
}

/// Parses the command line and runs the command; the `aorta` binary is just this.
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Up(a) => up::run(a),
        Command::Status(a) => status::run(a),
        Command::Sim(c) => sim::run(c),
        Command::Exam(c) => exam_cmd::run(c),
        Command::SimulateExam(a) => exam::run_exam(a),
        Command::SimulateCohort(a) => exam::run_cohort(a),
        Command::Replay(a) => replay::run(a),
        Command::Bench(b) => run_bench(b),
        Command::Certs(a) => certs::run(a),
        Command::Dicom(c) => dicom::run(c),
        Command::Router(a) => services::run_router(a),
        Command::Robot(RobotArgs { tool: Some(t), .. }) => robot::run(t),
        Command::Robot(RobotArgs { tool: None, node }) => services::run(services::Service::Robot, node),
        Command::Perception(PerceptionArgs { tool: Some(t), .. }) => perception::run(t),
        Command::Perception(PerceptionArgs { tool: None, node }) => services::run(services::Service::Perception, node),
        Command::Planner(a) => services::run(services::Service::Planner, a),
        Command::Mpc(MpcArgs { tool: Some(t), .. }) => mpc::run(t),
        Command::Mpc(MpcArgs { tool: None, node }) => services::run(services::Service::Mpc, node),
        Command::Tracker(a) => services::run(services::Service::Tracker, a),
        Command::Gateway(GatewayArgs { tool: Some(t), .. }) => gateway::run(t),
        Command::Gateway(GatewayArgs { tool: None, node }) => services::run(services::Service::Gateway, node),
        Command::Recorder(a) => services::run(services::Service::Recorder, a),
        Command::Vegan(c) => vegan::run(c),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("aorta: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
