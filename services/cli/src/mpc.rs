//! `aorta mpc solve|modulate`: one MPC problem or one modulation, JSON in and out (the contract
//! of DESIGN §8).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use aorta_mpc::request::{ModulateRequest, SolveRequest, SolverKind, solution_json};
use aorta_mpc::solver::SolverSettings;

#[derive(clap::Subcommand)]
pub enum MpcTool {
    /// Solve one MPC problem (services/mpc/examples/problem.json shows the format); prints
    /// {"u","cost","max_violation","converged","status","iterations","solve_time_s","predicted",..}.
    Solve {
        /// Problem file (JSON).
        #[arg(long)]
        problem: PathBuf,
        /// Solve it this many times with one solver, each from the same start (no warm start
        /// carried over) but with the workspace kept: `solve_time_s` is the first solve's
        /// (workspace setup included), `solve_times_s` lists every one.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100_000))]
        repeats: u32,
    },
    /// DS modulation at one state (services/mpc/examples/modulate.json); prints
    /// {"distance","gamma","p1","normal","M","v_p1"}.
    Modulate {
        /// Input file (JSON).
        #[arg(long)]
        input: PathBuf,
    },
    /// The thesis' virtual-obstacle experiment in simulated time: DIR/metrics.json
    /// {"c_rms","e_rms_v","e_rms_p","dt_l1_mean_s","dt_l2_mean_s","dt_l2_p99_s","min_distance_m",
    /// "max_speed_mps","speed_violations","collisions","l2_timeouts",..}, DIR/trace.csv and the
    /// figures distance.png, speed.png, trajectory.png, position_error.png (first trial).
    Experiment(ExperimentArgs),
    /// Issue 23's hand trials in process (robot controller with its own separation stop, MPC
    /// cycle, a scripted arm reaching for the moving arm's elbow or probe): prints
    /// {"contacts","violations","min_distance_m","peak_tcp_speed_m_s","hold_s","results",..};
    /// with --out, DIR/trials.csv (one row per trial), DIR/trace.csv (every 15 ms) and the
    /// figures distance.png, speed.png, trajectory.png, position_error.png (all trials in turn).
    Trials(TrialsArgs),
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let de = &mut serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let field = e.path().to_string();
        if field == "." {
            anyhow::anyhow!("{}: {}", path.display(), e.into_inner())
        } else {
            anyhow::anyhow!("{}: field `{field}`: {}", path.display(), e.into_inner())
        }
    })
}

