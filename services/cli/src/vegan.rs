//! `aorta vegan dataset|train|generate`: VEGAN's data, training and generation (thesis ch. 3).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// VEGAN's tools.
#[derive(clap::Subcommand)]
pub enum VeganCommand {
    /// Check a folder of image + mask PNG pairs (manifest.json, schema aorta.vegan.dataset.v1),
    /// drop near-duplicate consecutive frames (SSIM > 0.98, thesis §3.3), optionally resize, and
    /// write the cleaned copy.
    Dataset(DatasetArgs),
    /// Train the generator and discriminator progressively up to --max-res.
    Train(TrainArgs),
    /// Generate frames from masks with a trained generator.
    Generate(GenerateArgs),
    /// Compare a synthetic set with a real one: JS distance of grey levels, SSIM across the
    /// sets, mask fidelity, Fréchet distance and KID on the perception network's features (JSON).
    Metrics(MetricsArgs),
}

#[derive(clap::Args)]
pub struct MetricsArgs {
    /// The real (held-out) dataset folder.
    #[arg(long)]
    real: PathBuf,
    /// The synthetic dataset folder (`aorta vegan generate`'s output).
    #[arg(long)]
    synthetic: PathBuf,
    /// Random (real, synthetic) pairs for the SSIM across the sets.
    #[arg(long, default_value_t = 200)]
    pairs: usize,
    /// Seed of the pairs.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Perception model folder for the mask fidelity (default: the model built into aorta).
    #[arg(long)]
    perception_model: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct DatasetArgs {
    /// The user's folder (manifest.json with image and mask files).
    #[arg(long)]
    input: PathBuf,
    /// Where the cleaned dataset goes (must not hold a manifest yet).
    #[arg(long)]
    out: PathBuf,
    /// Drop a frame whose SSIM with the previous kept frame of its sequence exceeds this.
    #[arg(long, default_value_t = aorta_vegan::dataset::DEDUP_THRESHOLD)]
    ssim_threshold: f64,
    /// Resize every frame to this square side, px (4, 8, …, 512); default: keep the size.
    #[arg(long)]
    size: Option<usize>,
}

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Dataset folder (the format of `aorta vegan dataset`).
    #[arg(long)]
    data: PathBuf,
    /// Model folder to write (model.json, weights, samples/, history.csv, losses.png).
    #[arg(long)]
    out: PathBuf,
    /// Largest resolution, px: 4, 8, …, 512 (128 on this machine's CPU budget).
    #[arg(long, default_value_t = 128)]
    max_res: usize,
    /// Frames seen per step relative to the thesis' schedule (10, 10, 20, 20, 30, 50, 60, 80
    /// epochs of 3300 frames from 4² to 512²).
    #[arg(long, default_value_t = aorta_vegan::train::TrainSettings::default().schedule_scale)]
    schedule_scale: f64,
    /// Frames per batch.
    #[arg(long, default_value_t = 16)]
    batch_size: usize,
    /// Seed of initialisation, shuffling and noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Stop after the first epoch that ends past this many minutes (continue with --resume).
    #[arg(long)]
    budget_min: Option<f64>,
    /// Continue the run in --out (its own settings are used).
    #[arg(long)]
    resume: bool,
}

#[derive(clap::Args)]
pub struct GenerateArgs {
    /// Model folder written by `aorta vegan train`.
    #[arg(long)]
    model: PathBuf,
    /// A dataset folder whose masks condition the generation (used in turn).
    #[arg(long)]
    masks: PathBuf,
    /// Fade-in weight of the last step: its output weighted α, the step before it up-sampled
    /// 1 − α (the thesis' splits: 0.2, 0.5, 0.7, 0.9).
    #[arg(long, default_value_t = 0.9)]
    alpha: f64,
    /// Frames to generate.
    #[arg(long, default_value_t = 100)]
    n: usize,
    /// Seed of the noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output dataset folder (the generated frames with their conditioning masks).
    #[arg(long)]
    out: PathBuf,
}

/// Runs one VEGAN tool.
pub fn run(command: VeganCommand) -> anyhow::Result<ExitCode> {
    match command {
        VeganCommand::Dataset(a) => dataset(a),
        VeganCommand::Train(a) => train(a),
        VeganCommand::Generate(a) => generate(a),
        VeganCommand::Metrics(a) => metrics(a),
    }
}

