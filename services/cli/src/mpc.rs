//! `aorta mpc solve|modulate`: one MPC problem or one modulation, JSON in and out (the contract
//! of issue #7, DESIGN §8).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use aorta_mpc::alm::{Mbal, MbalSettings};
use aorta_mpc::request::{ModulateRequest, SolveRequest, SolverKind, solution_json};
use aorta_mpc::solver::SolverSettings;
use aorta_mpc::sqp::Sqp;

#[derive(clap::Subcommand)]
pub enum MpcTool {
    /// Solve one MPC problem (services/mpc/examples/problem.json shows the format); prints
    /// {"u","cost","max_violation","converged","status","iterations","solve_time_s","predicted",..}.
    Solve {
        /// Problem file (JSON).
        #[arg(long)]
        problem: PathBuf,
    },
    /// DS modulation at one state (services/mpc/examples/modulate.json); prints
    /// {"distance","gamma","p1","normal","M","v_p1"}.
    Modulate {
        /// Input file (JSON).
        #[arg(long)]
        input: PathBuf,
    },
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
        MpcTool::Solve { problem } => {
            let request: SolveRequest = read_json(&problem)?;
            let (p, warm) = request.problem().with_context(|| problem.display().to_string())?;
            let settings = SolverSettings { timeout_s: request.timeout_s, ..SolverSettings::default() };
            let start = std::time::Instant::now();
            let clock = || start.elapsed().as_secs_f64();
            let solution = match request.solver {
                SolverKind::Sqp => Sqp::new(settings).solve(&p, warm.as_deref(), &clock),
                SolverKind::Alm => Mbal::new(settings, MbalSettings::default()).solve(&p, warm.as_deref(), &clock),
            };
            solution_json(&solution, start.elapsed().as_secs_f64())
        }
        MpcTool::Modulate { input } => {
            let request: ModulateRequest = read_json(&input)?;
            request.evaluate().with_context(|| input.display().to_string())?
        }
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct MpcBenchArgs {
    /// Solves per (layer, horizon): consecutive problems along the virtual-obstacle scenario.
    #[arg(long, default_value_t = 200)]
    solves: usize,
}

/// Solve-time statistics of one layer at one horizon, ms.
fn layer_stats(kind: SolverKind, ph: usize, solves: usize) -> serde_json::Value {
    use aorta_mpc::problem::{NU, Weights};
    use aorta_mpc::scenario::VirtualObstacle;
    let scenario = VirtualObstacle::default();
    // Layer 1 predicts with T₁ = 0.05 s, layer 2 with T₂ = 0.015 s (DESIGN §8); both are asked
    // every 15 ms along the scenario, the EE on its line, warm-started from the previous answer
    // shifted by one step.
    let sample_time = match kind {
        SolverKind::Alm => 0.05,
        SolverKind::Sqp => 0.015,
    };
    let settings = SolverSettings::default();
    let mut sqp = Sqp::new(settings);
    let mut mbal = Mbal::new(settings, MbalSettings::default());
    let mut warm: Option<Vec<f64>> = None;
    let (mut times, mut iterations, mut converged, mut violations) = (Vec::new(), 0usize, 0usize, 0usize);
    // The interesting part of the scenario: the sphere passes the EE between 2 and 5 s.
    for k in 0..solves {
        let t = 2.0 + 3.0 * k as f64 / solves.max(1) as f64;
        let problem = scenario
            .problem(t, scenario.desired_position(t), ph, sample_time, 0.25, Weights::default())
            .validated()
            .unwrap_or_else(|e| panic!("scenario problem invalid: {e}"));
        let start = std::time::Instant::now();
        let clock = || start.elapsed().as_secs_f64();
        let s = match kind {
            SolverKind::Sqp => sqp.solve(&problem, warm.as_deref(), &clock),
            SolverKind::Alm => mbal.solve(&problem, warm.as_deref(), &clock),
        };
        times.push(start.elapsed().as_secs_f64() * 1e3);
        iterations += s.iterations;
        converged += usize::from(s.converged());
        violations += usize::from(s.max_violation > 1e-6);
        let mut next = s.u[NU..].to_vec();
        next.extend_from_slice(&s.u[s.u.len() - NU..]);
        warm = Some(next);
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let at = |q: f64| sorted.get(((sorted.len().max(1) - 1) as f64 * q).round() as usize).copied().unwrap_or(f64::NAN);
    serde_json::json!({
        "layer": match kind { SolverKind::Alm => "L1 (MBAL)", SolverKind::Sqp => "L2 (SQP, clarabel)" },
        "ph": ph, "T_s": sample_time, "solves": times.len(),
        "mean_ms": times.iter().sum::<f64>() / times.len().max(1) as f64,
        "p50_ms": at(0.5), "p99_ms": at(0.99), "max_ms": sorted.last(),
        "mean_iterations": iterations as f64 / times.len().max(1) as f64,
        "converged": converged, "with_violation": violations,
    })
}

/// `aorta bench mpc`: solve times of both layers at ph 1, 10, 50, as JSON.
pub fn bench(args: MpcBenchArgs) -> anyhow::Result<ExitCode> {
    if args.solves == 0 {
        anyhow::bail!("--solves must be ≥ 1");
    }
    let mut rows = Vec::new();
    for kind in [SolverKind::Alm, SolverKind::Sqp] {
        for ph in [1, 10, 50] {
            eprintln!("bench mpc: {kind:?} ph {ph} …");
            rows.push(layer_stats(kind, ph, args.solves));
        }
    }
    let report = serde_json::json!({
        "benchmark": "mpc",
        "scenario": "virtual obstacle (thesis §5.5.1), consecutive solves every 15 ms from t = 2 s to 5 s, warm-started, no timeout",
        "cores": std::thread::available_parallelism().map(|t| t.get()).unwrap_or(1),
        "results": rows,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}
