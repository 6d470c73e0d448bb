//! `aorta perception geometry|dataset|train|eval|infer|export|forward`: the aorta geometry of a
//! mask image, training data from the simulator, training, evaluation, single-frame inference,
//! the network as an ONNX file, and the bare network on one frame (its tensors and timing).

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
    /// Write the network as an ONNX file (opset 13, input `frame` [1,1,N,N] in [0,1], output
    /// `logits` [1,1,N,N]) for other runtimes; prints its inputs, outputs, node count and size.
    Export(ExportArgs),
    /// Run the bare network on one frame: writes its input and logits as .npy (float32,
    /// [1,1,N,N]) and times forward passes on one thread (tract).
    Forward(ForwardArgs),
}

#[derive(clap::Args)]
pub struct ExportArgs {
    /// ONNX file to write (its directory must exist; an existing file is replaced).
    #[arg(long)]
    onnx: PathBuf,
    /// Model directory (default: the built-in model, `services/perception/models/aorta-unet`).
    #[arg(long)]
    model: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct ForwardArgs {
    /// Frame PNG (grey, square); resampled bilinearly to the network's input, as the service does.
    #[arg(long)]
    image: PathBuf,
    /// Model directory (default: the built-in model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Inference engine: tract (one thread) or burn (multi-threaded).
    #[arg(long, default_value = "tract")]
    engine: String,
    /// .npy file to write the network input to (float32 [1,1,N,N], intensities in [0, 1]).
    #[arg(long)]
    input_npy: Option<PathBuf>,
    /// .npy file to write the logits to (float32 [1,1,N,N]).
    #[arg(long)]
    logits_npy: Option<PathBuf>,
    /// Timed forward passes (0: none), after `--warmup` untimed ones.
    #[arg(long, default_value_t = 0)]
    iterations: usize,
    /// Untimed forward passes before the timed ones.
    #[arg(long, default_value_t = 10)]
    warmup: usize,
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
    /// Post-processing: smallest detected area, mm² (tune on `--split val`).
    #[arg(long, default_value_t = aorta_perception::segment::PostSettings::default().min_area_mm2)]
    min_area_mm2: f64,
    /// Post-processing: smallest mean probability of a detection (tune on `--split val`).
    #[arg(long, default_value_t = aorta_perception::segment::PostSettings::default().min_confidence)]
    min_confidence: f64,
    /// Post-processing: smallest ellipse minor/major ratio of a detection (tune on `--split val`).
    #[arg(long, default_value_t = aorta_perception::segment::PostSettings::default().min_axis_ratio)]
    min_axis_ratio: f64,
    /// Inference engine: tract or burn.
    #[arg(long, default_value = "tract")]
    engine: String,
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
    /// JPEG of the frame with the overlay (as on `us/preview`) to write.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Inference engine: tract or burn.
    #[arg(long, default_value = "tract")]
    engine: String,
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
    /// JSON file of the scanner ranges each frame is drawn from (domain randomisation; keys and
    /// defaults: `aorta_perception::randomise::ScannerDomain`); absent: the defaults.
    #[arg(long)]
    randomisation: Option<PathBuf>,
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
        PerceptionTool::Export(a) => return export(a),
        PerceptionTool::Forward(a) => return forward(a),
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
    let scanner = match &args.randomisation {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("--randomisation {}", path.display()))?;
            serde_json::from_str(&text).with_context(|| format!("--randomisation {}", path.display()))?
        }
        None => aorta_perception::randomise::ScannerDomain::default(),
    };
    let settings = DatasetSettings {
        frames_per_patient: args.frames_per_patient,
        size_px: args.size,
        seed: args.seed,
        scanner,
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
        "frames_aorta_hidden": summary.frames_aorta_hidden,
        "seconds": start.elapsed().as_secs_f64(),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

fn empty_or_absent(dir: &std::path::Path) -> bool {
    !dir.exists() || std::fs::read_dir(dir).map(|mut d| d.next().is_none()).unwrap_or(false)
}

fn engine_by_name(name: &str) -> anyhow::Result<aorta_perception::engine::EngineKind> {
    use aorta_perception::engine::EngineKind;
    match name {
        "tract" => Ok(EngineKind::Tract),
        "burn" => Ok(EngineKind::Burn),
        other => anyhow::bail!("--engine {other:?}: expected tract or burn"),
    }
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
    use aorta_perception::dataset::{Split, load_training_split};
    use aorta_perception::model::UNetConfig;
    use aorta_perception::train::{TrainEvent, TrainSettings, train};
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
    let train_set = load_training_split(&args.data, Split::Train).context("--data")?;
    let val_set = load_training_split(&args.data, Split::Val).context("--data")?;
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
    use aorta_perception::dataset::Split;
    use aorta_perception::eval::{Difficulty, evaluate};
    use aorta_perception::segment::{PostSettings, Segmenter};
    let split = split_by_name(&args.split)?;
    let post = PostSettings {
        min_area_mm2: args.min_area_mm2,
        min_confidence: args.min_confidence,
        min_axis_ratio: args.min_axis_ratio,
        ..Default::default()
    };
    post.validate().map_err(anyhow::Error::msg)?;
    let mut seg = Segmenter::load(&args.model, post)?.with_engine(engine_by_name(&args.engine)?)?;
    let samples = aorta_perception::dataset::load_split(&args.data, split).context("--data")?;
    // The hardest tenth is ranked by what the model found hard on the validation split, when the
    // dataset has one and it is not the split being evaluated.
    let difficulty = match split {
        Split::Val => None,
        _ => match aorta_perception::dataset::load_split(&args.data, Split::Val) {
            Ok(val) => {
                eprintln!("eval: {} val frames to rank the hardest tenth", val.len());
                Some(Difficulty::learn(&evaluate(&mut seg, &val, None)?))
            }
            Err(e) => {
                eprintln!("eval: no hardest tenth ({e})");
                None
            }
        },
    };
    eprintln!("eval: {} {} frames", samples.len(), args.split);
    let report = evaluate(&mut seg, &samples, difficulty.as_ref())?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

fn infer(args: InferArgs) -> anyhow::Result<ExitCode> {
    use aorta_perception::segment::{PostSettings, Segmenter};
    let mut seg = Segmenter::load(&args.model, PostSettings::default())?.with_engine(engine_by_name(&args.engine)?)?;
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
    if let Some(path) = &args.preview {
        let jpeg =
            aorta_perception::overlay::preview(&px, w, h, args.mm_per_px, &m).jpeg(90).map_err(anyhow::Error::msg)?;
        std::fs::write(path, jpeg).with_context(|| format!("--preview {}", path.display()))?;
    }
    let out = serde_json::json!({
        "detected": m.detected,
        "center_px": { "x": m.center_px[0], "y": m.center_px[1] },
        "center_mm": { "x": m.center_mm[0], "y": m.center_mm[1] },
        "offset_mm": { "x": m.offset_mm[0], "y": m.offset_mm[1] },
        "mec_diameter_mm": m.mec_diameter_mm,
        "minor_diameter_mm": m.minor_diameter_mm,
        "ellipse_major_mm": m.ellipse_major_mm,
        "ellipse_angle_rad": m.ellipse_angle_rad,
        "confidence": m.confidence,
        "area_px": m.area_px,
        "latency_ms": latency_ms,
    });
    println!("{out}");
    Ok(ExitCode::SUCCESS)
}

/// The segmenter of `--model DIR`, or the built-in model.
fn load_model(model: &Option<PathBuf>) -> anyhow::Result<aorta_perception::segment::Segmenter> {
    use aorta_perception::segment::{PostSettings, Segmenter};
    Ok(match model {
        Some(dir) => {
            Segmenter::load(dir, PostSettings::default()).with_context(|| format!("--model {}", dir.display()))?
        }
        None => Segmenter::builtin(PostSettings::default())?,
    })
}

fn export(args: ExportArgs) -> anyhow::Result<ExitCode> {
    let seg = load_model(&args.model)?;
    let info = seg.info();
    let (bytes, summary) = aorta_perception::onnx::onnx_bytes(seg.net(), &info.unet, info.input_size)?;
    if args.onnx.is_dir() {
        anyhow::bail!("--onnx {} is a directory; expected a file name such as aorta-unet.onnx", args.onnx.display());
    }
    std::fs::write(&args.onnx, &bytes).with_context(|| format!("--onnx {}: cannot write", args.onnx.display()))?;
    let out = serde_json::json!({
        "onnx": args.onnx,
        "model": args.model.as_ref().map_or("built-in (services/perception/models/aorta-unet)".into(), |m| m.display().to_string()),
        "arch": info.arch,
        "opset": summary.opset,
        "inputs": summary.inputs.iter().map(|(n, s)| serde_json::json!({ "name": n, "shape": s, "type": "float32" })).collect::<Vec<_>>(),
        "outputs": summary.outputs.iter().map(|(n, s)| serde_json::json!({ "name": n, "shape": s, "type": "float32" })).collect::<Vec<_>>(),
        "nodes": summary.nodes,
        "initializers": summary.initializers,
        "parameters": summary.parameters,
        "bytes": bytes.len(),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

/// Writes `data` as a little-endian float32 .npy array of `shape` (NumPy format 1.0).
fn write_npy_f32(path: &std::path::Path, shape: &[usize], data: &[f32]) -> anyhow::Result<()> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({},), }}", dims.join(", "));
    // Magic (6) + version (2) + length (2) + header + '\n' is padded to a multiple of 64.
    let pad = (64 - (10 + header.len() + 1) % 64) % 64;
    header.push_str(&" ".repeat(pad));
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&u16::try_from(header.len())?.to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend(data.iter().flat_map(|v| v.to_le_bytes()));
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

fn forward(args: ForwardArgs) -> anyhow::Result<ExitCode> {
    use aorta_perception::engine::Engine;
    use aorta_perception::segment::resample_into;
    let seg = load_model(&args.model)?;
    let kind = engine_by_name(&args.engine)?;
    let n = seg.info().input_size;
    let (w, h, px) = aorta_sim::image::load_png_gray(&args.image).context("--image")?;
    if w != h || w == 0 {
        anyhow::bail!("--image {}: {w}×{h} px, expected a square frame", args.image.display());
    }
    let mut input = vec![0f32; n * n];
    resample_into(&px, w, h, n, &mut input);
    let engine = Engine::new(kind, seg.net(), n)?;
    let logits = engine.logits(&input, n)?;
    if let Some(path) = &args.input_npy {
        write_npy_f32(path, &[1, 1, n, n], &input).context("--input-npy")?;
    }
    if let Some(path) = &args.logits_npy {
        write_npy_f32(path, &[1, 1, n, n], &logits).context("--logits-npy")?;
    }
    for _ in 0..args.warmup {
        engine.logits(&input, n)?;
    }
    let mut ms = Vec::with_capacity(args.iterations);
    for _ in 0..args.iterations {
        let t = std::time::Instant::now();
        engine.logits(&input, n)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| aorta_runtime::percentile(&ms, q);
    let out = serde_json::json!({
        "engine": args.engine,
        "threads": match kind {
            aorta_perception::engine::EngineKind::Tract => serde_json::json!(1),
            aorta_perception::engine::EngineKind::Burn => serde_json::json!("rayon pool"),
        },
        "input": [1, 1, n, n],
        "warmup": args.warmup,
        "iterations": args.iterations,
        "median_ms": at(0.5),
        "p10_ms": at(0.1),
        "p90_ms": at(0.9),
        "frames_per_s": at(0.5).map(|m| 1e3 / m),
        "logits_min": logits.iter().copied().fold(f32::INFINITY, f32::min),
        "logits_max": logits.iter().copied().fold(f32::NEG_INFINITY, f32::max),
    });
    println!("{out}");
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct PerceptionBenchArgs {
    /// Model directory (default: the built-in model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Timed iterations per in-process measurement (after 10 warm-up runs).
    #[arg(long, default_value_t = 200)]
    iterations: usize,
    /// Seconds of frames at 30 Hz per transport for the end-to-end run (0: skip it).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
}

/// Latency statistics of a set of timings, ms.
fn latency(name: &str, mut ms: Vec<f64>) -> serde_json::Value {
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| aorta_runtime::percentile(&ms, q).unwrap_or(f64::NAN);
    let mean = ms.iter().sum::<f64>() / ms.len().max(1) as f64;
    serde_json::json!({
        "what": name, "n": ms.len(), "p50_ms": at(0.5), "p99_ms": at(0.99), "max_ms": ms.last(),
        "mean_ms": mean, "frames_per_s": 1e3 / mean,
    })
}

fn time_ms(iterations: usize, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<Vec<f64>> {
    for _ in 0..10 {
        f()?;
    }
    let mut out = Vec::with_capacity(iterations);
    for _ in 0..iterations.max(1) {
        let t = std::time::Instant::now();
        f()?;
        out.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(out)
}

/// The example patient's aorta in a 512×512 frame: pixels and spacing.
fn example_frame() -> anyhow::Result<(Vec<u8>, f64)> {
    use aorta_sim::{EXAMPLE_PATIENT, Patient, ProbePose, ScannerSettings, Simulator};
    let patient = Patient::from_json(EXAMPLE_PATIENT)?;
    let mut sim = Simulator::new(ScannerSettings::default())?;
    let y = patient.aorta.centerline_mm[0][1] + 60.0;
    let pose = ProbePose::from_xyz_rxyz_deg([patient.aorta_center(y)[0], y, 0.0, 0.0, 0.0, 0.0])?;
    let frame = sim.render_patient(&patient, &pose, 8.0, 0.0, &aorta_sim::TissueState::default());
    Ok((frame.pixels, frame.mm_per_px))
}

pub fn bench(args: PerceptionBenchArgs) -> anyhow::Result<ExitCode> {
    use aorta_perception::engine::{Engine, EngineKind};
    use aorta_perception::segment::{PostSettings, Segmenter, resample_into};
    if !(args.seconds.is_finite() && (0.0..=600.0).contains(&args.seconds)) {
        anyhow::bail!("--seconds must be in [0, 600]");
    }
    let load = || match &args.model {
        Some(m) => Segmenter::load(m, PostSettings::default()),
        None => Segmenter::builtin(PostSettings::default()),
    };
    let mut seg = load()?;
    let info = seg.info().clone();
    let n = info.input_size;
    let (frame, mm_per_px) = example_frame()?;
    let mut small = vec![0f32; n * n];
    resample_into(&frame, 512, 512, n, &mut small);
    let mut small_u8: Vec<u8> = small.iter().map(|v| (v * 255.0).round() as u8).collect();
    let threads = std::thread::available_parallelism().map(|t| t.get()).unwrap_or(1);
    eprintln!("bench perception: {:?}, {n}×{n}, {threads} cores", info.unet);

    let mut engines = serde_json::Map::new();
    let mut p50 = Vec::new();
    for kind in [EngineKind::Tract, EngineKind::Burn] {
        let name = match kind {
            EngineKind::Burn => "burn",
            EngineKind::Tract => "tract",
        };
        eprintln!("bench perception: {name} …");
        let engine = Engine::new(kind, seg.net(), n)?;
        let forward = time_ms(args.iterations, || {
            engine.logits(&small, n)?;
            Ok(())
        })?;
        seg = seg.with_engine(kind)?;
        let measure_small = time_ms(args.iterations, || {
            small_u8[0] ^= 1;
            seg.measure(&small_u8, n, n, mm_per_px * 512.0 / n as f64)?;
            Ok(())
        })?;
        let measure_512 = time_ms(args.iterations, || {
            seg.measure(&frame, 512, 512, mm_per_px)?;
            Ok(())
        })?;
        let forward = latency(&format!("U-Net forward, batch 1, {n}×{n}"), forward);
        p50.push((name, forward["p50_ms"].as_f64().unwrap_or(f64::NAN)));
        engines.insert(
            name.into(),
            serde_json::json!({
                "network_forward_batch1": forward,
                "measurement_256": latency("resample + U-Net + threshold + component + circle + ellipse, 256×256 frame", measure_small),
                "measurement_512": latency("the same from a 512×512 frame", measure_512),
            }),
        );
    }
    let faster = p50.iter().min_by(|a, b| a.1.total_cmp(&b.1)).map_or("burn", |e| e.0);
    let m = seg.measure(&frame, 512, 512, mm_per_px)?;
    let preview = time_ms(args.iterations.min(100), || {
        let p = aorta_perception::overlay::preview(&frame, 512, 512, mm_per_px, &m);
        p.jpeg(80).map_err(anyhow::Error::msg)?;
        Ok(())
    })?;
    let end_to_end = if args.seconds > 0.0 {
        eprintln!("bench perception: running service end to end ({} s per transport) …", args.seconds);
        let rt = crate::services::runtime()?;
        let zenoh = rt.block_on(service_latency(&args, &frame, mm_per_px, "zenoh"))?;
        let shm = rt.block_on(service_latency(&args, &frame, mm_per_px, "shm"))?;
        serde_json::json!([zenoh, shm])
    } else {
        serde_json::Value::Null
    };
    eprintln!("bench perception: frame transports …");
    let transports = crate::bench::frames_report(300)?;
    let report = serde_json::json!({
        "benchmark": "perception",
        "model": info.arch,
        "unet": info.unet,
        "mmac_per_frame": info.unet.macs(n) as f64 / 1e6,
        "input": format!("{n}×{n}"),
        "cores": threads,
        "engines": {
            "burn": "burn 0.22.1 flex (rayon + simd), multi-threaded",
            "tract": "tract-core 0.23.10, optimised plan, one thread",
        },
        "by_engine": engines,
        "faster_engine": faster,
        "preview_jpeg_512": latency("overlay + JPEG (quality 80), 512×512", preview),
        "service_end_to_end": end_to_end,
        "transport_512": transports,
        "detected": m.detected,
        "mec_diameter_mm": m.mec_diameter_mm,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

/// Runs `aorta router` + `aorta perception` (frames from `transport`) as child processes, feeds
/// 512×512 frames at 30 Hz and times frame stamp → `perception/aorta` received.
async fn service_latency(
    args: &PerceptionBenchArgs,
    frame: &[u8],
    mm_per_px: f64,
    transport: &str,
) -> anyhow::Result<serde_json::Value> {
    use aorta_proto::{Topic, v1};
    use std::sync::{Arc, Mutex};
    let exe = std::env::current_exe().context("cannot find the aorta executable")?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cell = format!("bench{}{transport}", std::process::id());
    let logs = tempfile::tempdir()?;
    let spawn = |args: &[&str], name: &str| -> anyhow::Result<std::process::Child> {
        let log = std::fs::File::create(logs.path().join(format!("{name}.log")))?;
        Ok(std::process::Command::new(&exe)
            .args(args)
            .stdin(std::process::Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()?)
    };
    let frames_arg = format!("service.frames={transport}");
    let mut children = vec![spawn(&["router", "--listen", &endpoint, "--cell", &cell], "router")?];
    let mut perception = vec!["perception", "--connect", &endpoint, "--cell", &cell, "--set", &frames_arg];
    let model_arg;
    if let Some(m) = &args.model {
        model_arg = format!("service.model={}", m.display());
        perception.extend(["--set", &model_arg]);
    }
    children.push(spawn(&perception, "perception")?);
    let result = async {
        let mut config = aorta_runtime::NodeConfig { cell: cell.clone(), ..Default::default() };
        config.zenoh.connect = vec![endpoint.clone()];
        let node = aorta_runtime::Node::start("bench", &config, aorta_runtime::Shutdown::new()).await?;
        let received: Arc<Mutex<Vec<(u64, u64, f64)>>> = Arc::default();
        let r = received.clone();
        let _sub = node
            .subscribe(Topic::AortaMeasurement, move |m: v1::AortaMeasurement| {
                let stamp = m.header.map_or(0, |h| h.stamp_ns);
                if let Ok(mut v) = r.lock() {
                    v.push((stamp, aorta_runtime::now_ns(), m.latency_ms));
                }
            })
            .await?;
        let publisher = node.publisher::<v1::UltrasoundFrame>(Topic::UltrasoundFrame).await?;
        let shm = if transport == "shm" {
            Some(aorta_runtime::shm::FramePublisher::new(&node.keys().clone())?)
        } else {
            None
        };
        let mut seq = 0u64;
        let send = async |seq: u64| -> anyhow::Result<()> {
            let stamp_ns = aorta_runtime::now_ns();
            match &shm {
                Some(p) => {
                    let h = aorta_runtime::shm::FrameHeader {
                        stamp_ns,
                        seq,
                        width: 512,
                        height: 512,
                        mm_per_px,
                        ..Default::default()
                    };
                    p.send(&h, frame)?;
                }
                None => {
                    let mut f = aorta_proto::samples::ultrasound_frame(512, 512);
                    f.header = Some(v1::Header { stamp_ns, seq, frame_id: "image".into() });
                    f.mm_per_px = mm_per_px;
                    f.pixels = frame.to_vec();
                    publisher.put(&f).await?;
                }
            }
            Ok(())
        };
        // Until the service answers (model load, connection), then the timed run.
        let start = std::time::Instant::now();
        while received.lock().map(|v| v.is_empty()).unwrap_or(true) {
            if start.elapsed() > std::time::Duration::from_secs(60) {
                anyhow::bail!("perception ({transport}) did not answer within 60 s; logs in {}", logs.path().display());
            }
            seq += 1;
            send(seq).await?;
            tokio::time::sleep(std::time::Duration::from_millis(33)).await;
        }
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
        if let Ok(mut v) = received.lock() {
            v.clear();
        }
        let mut tick = tokio::time::interval(std::time::Duration::from_secs_f64(1.0 / 30.0));
        // A scanner that falls behind drops frames; it never sends a burst to catch up.
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let frames = (args.seconds * 30.0).round() as u64;
        for _ in 0..frames {
            tick.tick().await;
            seq += 1;
            send(seq).await?;
        }
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
        let got = received.lock().map(|v| v.clone()).unwrap_or_default();
        node.close().await;
        let ms: Vec<f64> = got.iter().map(|(s, r, _)| r.saturating_sub(*s) as f64 / 1e6).collect();
        let inside: Vec<f64> = got.iter().map(|g| g.2).collect();
        let mut stats = latency(&format!("frame stamp → perception/aorta received, frames via {transport}"), ms);
        stats["in_service"] = latency("frame stamp → measured (AortaMeasurement.latency_ms)", inside);
        stats["frames_sent"] = frames.into();
        stats["measurements"] = got.len().into();
        Ok(stats)
    }
    .await;
    for c in &mut children {
        let _ = c.kill();
        let _ = c.wait();
    }
    result
}