fn dataset(args: DatasetArgs) -> anyhow::Result<ExitCode> {
    use aorta_vegan::dataset::{deduplicate, load, resize, write};
    if !(args.ssim_threshold.is_finite() && (0.0..=1.0).contains(&args.ssim_threshold)) {
        anyhow::bail!("--ssim-threshold {}: must be within [0, 1]", args.ssim_threshold);
    }
    if let Some(side) = args.size {
        aorta_vegan::model::steps_for(side).map_err(|e| anyhow::anyhow!("--size: {e}"))?;
    }
    let set = load(&args.input).context("--input")?;
    let read = set.frames.len();
    let (kept, report) = deduplicate(set.frames, args.ssim_threshold);
    let resized: Vec<_> = match args.size {
        Some(side) => kept.iter().map(|f| resize(f, side)).collect(),
        None => kept,
    };
    // An aorta smaller than about half a pixel of the new size leaves an empty mask.
    let before = resized.len();
    let frames: Vec<_> = resized.into_iter().filter(|f| f.mask.iter().any(|&m| m)).collect();
    let vanished = before - frames.len();
    if vanished > 0 {
        eprintln!(
            "vegan dataset: {vanished} frames left out: their aorta vanished at {} px",
            args.size.unwrap_or_default()
        );
    }
    write(&args.out, &frames).context("--out")?;
    eprint!("{report}");
    let out = serde_json::json!({
        "input": args.input,
        "out": args.out,
        "frames_read": read,
        "frames_kept": frames.len(),
        "frames_dropped": report.dropped(),
        "frames_aorta_vanished": vanished,
        "ssim_threshold": args.ssim_threshold,
        "size": args.size.map_or([set.width, set.height], |s| [s, s]),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

fn train(args: TrainArgs) -> anyhow::Result<ExitCode> {
    use aorta_vegan::model::VeganConfig;
    use aorta_vegan::train::{TrainEvent, TrainSettings, read_info, train};
    let config = VeganConfig::for_resolution(args.max_res).map_err(|e| anyhow::anyhow!("--max-res: {e}"))?;
    let settings = TrainSettings {
        config,
        schedule_scale: args.schedule_scale,
        batch_size: args.batch_size,
        seed: args.seed,
        ..TrainSettings::default()
    };
    let settings = if args.resume { read_info(&args.out).context("--resume")?.settings } else { settings };
    settings.validate()?;
    if !args.resume && args.out.join(aorta_vegan::train::MODEL_FILE).exists() {
        anyhow::bail!(
            "--out {} holds a model: add --resume to continue it, or choose another folder",
            args.out.display()
        );
    }
    let budget_s = match args.budget_min {
        Some(m) if m.is_finite() && m > 0.0 => Some(m * 60.0),
        Some(m) => anyhow::bail!("--budget-min {m}: must be > 0"),
        None => None,
    };
    let frames = aorta_vegan::dataset::load(&args.data).context("--data")?.frames;
    let steps = settings.config.steps();
    let epochs: Vec<usize> = (0..steps).map(|s| settings.epochs(s, frames.len())).collect();
    eprintln!(
        "vegan train: {} frames, {} steps to {}×{} px, epochs per step {:?}, batch {}",
        frames.len(),
        steps,
        settings.config.max_resolution(),
        settings.config.max_resolution(),
        epochs,
        settings.batch_size
    );
    let start = std::time::Instant::now();
    let clock = move || start.elapsed().as_secs_f64();
    // The work of a batch grows with its pixels: the ETA weighs every step's batches by them.
    let batches = frames.len().div_ceil(settings.batch_size);
    let work = |step: usize| (4usize << step).pow(2) as f64 * batches as f64;
    let total_work: f64 = (0..steps).map(|s| work(s) * epochs[s] as f64).sum();
    let mut done_work = 0.0;
    let mut on_event = |e: &TrainEvent| match e {
        TrainEvent::Batch { step, epoch, epochs, batch, batches } => {
            done_work += work(*step) / *batches as f64;
            let elapsed = clock();
            let eta = elapsed / done_work.max(1e-9) * (total_work - done_work);
            let width = 24;
            let filled = batch * width / batches;
            eprint!(
                "\r{}px epoch {epoch:>3}/{epochs} [{}{}] {batch:>3}/{batches}  ETA {:.1} min   ",
                4 << step,
                "#".repeat(filled),
                "-".repeat(width - filled),
                eta / 60.0
            );
            let _ = std::io::stderr().flush();
        }
        TrainEvent::Epoch(r) => eprintln!(
            "\r{}px epoch {:>3}: L_D {:.3}  L_G {:.3}  D accuracy {:.2}  α {:.2}  lr {:.1e}  ({:.1} s)          ",
            r.resolution, r.epoch, r.loss_d, r.loss_g, r.d_accuracy, r.alpha, r.learning_rate, r.seconds
        ),
        TrainEvent::Step { step, samples } => eprintln!("step {step} done: samples {}", samples.display()),
    };
    let info = train(&frames, &settings, &args.out, args.resume, budget_s, &clock, &mut on_event)?;
    let out = serde_json::json!({
        "model": args.out,
        "finished": info.finished(),
        "epochs_trained": info.history.len(),
        "last": info.history.last(),
        "minutes": clock() / 60.0,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

fn generate(args: GenerateArgs) -> anyhow::Result<ExitCode> {
    use aorta_vegan::dataset::{Frame, load, resize, write};
    if !(1..=100_000).contains(&args.n) {
        anyhow::bail!("--n {}: must be in 1..=100000", args.n);
    }
    let generator = aorta_vegan::train::TrainedGenerator::open(&args.model).context("--model")?;
    if !generator.info.finished() {
        eprintln!(
            "vegan generate: the model's training is not finished (continue it with `aorta vegan train --resume`)"
        );
    }
    let side = generator.side();
    let masks_set = load(&args.masks).context("--masks")?;
    let conditioning: Vec<Frame> = masks_set.frames.iter().map(|f| resize(f, side)).collect();
    // Masks whose aorta vanishes at the generator's size cannot condition it.
    let masks: Vec<Vec<bool>> = conditioning.iter().map(|f| f.mask.clone()).filter(|m| m.iter().any(|&x| x)).collect();
    if masks.is_empty() {
        anyhow::bail!("--masks {}: no mask keeps its aorta at {side}×{side} px", args.masks.display());
    }
    if masks.len() < conditioning.len() {
        eprintln!(
            "vegan generate: {} of {} masks left out: their aorta vanishes at {side}×{side} px",
            conditioning.len() - masks.len(),
            conditioning.len()
        );
    }
    let start = std::time::Instant::now();
    let images = generator.generate(&masks, args.alpha, args.n, args.seed)?;
    let seconds = start.elapsed().as_secs_f64();
    let frames: Vec<Frame> = images
        .into_iter()
        .enumerate()
        .map(|(k, image)| Frame {
            image,
            mask: masks[k % masks.len()].clone(),
            width: side,
            height: side,
            sequence: "generated".into(),
            source: PathBuf::from(format!("generated/{k:05}.png")),
        })
        .collect();
    write(&args.out, &frames).context("--out")?;
    let out = serde_json::json!({
        "model": args.model,
        "out": args.out,
        "frames": frames.len(),
        "masks": masks.len(),
        "alpha": args.alpha,
        "size": side,
        "frames_per_s": frames.len() as f64 / seconds.max(1e-9),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

fn metrics(args: MetricsArgs) -> anyhow::Result<ExitCode> {
    use aorta_perception::segment::{PostSettings, Segmenter};
    use aorta_vegan::dataset::{load, resize};
    use aorta_vegan::metrics::{
        cross_ssim, encoder_features, frechet_distance, grey_histogram, js_distance, kernel_inception_distance,
        mask_fidelity, normalise_features,
    };
    if !(1..=100_000).contains(&args.pairs) {
        anyhow::bail!("--pairs {}: must be in 1..=100000", args.pairs);
    }
    let real = load(&args.real).context("--real")?;
    let synthetic = load(&args.synthetic).context("--synthetic")?;
    if synthetic.width != synthetic.height {
        anyhow::bail!("--synthetic: frames are {}×{}, generated frames are square", synthetic.width, synthetic.height);
    }
    // Both sets compared at the synthetic frames' size.
    let side = synthetic.width;
    let real_frames: Vec<Vec<u8>> = real.frames.iter().map(|f| resize(f, side).image).collect();
    let synthetic_frames: Vec<Vec<u8>> = synthetic.frames.iter().map(|f| f.image.clone()).collect();
    let js = js_distance(
        &grey_histogram(real_frames.iter().map(Vec::as_slice)),
        &grey_histogram(synthetic_frames.iter().map(Vec::as_slice)),
    );
    let ssim = cross_ssim(&real_frames, &synthetic_frames, side, args.pairs, args.seed)?;
    let mut segmenter = match &args.perception_model {
        Some(dir) => Segmenter::load(dir, PostSettings::default()).context("--perception-model")?,
        None => Segmenter::builtin(PostSettings::default())?,
    };
    let fidelity = mask_fidelity(&mut segmenter, &synthetic.frames)?;
    let mut real_features = encoder_features(&mut segmenter, &real_frames, side, side)?;
    let mut synthetic_features = encoder_features(&mut segmenter, &synthetic_frames, side, side)?;
    normalise_features(&mut real_features, &mut synthetic_features);
    let out = serde_json::json!({
        "real": args.real,
        "synthetic": args.synthetic,
        "real_frames": real.frames.len(),
        "synthetic_frames": synthetic.frames.len(),
        "size": side,
        "js_distance": js,
        "cross_ssim": ssim,
        "ssim_pairs": args.pairs,
        "mask_fidelity": fidelity,
        "encoder_frechet_distance": frechet_distance(&real_features, &synthetic_features),
        "encoder_kid": kernel_inception_distance(&real_features, &synthetic_features),
        "perception_model": args.perception_model.as_ref().map_or("built in".into(), |p| p.display().to_string()),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

/// `aorta bench vegan`: training iterations and generation at 128² on the CPU.
#[derive(clap::Args)]
pub struct VeganBenchArgs {
    /// Frames per training batch.
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Timed training iterations (after 2 warm-up ones).
    #[arg(long, default_value_t = 10)]
    iterations: usize,
    /// Timed generation batches of 8 frames (after 2 warm-up ones).
    #[arg(long, default_value_t = 10)]
    generation_batches: usize,
    /// Seed of the networks, frames, masks and noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// Timing statistics of `ms`, per iteration.
fn vegan_timings(mut ms: Vec<f64>) -> serde_json::Value {
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| aorta_runtime::percentile(&ms, q).unwrap_or(f64::NAN);
    let mean = ms.iter().sum::<f64>() / ms.len().max(1) as f64;
    serde_json::json!({ "n": ms.len(), "median_ms": at(0.5), "p90_ms": at(0.9), "mean_ms": mean, "min_ms": ms.first() })
}

/// Runs `aorta bench vegan` (services/vegan/README.md, "Speed"): VeganConfig::cpu() at its
/// last step (128²), α = 1, the real training iteration on `Device::flex().autodiff()` and the
/// real generation on `Device::flex()`; prints JSON.
pub fn vegan_bench(args: VeganBenchArgs) -> anyhow::Result<ExitCode> {
    use aorta_vegan::bench::{GenerationBench, TrainingBench};
    const WARM_UP: usize = 2;
    const GENERATION_BATCH: usize = 8;
    if !(2..=256).contains(&args.batch) {
        anyhow::bail!("--batch must be in 2..=256");
    }
    if !(1..=10_000).contains(&args.iterations) || !(1..=10_000).contains(&args.generation_batches) {
        anyhow::bail!("--iterations and --generation-batches must be in 1..=10000");
    }
    let config = aorta_vegan::model::VeganConfig::cpu();
    let rayon_env = std::env::var("RAYON_NUM_THREADS").ok();
    let cores = std::thread::available_parallelism().map(|t| t.get()).unwrap_or(1);
    // Rayon's own rule: RAYON_NUM_THREADS when it is a positive number, else every core.
    let threads = rayon_env.as_deref().and_then(|v| v.parse::<usize>().ok()).filter(|&t| t > 0).unwrap_or(cores);
    let mut training = TrainingBench::new(&config, args.batch, args.seed)?;
    let side = training.side();
    let (g_params, d_params) = training.parameters();
    eprintln!("bench vegan: {side}², batch {}, {threads} threads: training …", args.batch);
    let mut iteration_ms = Vec::with_capacity(args.iterations);
    let mut last = None;
    for k in 0..WARM_UP + args.iterations {
        let t = std::time::Instant::now();
        let report = training.iteration()?;
        if k >= WARM_UP {
            iteration_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        last = Some(report);
    }
    let train_s = iteration_ms.iter().sum::<f64>() / 1e3;
    eprintln!("bench vegan: generation …");
    let mut generation = GenerationBench::new(&config, args.seed)?;
    for _ in 0..WARM_UP {
        generation.generate(GENERATION_BATCH)?;
    }
    let mut batch_ms = Vec::with_capacity(args.generation_batches);
    for _ in 0..args.generation_batches {
        let t = std::time::Instant::now();
        generation.generate(GENERATION_BATCH)?;
        batch_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let generation_s = batch_ms.iter().sum::<f64>() / 1e3;
    let out = serde_json::json!({
        "benchmark": "vegan",
        "config": config,
        "resolution": side,
        "threads": threads,
        "cores": cores,
        "rayon_num_threads": rayon_env,
        "parameters": { "generator": g_params, "discriminator": d_params },
        "training": {
            "what": "one discriminator update on detached fakes + one generator update (train::iteration), Adam, α 1, Device::flex().autodiff()",
            "batch": args.batch,
            "warm_up": WARM_UP,
            "images_per_s": (args.batch * args.iterations) as f64 / train_s.max(1e-9),
            "iteration": vegan_timings(iteration_ms),
            "last_losses": last.map(|r| serde_json::json!({ "d": r.loss_d, "g": r.loss_g, "d_accuracy": r.d_accuracy })),
        },
        "generation": {
            "what": "train::generate, α 1, Device::flex(), frames read back as 8-bit",
            "batch": GENERATION_BATCH,
            "warm_up": WARM_UP,
            "frames_per_s": (GENERATION_BATCH * args.generation_batches) as f64 / generation_s.max(1e-9),
            "batch_timing": vegan_timings(batch_ms),
        },
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}
