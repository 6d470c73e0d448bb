//! `aorta perception geometry|dataset|train|eval|infer`: the aorta geometry of a mask image,
//! training data from the simulator, training, evaluation and single-frame inference.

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
    /// Train the U-Net on a dataset (BCE + Dice, augmentation, checkpoints, history.csv,
    /// training_curve.png); the best validation epoch becomes MODEL/weights.bpk.
    Train(TrainArgs),
    /// Evaluate a model on a dataset split: JSON with Dice, IoU, false detections, by condition.
    Eval(EvalArgs),
    /// Segment one frame: prints an AortaMeasurement as JSON and writes the mask.
    Infer(InferArgs),
}

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Dataset directory (`aorta perception dataset`).
    #[arg(long)]
    data: PathBuf,
    /// Model directory to write (created; must be empty or absent).
    #[arg(long)]
    out: PathBuf,
    /// Passes over the training split.
    #[arg(long, default_value_t = 20)]
    epochs: usize,
    /// Seed of initialisation, shuffling and augmentation.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Architecture: compact (default, real time on 2 cores) or wide (≈ 4× the compute).
    #[arg(long, default_value = "compact")]
    arch: String,
    /// Frames per step.
    #[arg(long, default_value_t = 8)]
    batch_size: usize,
    /// Adam's initial learning rate (cosine decay to 1 %).
    #[arg(long, default_value_t = 2e-3)]
    learning_rate: f64,
    /// Train without augmentation.
    #[arg(long)]
    no_augment: bool,
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Dataset directory.
    #[arg(long)]
    data: PathBuf,
    /// Model directory.
    #[arg(long)]
    model: PathBuf,
    /// Split to evaluate.
    #[arg(long, default_value = "test")]
    split: String,
}