pub fn run(tool: MpcTool) -> anyhow::Result<ExitCode> {
    let out = match tool {
        MpcTool::Solve { problem, repeats } => {
            let request: SolveRequest = read_json(&problem)?;
            let (p, warm) = request.problem().with_context(|| problem.display().to_string())?;
            let settings = SolverSettings { timeout_s: request.timeout_s, ..SolverSettings::default() };
            let mut solver = request.solver.solver(settings);
            let mut times_s = Vec::with_capacity(repeats as usize);
            let mut first = None;
            for _ in 0..repeats {
                let start = std::time::Instant::now();
                let clock = || start.elapsed().as_secs_f64();
                let solution = solver.solve(&p, warm.as_deref(), &clock);
                times_s.push(start.elapsed().as_secs_f64());
                match &first {
                    None => first = Some(solution),
                    // The solver keeps only its workspace between solves: every repeat must
                    // find the same inputs.
                    Some(f) if f.u != solution.u => {
                        anyhow::bail!("repeat {} found other inputs than the first", times_s.len())
                    }
                    Some(_) => {}
                }
            }
            let solution = first.context("no solve ran")?;
            let mut out = solution_json(&solution, times_s[0]);
            if repeats > 1 {
                out["solve_times_s"] = serde_json::json!(times_s);
            }
            out
        }
        MpcTool::Modulate { input } => {
            let request: ModulateRequest = read_json(&input)?;
            request.evaluate().with_context(|| input.display().to_string())?
        }
        MpcTool::Experiment(args) => return experiment(args),
        MpcTool::Trials(args) => return trials(args),
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct MpcBenchArgs {
    /// Solves per (layer, horizon): consecutive problems along the virtual-obstacle scenario.
    #[arg(long, default_value_t = 200)]
    solves: usize,
    /// Capsules per problem (k): the sphere and, for k > 1, the k − 1 nearest capsules of the
    /// two-handed reach (`aorta mpc experiment --scenario two-handed`) at the same instant.
    #[arg(long, default_value_t = 3)]
    k: usize,
}

/// Solve-time statistics of one layer at one horizon, ms.
fn layer_stats(kind: SolverKind, ph: usize, solves: usize, capsules: usize) -> anyhow::Result<serde_json::Value> {
    use aorta_mpc::controller::{ObstacleSample, nearest_obstacles, place_obstacles};
    use aorta_mpc::experiment::Obstacles;
    use aorta_mpc::problem::{NU, Weights};
    use aorta_mpc::scenario::{TwoHandedReach, VirtualObstacle};
    let scenario = VirtualObstacle::default();
    let hands = TwoHandedReach::default();
    // Layer 1 predicts with T₁ = 0.05 s, layer 2 with T₂ = 0.015 s (DESIGN §8); both are asked
    // every 15 ms along the scenario, the EE on its line, warm-started from the previous answer
    // shifted by one step.
    let sample_time = match kind {
        SolverKind::Alm => 0.05,
        SolverKind::Sqp => 0.015,
    };
    let settings = SolverSettings::default();
    let mut solver = kind.solver(settings);
    let mut warm: Option<Vec<f64>> = None;
    let (mut times, mut iterations, mut inner, mut converged, mut violations) =
        (Vec::new(), 0usize, 0usize, 0usize, 0usize);
    // The interesting part of the scenario: the sphere passes the EE between 2 and 5 s.
    for k in 0..solves {
        let t = 2.0 + 3.0 * k as f64 / solves.max(1) as f64;
        let p = scenario.desired_position(t);
        let mut problem = scenario.problem(t, p, ph, sample_time, 0.25, Weights::default());
        if capsules > 1 {
            let q = [1.0, 0.0, 0.0, 0.0];
            let mut all: Vec<ObstacleSample> = scenario.at(t);
            all.extend(nearest_obstacles(&scenario.robot_capsule, p, q, hands.at(t), capsules - 1));
            place_obstacles(&mut problem, &nearest_obstacles(&scenario.robot_capsule, p, q, all, capsules));
        }
        let problem = problem.validated().context("the benchmark's scenario problem")?;
        let start = std::time::Instant::now();
        let clock = || start.elapsed().as_secs_f64();
        let s = solver.solve(&problem, warm.as_deref(), &clock);
        times.push(start.elapsed().as_secs_f64() * 1e3);
        iterations += s.iterations;
        inner += s.inner_iterations;
        converged += usize::from(s.converged());
        violations += usize::from(s.max_violation > 1e-6);
        let mut next = s.u[NU..].to_vec();
        next.extend_from_slice(&s.u[s.u.len() - NU..]);
        warm = Some(next);
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let at = |q: f64| sorted.get(((sorted.len().max(1) - 1) as f64 * q).round() as usize).copied().unwrap_or(f64::NAN);
    Ok(serde_json::json!({
        "layer": match kind { SolverKind::Alm => "L1 (MBAL)", SolverKind::Sqp => "L2 (SQP)" },
        "ph": ph, "T_s": sample_time, "k": capsules, "solves": times.len(),
        "mean_ms": times.iter().sum::<f64>() / times.len().max(1) as f64,
        "p50_ms": at(0.5), "p99_ms": at(0.99), "max_ms": sorted.last(),
        "mean_iterations": iterations as f64 / times.len().max(1) as f64,
        // Newton steps (MBAL) or interior-point iterations (SQP) per outer iteration.
        "mean_inner_per_iteration": inner as f64 / iterations.max(1) as f64,
        "converged": converged, "with_violation": violations,
    }))
}

/// `aorta bench mpc`: solve times of both layers at ph 1, 10, 50, as JSON.
pub fn bench(args: MpcBenchArgs) -> anyhow::Result<ExitCode> {
    if args.solves == 0 {
        anyhow::bail!("--solves must be ≥ 1");
    }
    if !(1..=aorta_mpc::problem::MAX_OBSTACLES).contains(&args.k) {
        anyhow::bail!("--k {}: must be in 1..={}", args.k, aorta_mpc::problem::MAX_OBSTACLES);
    }
    let mut rows = Vec::new();
    for kind in [SolverKind::Alm, SolverKind::Sqp] {
        for ph in [1, 10, 50] {
            eprintln!("bench mpc: {kind:?} ph {ph} …");
            rows.push(layer_stats(kind, ph, args.solves, args.k)?);
        }
    }
    let report = serde_json::json!({
        "benchmark": "mpc",
        "scenario": "virtual obstacle (thesis §5.5.1) with, for k > 1, the two-handed reach's nearest k − 1 capsules; consecutive solves every 15 ms from t = 2 s to 5 s, warm-started, no timeout",
        "k": args.k,
        "cores": std::thread::available_parallelism().map(|t| t.get()).unwrap_or(1),
        "results": rows,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct ExperimentArgs {
    /// `virtual-obstacle` (the thesis' sphere, §5.5.1), `hand` (a scripted person reaching
    /// towards the held end effector `--trials` times, §5.5.2) or `two-handed` (two hands and
    /// forearms reaching in from both sides of the end effector's line, staggered).
    #[arg(long)]
    scenario: String,
    /// Controller: ds, l1, l2 or dual.
    #[arg(long, value_enum)]
    mode: ExperimentMode,
    /// Layer 1 horizon.
    #[arg(long, default_value_t = 10)]
    ph1: usize,
    /// Layer 2 horizon.
    #[arg(long, default_value_t = 10)]
    ph2: usize,
    /// Trials: sphere runs (run k > 0 shifts the sphere's start by a seeded ±1 cm across the
    /// line), or the hand's reaches.
    #[arg(long, default_value_t = 1)]
    trials: usize,
    /// Seed of the trial offsets.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (metrics.json, trace.csv).
    #[arg(long)]
    out: PathBuf,
    /// Make layer 1's answers available no sooner than this after its inputs, s: the thesis'
    /// ALM solve times (0.228 at ph 10, 0.446 at ph 50) with our solvers.
    #[arg(long, default_value_t = 0.0)]
    l1_latency_s: f64,
    /// How many of the nearest capsules both layers avoid at once (k; 1: closest-only).
    #[arg(long, default_value_t = 3)]
    k: usize,
    /// Dual mode: layer 2 joins each new layer-1 plan from the twist it applied over this long,
    /// s (0: follows every plan at once; the service's control.plan_join_s).
    #[arg(long, default_value_t = aorta_mpc::controller::DEFAULT_PLAN_JOIN_S)]
    plan_join_s: f64,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ExperimentMode {
    Ds,
    L1,
    L2,
    Dual,
}

/// `aorta mpc experiment`: the thesis scenario in simulated time; metrics of all trials
/// together (RMS over every sample, worst distance and speed, summed counts).
pub fn experiment(args: ExperimentArgs) -> anyhow::Result<ExitCode> {
    use aorta_mpc::experiment::{ExperimentSettings, Mode, run};
    use aorta_mpc::scenario::VirtualObstacle;
    let (hand, two_handed) = match args.scenario.as_str() {
        "virtual-obstacle" => (false, false),
        "hand" => (true, false),
        "two-handed" => (false, true),
        other => anyhow::bail!("--scenario {other:?}: use \"virtual-obstacle\", \"hand\" or \"two-handed\""),
    };
    if !(1..=aorta_mpc::problem::MAX_OBSTACLES).contains(&args.k) {
        anyhow::bail!("--k {}: must be in 1..={}", args.k, aorta_mpc::problem::MAX_OBSTACLES);
    }
    if !(1..=200).contains(&args.ph1) || !(1..=200).contains(&args.ph2) {
        anyhow::bail!("--ph1 and --ph2 must be in 1..=200");
    }
    if !(1..=100).contains(&args.trials) {
        anyhow::bail!("--trials must be in 1..=100");
    }
    let mode = match args.mode {
        ExperimentMode::Ds => Mode::Ds,
        ExperimentMode::L1 => Mode::L1,
        ExperimentMode::L2 => Mode::L2,
        ExperimentMode::Dual => Mode::Dual,
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    if !(args.l1_latency_s.is_finite() && (0.0..=5.0).contains(&args.l1_latency_s)) {
        anyhow::bail!("--l1-latency-s {}: must be within [0, 5] s", args.l1_latency_s);
    }
    if !(args.plan_join_s.is_finite() && (0.0..=1.0).contains(&args.plan_join_s)) {
        anyhow::bail!("--plan-join-s {}: must be within [0, 1] s", args.plan_join_s);
    }
    let settings = ExperimentSettings {
        mode,
        plan_join_s: args.plan_join_s,
        ph1: args.ph1,
        ph2: args.ph2,
        l1_latency_s: args.l1_latency_s,
        obstacles: args.k,
        ..ExperimentSettings::default()
    };
    let mut state = args.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut offset = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02
    };
    let mut csv = String::from("trial,t_s,px,py,pz,vx,vy,vz,pdx,pdy,pdz,ox,oy,oz,distance_m,speed_mps,cost\n");
    let mut runs = Vec::new();
    // The hand scenario is one run of `trials` reaches; the sphere runs `trials` times.
    let runs_wanted = if hand || two_handed { 1 } else { args.trials };
    for trial in 0..runs_wanted {
        let mut scenario = VirtualObstacle::default();
        if trial > 0 {
            scenario.obstacle_start[1] += offset();
            scenario.obstacle_start[2] += offset();
        }
        eprintln!(
            "mpc experiment: run {}/{} ({:?}, ph1 {}, ph2 {}) …",
            trial + 1,
            runs_wanted,
            mode,
            args.ph1,
            args.ph2
        );
        let start = std::time::Instant::now();
        let clock = move || start.elapsed().as_secs_f64();
        let r = if hand {
            let humans = Humans::reaching(u32::try_from(args.trials).unwrap_or(10))?;
            scenario.ee_velocity = [0.0; 3];
            scenario.duration_s = humans.0.duration_s() + 0.5;
            run(&scenario, &humans, &settings, &clock)
        } else if two_handed {
            let hands = aorta_mpc::scenario::TwoHandedReach::default();
            scenario.duration_s = hands.duration_s() + 0.5;
            run(&scenario, &hands, &settings, &clock)
        } else {
            run(&scenario, &scenario, &settings, &clock)
        };
        for row in &r.trace {
            let speed = (row.v[0] * row.v[0] + row.v[1] * row.v[1] + row.v[2] * row.v[2]).sqrt();
            csv.push_str(&format!(
                "{trial},{:.3},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.8}\n",
                row.t_s, row.p[0], row.p[1], row.p[2], row.v[0], row.v[1], row.v[2], row.p_desired[0], row.p_desired[1],
                row.p_desired[2], row.p_obstacle[0], row.p_obstacle[1], row.p_obstacle[2], row.distance_m, speed, row.cost
            ));
        }
        runs.push(r);
    }
    let all = |f: &dyn Fn(&aorta_mpc::experiment::Run) -> Vec<f64>| -> Vec<f64> { runs.iter().flat_map(f).collect() };
    let rms = |v: Vec<f64>| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let m0 = &runs[0].metrics;
    let n = runs.len() as f64;
    let metrics = serde_json::json!({
        "c_rms": rms(all(&|r| r.trace.iter().map(|t| t.cost).collect())),
        "e_rms_v": (runs.iter().map(|r| r.metrics.e_rms_v.powi(2)).sum::<f64>() / n).sqrt(),
        "e_rms_p": (runs.iter().map(|r| r.metrics.e_rms_p.powi(2)).sum::<f64>() / n).sqrt(),
        "dt_l1_mean_s": runs.iter().map(|r| r.metrics.dt_l1_mean_s).sum::<f64>() / n,
        "dt_l2_mean_s": runs.iter().map(|r| r.metrics.dt_l2_mean_s).sum::<f64>() / n,
        "dt_l2_p99_s": runs.iter().map(|r| r.metrics.dt_l2_p99_s).fold(0.0, f64::max),
        "min_distance_m": runs.iter().map(|r| r.metrics.min_distance_m).fold(f64::INFINITY, f64::min),
        "max_speed_mps": runs.iter().map(|r| r.metrics.max_speed_mps).fold(0.0, f64::max),
        "speed_violations": runs.iter().map(|r| r.metrics.speed_violations).sum::<usize>(),
        "collisions": runs.iter().map(|r| r.metrics.collisions).sum::<usize>(),
        "l2_timeouts": runs.iter().map(|r| r.metrics.l2_timeouts).sum::<usize>(),
        "clamps": runs.iter().map(|r| r.metrics.clamps).sum::<usize>(),
        "reversals": runs.iter().map(|r| r.metrics.reversals).sum::<usize>(),
        "command_change_rms_mps": runs.iter().map(|r| r.metrics.command_change_rms_mps).fold(0.0, f64::max),
        "k": args.k,
        "scenario": args.scenario,
        "trials": if hand { args.trials } else { runs.len() },
        "first_trial": m0,
    });
    std::fs::write(args.out.join("metrics.json"), serde_json::to_string_pretty(&metrics)? + "\n")?;
    std::fs::write(args.out.join("trace.csv"), csv)?;
    let title = format!(
        "{}, {} PH1 {} PH2 {} K {}, TRIAL 1",
        args.scenario.replace('-', " ").to_uppercase(),
        format!("{mode:?}").to_uppercase(),
        args.ph1,
        args.ph2,
        args.k
    );
    crate::plots::experiment_figures(&args.out, &runs[0].trace, settings.v_max, &title).map_err(anyhow::Error::msg)?;
    println!("{}", serde_json::to_string_pretty(&metrics)?);
    Ok(ExitCode::SUCCESS)
}

/// The tracker's scripted person as the experiment's obstacles.
struct Humans(aorta_tracker::scenario::Scenario);

impl Humans {
    /// A person beside the bed reaching `approaches` times towards the end effector held at
    /// (0.45, 0, 0.3) m: the hand would overlap the robot's capsule by ≈ 2 cm if it stayed.
    fn reaching(approaches: u32) -> anyhow::Result<Humans> {
        use aorta_tracker::scenario::{Scenario, ScenarioSpec, ScriptedHuman};
        let script = ScriptedHuman {
            start: [1.2, -1.4, -0.6],
            stand: [0.30, -0.45, -0.6],
            walk_speed: 1.0,
            reach_target: [0.47, -0.07, 0.36],
            reach_time_s: 1.0,
            hold_s: 0.5,
            pause_s: 1.0,
            approaches,
            height: 1.75,
        };
        Ok(Humans(Scenario::from_spec(ScenarioSpec::ScriptedHuman(script)).map_err(anyhow::Error::msg)?))
    }
}

impl aorta_mpc::experiment::Obstacles for Humans {
    fn at(&self, t_s: f64) -> Vec<aorta_mpc::controller::ObstacleSample> {
        self.0
            .capsules_at(t_s)
            .iter()
            .map(|c| {
                let mid = [0, 1, 2].map(|k| 0.5 * (c.a[k] + c.b[k]));
                aorta_mpc::controller::ObstacleSample {
                    capsule: aorta_mpc::geometry::Capsule {
                        a: [0, 1, 2].map(|k| c.a[k] - mid[k]),
                        b: [0, 1, 2].map(|k| c.b[k] - mid[k]),
                        radius: c.radius,
                    },
                    position: mid,
                    velocity: c.velocity,
                }
            })
            .collect()
    }
}

// `aorta mpc trials` (issue 23's hand trials): wiring only, the trials are the harness'
// (`aorta_harness::trials`).

#[derive(clap::Args)]
pub struct TrialsArgs {
    /// What the hand reaches for: `elbow` (lbr_link_4, far from the probe) or `probe`.
    #[arg(long)]
    target: aorta_harness::trials::Target,
    /// Reaches, one per trial (1–100).
    #[arg(long, default_value_t = 10)]
    trials: usize,
    /// The shapes the MPC's monitor and the robot's own stop watch: `whole_body` or the
    /// thesis' `probe_only`.
    #[arg(long, default_value = "whole_body")]
    mode: String,
    /// Seed of the trials' variations.
    #[arg(long, default_value_t = 23)]
    seed: u64,
    /// Output directory (trials.csv, trace.csv, the figures).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// `aorta mpc trials`: the harness' hand trials with the tracker's body radii, as JSON.
pub fn trials(args: TrialsArgs) -> anyhow::Result<ExitCode> {
    use aorta_harness::trials::{Body, TrialSettings, results_csv, run_trials, trace_csv};
    use aorta_robot::separation::MonitorMode;
    use aorta_tracker::body as tracker;
    let mode = match args.mode.as_str() {
        "whole_body" => MonitorMode::WholeBody,
        "probe_only" => MonitorMode::ProbeOnly,
        other => anyhow::bail!("--mode {other:?}: use \"whole_body\" or \"probe_only\""),
    };
    let body = Body {
        hand_length_m: tracker::HAND_LENGTH_M,
        hand_radius_m: tracker::HAND_RADIUS_M,
        forearm_radius_m: tracker::FOREARM_RADIUS_M,
        upper_arm_radius_m: tracker::UPPER_ARM_RADIUS_M,
        ..Body::default()
    };
    let settings = TrialSettings {
        target: args.target,
        mode,
        trials: args.trials,
        seed: args.seed,
        body,
        trace: args.out.is_some(),
        ..TrialSettings::default()
    };
    let report = run_trials(&settings)?;
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        std::fs::write(dir.join("trials.csv"), results_csv(&report))?;
        std::fs::write(dir.join("trace.csv"), trace_csv(&report))?;
        // All trials one after the other on one time axis.
        let mut offset = 0.0;
        let mut rows = Vec::with_capacity(report.trace.len());
        for r in &report.results {
            for t in report.trace.iter().filter(|t| t.trial == r.trial) {
                rows.push(aorta_mpc::experiment::TraceRow {
                    t_s: offset + t.t_s,
                    p: t.tcp_m,
                    v: t.tcp_velocity_m_s,
                    p_desired: t.reference_m,
                    p_obstacle: t.hand_m,
                    distance_m: t.min_distance_m,
                    cost: 0.0,
                });
            }
            offset += r.spec.duration_s;
        }
        let title = format!(
            "HAND TRIALS, {} REACHES AT THE {}, {}",
            report.trials,
            args.target_name(),
            args.mode.replace('_', " ").to_uppercase()
        );
        crate::plots::experiment_figures(dir, &rows, aorta_robot::ssm::SPEED_CAP_M_S, &title)
            .map_err(anyhow::Error::msg)?;
    }
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

impl TrialsArgs {
    fn target_name(&self) -> &'static str {
        match self.target {
            aorta_harness::trials::Target::Elbow => "ELBOW",
            aorta_harness::trials::Target::Probe => "PROBE",
        }
    }
}
