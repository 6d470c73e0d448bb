//! `aorta perception geometry`: the aorta geometry of a mask image, as JSON.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use aorta_perception::geometry;

#[derive(clap::Subcommand)]
pub enum PerceptionTool {
    /// Largest component of a mask (pixels ≥ 128): its minimum enclosing circle and
    /// least-squares ellipse, in pixels (x right, y down); an empty mask gives nulls.
    Geometry(GeometryArgs),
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
    let PerceptionTool::Geometry(args) = tool;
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
