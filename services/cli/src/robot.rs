//! `aorta robot fk|jacobian`: kinematics of any serial-chain URDF, as JSON.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use aorta_robot::kinematics::Chain;

#[derive(clap::Subcommand)]
pub enum RobotTool {
    /// Forward kinematics: {"position":[x,y,z],"quaternion":[w,x,y,z]} (base frame, metres).
    Fk(KinArgs),
    /// Geometric Jacobian at the tip: {"jacobian":[[...6 rows of n...]]} (rows linear, angular).
    Jacobian(KinArgs),
}

#[derive(clap::Args)]
pub struct KinArgs {
    /// URDF file.
    #[arg(long)]
    urdf: PathBuf,
    /// Tip link of the root→tip chain.
    #[arg(long)]
    tip: String,
    /// Values of the chain's movable joints in chain order, comma-separated (rad or m).
    #[arg(long, allow_hyphen_values = true)]
    q: String,
}

fn parse_q(s: &str) -> anyhow::Result<Vec<f64>> {
    if s.trim().is_empty() {
        return Ok(Vec::new());
    }
    s.split(',')
        .enumerate()
        .map(|(i, p)| {
            let v: f64 =
                p.trim().parse().with_context(|| format!("--q value {} ({:?}) is not a number", i + 1, p.trim()))?;
            if !v.is_finite() {
                bail!("--q value {} is not finite", i + 1);
            }
            Ok(v)
        })
        .collect()
}

pub fn run(tool: RobotTool) -> anyhow::Result<ExitCode> {
    let (args, jacobian) = match tool {
        RobotTool::Fk(a) => (a, false),
        RobotTool::Jacobian(a) => (a, true),
    };
    let chain = Chain::from_urdf_file(&args.urdf, &args.tip)?;
    let q = parse_q(&args.q)?;
    let out = if jacobian {
        let j = chain.jacobian(&q)?;
        let rows: Vec<Vec<f64>> = (0..6).map(|r| (0..j.ncols()).map(|c| j[(r, c)]).collect()).collect();
        serde_json::json!({ "jacobian": rows })
    } else {
        let t = chain.fk(&q)?;
        let p = t.translation.vector;
        let r = t.rotation;
        serde_json::json!({ "position": [p.x, p.y, p.z], "quaternion": [r.w, r.i, r.j, r.k] })
    };
    println!("{out}");
    Ok(ExitCode::SUCCESS)
}