#[derive(clap::Args)]
pub struct InferArgs {
    /// Frame PNG (grey, square).
    #[arg(long)]
    image: PathBuf,
    /// Model directory.
    #[arg(long)]
    model: PathBuf,
    /// Pixel spacing of the frame, mm.
    #[arg(long, default_value_t = 0.625)]
    mm_per_px: f64,
    /// Mask PNG to write (the detected component, at the frame's size).
    #[arg(long)]
    out: Option<PathBuf>,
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
        PerceptionTool::Train(a) => return train(a),
        PerceptionTool::Eval(a) => return eval(a),
        PerceptionTool::Infer(a) => return infer(a),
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

fn empty_or_absent(dir: &std::path::Path) -> bool {
    !dir.exists() || std::fs::read_dir(dir).map(|mut d| d.next().is_none()).unwrap_or(false)
}

fn split_by_name(name: &str) -> anyhow::Result<aorta_perception::dataset::Split> {
    use aorta_perception::dataset::Split;
    match name {
        "train" => Ok(Split::Train),
        "val" => Ok(Split::Val),
        "test" => Ok(Split::Test),
        other => anyhow::bail!("--split {other:?}: expected train, val or test"),
    }
}

fn train(args: TrainArgs) -> anyhow::Result<ExitCode> {
    use aorta_perception::dataset::Split;
    use aorta_perception::model::UNetConfig;
    use aorta_perception::train::{TrainEvent, TrainSettings, load_split, train};
    use std::io::Write;
    if !empty_or_absent(&args.out) {
        anyhow::bail!("--out {} exists and is not empty: refusing to overwrite a model", args.out.display());
    }
    let unet = UNetConfig::by_name(&args.arch)
        .ok_or_else(|| anyhow::anyhow!("--arch {:?}: expected compact or wide", args.arch))?;
    let settings = TrainSettings {
        arch: args.arch.clone(),
        unet,
        epochs: args.epochs,
        batch_size: args.batch_size,
        learning_rate: args.learning_rate,
        seed: args.seed,
        augment: (!args.no_augment).then(Default::default),
        ..TrainSettings::default()
    };
    settings.validate()?;
    let train_set = load_split(&args.data, Split::Train).context("--data")?;
    let val_set = load_split(&args.data, Split::Val).context("--data")?;
    eprintln!(
        "train: {} training / {} validation frames, {:?} ({:.0} MMAC per frame), {} epochs",
        train_set.len(),
        val_set.len(),
        unet,
        unet.macs(train_set[0].size) as f64 / 1e6,
        settings.epochs
    );
    let command: Vec<String> = std::env::args().collect();
    let provenance = serde_json::json!({
        "command": command.join(" "),
        "software": env!("CARGO_PKG_VERSION"),
        "data": args.data,
    });
    let start = std::time::Instant::now();
    let epoch_start = std::cell::Cell::new(std::time::Instant::now());
    let outcome = train(&settings, &train_set, &val_set, &args.out, provenance, |e| match e {
        TrainEvent::Step { epoch, step, steps, loss } => {
            let done = (epoch - 1) * steps + step;
            let total = steps * settings.epochs;
            let rate = done as f64 / start.elapsed().as_secs_f64().max(1e-9);
            let eta = (total - done) as f64 / rate.max(1e-9);
            let width = 30;
            let filled = step * width / steps;
            eprint!(
                "\repoch {epoch:>3}/{} [{}{}] {step:>4}/{steps} loss {loss:.4}  ETA {:.0} min   ",
                settings.epochs,
                "#".repeat(filled),
                "-".repeat(width - filled),
                eta / 60.0
            );
            let _ = std::io::stderr().flush();
        }
        TrainEvent::Epoch(m) => {
            eprintln!(
                "\repoch {:>3}/{}: loss {:.4}  val Dice {:.4}  IoU {:.4}  false det. {:.1} %  missed {:.1} %  ({:.0} s)          ",
                m.epoch,
                settings.epochs,
                m.train_loss,
                m.val.dice,
                m.val.iou,
                100.0 * m.val.false_detection_rate,
                100.0 * m.val.missed_detection_rate,
                epoch_start.get().elapsed().as_secs_f64()
            );
            epoch_start.set(std::time::Instant::now());
        }
    })?;
    let best = &outcome.history[outcome.best_epoch - 1];
    let out = serde_json::json!({
        "model": args.out,
        "best_epoch": outcome.best_epoch,
        "val": best.val,
        "seconds": start.elapsed().as_secs_f64(),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

fn eval(args: EvalArgs) -> anyhow::Result<ExitCode> {
    use aorta_perception::segment::{PostSettings, Segmenter};
    let split = split_by_name(&args.split)?;
    let mut seg = Segmenter::load(&args.model, PostSettings::default())?;
    let samples = aorta_perception::train::load_split(&args.data, split).context("--data")?;
    eprintln!("eval: {} {} frames", samples.len(), args.split);
    let report = aorta_perception::eval::evaluate(&mut seg, &samples)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

fn infer(args: InferArgs) -> anyhow::Result<ExitCode> {
    use aorta_perception::segment::{PostSettings, Segmenter};
    let mut seg = Segmenter::load(&args.model, PostSettings::default())?;
    let (w, h, px) = aorta_sim::image::load_png_gray(&args.image).context("--image")?;
    let start = std::time::Instant::now();
    let m = seg.measure(&px, w, h, args.mm_per_px).context("--image")?;
    let latency_ms = start.elapsed().as_secs_f64() * 1e3;
    if let Some(out) = &args.out {
        let n = seg.info().input_size;
        let mut small = vec![0u8; n * n];
        for &i in seg.last_component() {
            small[i] = 255;
        }
        // Nearest-neighbour back to the frame's size.
        let mask: Vec<u8> = (0..w * h).map(|i| small[(i / w) * n / h * n + (i % w) * n / w]).collect();
        aorta_sim::image::save_png_gray(out, w, h, &mask).context("--out")?;
    }
    let out = serde_json::json!({
        "detected": m.detected,
        "center_px": { "x": m.center_px[0], "y": m.center_px[1] },
        "center_mm": { "x": m.center_mm[0], "y": m.center_mm[1] },
        "offset_mm": { "x": m.offset_mm[0], "y": m.offset_mm[1] },
        "diameter_mm": m.diameter_mm,
        "diameter_minor_mm": m.diameter_minor_mm,
        "ellipse_major_mm": m.ellipse_major_mm,
        "ellipse_angle_rad": m.ellipse_angle_rad,
        "confidence": m.confidence,
        "area_px": m.area_px,
        "latency_ms": latency_ms,
    });
    println!("{out}");
    Ok(ExitCode::SUCCESS)
}
