//! `aorta perception geometry|dataset`: the aorta geometry of a mask image, as JSON; training
//! data from the simulator.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use aorta_perception::geometry;

#[derive(clap::Subcommand)]
pub enum PerceptionTool {
    /// Largest component of a mask (pixels ≥ 128): its minimum enclosing circle and
    /// least-squares ellipse, in pixels (x right, y down); an empty mask gives nulls.
    Geometry(GeometryArgs),
    /// Render frames + aorta masks from a cohort (`aorta sim cohort`), split by patient into
    /// train/val/test, with manifest.csv.
    Dataset(DatasetArgs),
}

#[derive(clap::Args)]
pub struct DatasetArgs {
    /// Cohort directory (patient *.json files).
    #[arg(long)]
    cohort: PathBuf,
    /// Frames per patient.
    #[arg(long, default_value_t = 40)]
    frames_per_patient: usize,
    /// Output directory (created; must be empty or absent).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the poses and settings.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Frame side, px.
    #[arg(long, default_value_t = 256)]
    size: usize,
}

#[derive(clap::Args)]
pub struct GeometryArgs {
    /// Mask PNG (white = aorta).
    #[arg(long)]
    mask: PathBuf,
    /// Threshold (0–255): pixels at or above it belong to the mask.
    #[arg(long, default_value_t = 128)]
    threshold: u8,
}

pub fn run(tool: PerceptionTool) -> anyhow::Result<ExitCode> {
    let args = match tool {
        PerceptionTool::Geometry(a) => a,
        PerceptionTool::Dataset(a) => return dataset(a),
    };
    let (w, h, px) = aorta_sim::image::load_png_gray(&args.mask).context("--mask")?;
    let g = geometry::measure(&px, w, h, args.threshold.max(1))?;
    let out = serde_json::json!({
        "mec": g.mec.map(|c| serde_json::json!({ "cx": c.cx, "cy": c.cy, "r": c.r })),
        "ellipse": g.ellipse.map(|e| serde_json::json!({
            "cx": e.cx, "cy": e.cy, "major": e.major, "minor": e.minor, "angle_deg": e.angle_deg,
        })),
        "area_px": g.area_px,
        "width": w,
        "height": h,
    });
    println!("{out}");
    Ok(ExitCode::SUCCESS)
}

fn dataset(args: DatasetArgs) -> anyhow::Result<ExitCode> {
    use aorta_perception::dataset::{DatasetSettings, write_dataset};
    use std::io::Write;
    if args.out.exists() && std::fs::read_dir(&args.out).map(|mut d| d.next().is_some()).unwrap_or(true) {
        anyhow::bail!("--out {} exists and is not empty: refusing to mix datasets", args.out.display());
    }
    let settings = DatasetSettings {
        frames_per_patient: args.frames_per_patient,
        size_px: args.size,
        seed: args.seed,
        ..Default::default()
    };
    let start = std::time::Instant::now();
    let mut last_pct = usize::MAX;
    let summary = write_dataset(&args.cohort, &args.out, &settings, |done, total| {
        let pct = done * 100 / total.max(1);
        if pct != last_pct || done == total {
            last_pct = pct;
            let rate = done as f64 / start.elapsed().as_secs_f64().max(1e-9);
            let eta = (total - done) as f64 / rate.max(1e-9);
            eprint!("\rdataset: {done}/{total} frames ({pct:3} %), {rate:.0} frames/s, ETA {eta:.0} s   ");
            let _ = std::io::stderr().flush();
        }
    })?;
    eprintln!();
    let count = |m: &std::collections::HashMap<&str, usize>, k: &str| m.get(k).copied().unwrap_or(0);
    let out = serde_json::json!({
        "out": args.out,
        "patients": { "train": count(&summary.patients, "train"), "val": count(&summary.patients, "val"), "test": count(&summary.patients, "test") },
        "frames": { "train": count(&summary.frames, "train"), "val": count(&summary.frames, "val"), "test": count(&summary.frames, "test") },
        "frames_without_aorta": summary.frames_without_aorta,
        "seconds": start.elapsed().as_secs_f64(),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}
