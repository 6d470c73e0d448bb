//! Progressive training (thesis §3.2–3.3): one step per resolution, 4×4 first, each step's new
//! blocks faded in (α from 0 at the step's first batch to 1 at its last), both networks trained
//! with the RaSGAN losses ([`crate::loss`]) by Adam, the learning rate falling geometrically from
//! the first step's to the last's (the thesis: 1e-3 early, 1e-4 at the end).
//!
//! Where the thesis is silent: Adam with β₁ = 0, β₂ = 0.99 (ProGAN's: momentum makes the
//! adversarial game oscillate), one discriminator update per generator update, batch size 16.
//!
//! **Schedule.** The thesis trained 10, 10, 20, 20, 30, 50, 60 and 80 epochs of 3300 frames at
//! 4², 8², …, 512². Here a step sees the same *number of frames* as the thesis' step, times
//! `schedule_scale` (1: as the thesis; [`CPU_SCHEDULE_SCALE`] by default), as whole epochs of
//! the dataset at hand — so a small dataset is passed over more often.
//!
//! **Outputs** in the model directory: `model.json` (the configuration and where training
//! stands), `generator.bpk` and `discriminator.bpk` (after every epoch), `history.csv` (per
//! epoch: step, resolution, α, both losses, the discriminator's accuracy, learning rate,
//! seconds), `losses.png`, and `samples/step<S>_<R>px.png` after every step: the same noise and
//! masks each time, the mask outlined in green. Training resumes from the last finished epoch
//! (`resume`; Adam's moments start afresh, as at every step).
//!
//! Deterministic for a seed: the initialisation ([`crate::model::initialise`]), the shuffling
//! and the noise come from [`TrainSettings::seed`].

use std::io::Write;
use std::path::{Path, PathBuf};

use aorta_perception::overlay::{Rgb, RgbCanvas};
use aorta_sim::rng::SplitMix64;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Device, Tensor, TensorData};

use crate::dataset::{Frame, resize};
use crate::loss::{discriminator_accuracy, discriminator_loss, generator_loss};
use crate::model::{Discriminator, Generator, VeganConfig, initialise, mask_pyramid, resolution};

/// The thesis' epochs per step (4² … 512²) of its 3300-frame dataset.
pub const THESIS_EPOCHS: [usize; 8] = [10, 10, 20, 20, 30, 50, 60, 80];
/// Frames of the thesis' training set.
pub const THESIS_FRAMES: usize = 3300;
/// [`TrainSettings::schedule_scale`] by default: 4 % of the thesis' frames per step reaches
/// 128×128 in about 54 min on this project's 2-core machine (measured per-frame costs of a
/// generator + discriminator update: 0.003, 0.017, 0.053, 0.12, 0.18 and 0.31 s from 4² to
/// 128², batch 16; services/vegan/README.md).
pub const CPU_SCHEDULE_SCALE: f64 = 0.04;
/// `model.json`'s schema.
pub const MODEL_SCHEMA: &str = "aorta.vegan.model.v1";
/// The generator's weights in a model directory.
pub const GENERATOR_FILE: &str = "generator.bpk";
/// The discriminator's weights in a model directory.
pub const DISCRIMINATOR_FILE: &str = "discriminator.bpk";
/// The description of a model directory.
pub const MODEL_FILE: &str = "model.json";

/// Errors of training and of reading a model.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A setting is unusable.
    #[error("{0}")]
    Settings(String),
    /// The data cannot train this configuration.
    #[error("{0}")]
    Data(String),
    /// A file could not be written.
    #[error("{path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        reason: String,
    },
    /// A model directory is unreadable or inconsistent.
    #[error("{path}: {reason}")]
    Model {
        /// The file.
        path: PathBuf,
        /// The cause.
        reason: String,
    },
    /// A loss became NaN or infinite.
    #[error("{0}")]
    Diverged(String),
}

/// Settings of a training run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSettings {
    /// Network shape (its steps set the largest resolution).
    pub config: VeganConfig,
    /// Frames seen per step relative to the thesis' (module doc).
    pub schedule_scale: f64,
    /// Frames per batch.
    pub batch_size: usize,
    /// Learning rate of the first step.
    pub learning_rate_first: f64,
    /// Learning rate of the last step.
    pub learning_rate_last: f64,
    /// Seed of initialisation, shuffling and noise.
    pub seed: u64,
}

impl Default for TrainSettings {
    fn default() -> Self {
        Self {
            config: VeganConfig::cpu(),
            schedule_scale: CPU_SCHEDULE_SCALE,
            batch_size: 16,
            learning_rate_first: 1e-3,
            learning_rate_last: 1e-4,
            seed: 1,
        }
    }
}

impl TrainSettings {
    /// Checks the settings; the message names the setting.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: String| Err(TrainError::Settings(m));
        self.config.validate().map_err(TrainError::Settings)?;
        if !(self.schedule_scale.is_finite() && self.schedule_scale > 0.0 && self.schedule_scale <= 100.0) {
            return bad(format!("schedule scale {} outside (0, 100]", self.schedule_scale));
        }
        if !(2..=256).contains(&self.batch_size) {
            return bad(format!(
                "batch size {} outside 2..=256 (the relativistic loss needs a batch mean)",
                self.batch_size
            ));
        }
        for (name, lr) in [("first", self.learning_rate_first), ("last", self.learning_rate_last)] {
            if !(lr > 0.0 && lr < 1.0) {
                return bad(format!("learning rate ({name} step) {lr} outside (0, 1)"));
            }
        }
        Ok(())
    }

    /// Epochs of step `step` over `frames` frames (module doc), at least one.
    pub fn epochs(&self, step: usize, frames: usize) -> usize {
        let seen = THESIS_EPOCHS[step.min(THESIS_EPOCHS.len() - 1)] as f64 * THESIS_FRAMES as f64 * self.schedule_scale;
        ((seen / frames.max(1) as f64).round() as usize).max(1)
    }

    /// Learning rate of step `step`: geometric from the first step's to the last's.
    pub fn learning_rate(&self, step: usize) -> f64 {
        let last = self.config.steps().saturating_sub(1).max(1) as f64;
        let t = (step as f64 / last).min(1.0);
        self.learning_rate_first * (self.learning_rate_last / self.learning_rate_first).powf(t)
    }
}

/// One epoch's figures.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpochRecord {
    /// Step (0: 4×4).
    pub step: usize,
    /// Resolution, px.
    pub resolution: usize,
    /// Epoch within the step, from 1.
    pub epoch: usize,
    /// α at the epoch's end.
    pub alpha: f64,
    /// Mean discriminator loss.
    pub loss_d: f64,
    /// Mean generator loss.
    pub loss_g: f64,
    /// Mean discriminator accuracy on its batches (½: it cannot tell).
    pub d_accuracy: f64,
    /// Learning rate.
    pub learning_rate: f64,
    /// Wall time of the epoch, s (measured by the caller's clock).
    pub seconds: f64,
}

/// `model.json`: the configuration, the settings and how far training got.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelInfo {
    /// [`MODEL_SCHEMA`].
    pub schema: String,
    /// The settings it was trained with.
    pub settings: TrainSettings,
    /// Frames it was trained on.
    pub frames: usize,
    /// Every finished epoch, in order.
    pub history: Vec<EpochRecord>,
}

impl ModelInfo {
    /// The step and epoch to continue from: after the last finished epoch.
    fn next(&self, frames: usize) -> (usize, usize) {
        match self.history.last() {
            None => (0, 1),
            Some(r) if r.epoch >= self.settings.epochs(r.step, frames) => (r.step + 1, 1),
            Some(r) => (r.step, r.epoch + 1),
        }
    }

    /// Whether every step has been trained.
    pub fn finished(&self) -> bool {
        self.next(self.frames).0 >= self.settings.config.steps()
    }
}

/// What training reports while it runs.
#[derive(Clone, Debug)]
pub enum TrainEvent {
    /// A batch is done.
    Batch {
        /// Step.
        step: usize,
        /// Epoch within the step, from 1.
        epoch: usize,
        /// Epochs of the step.
        epochs: usize,
        /// Batch within the epoch, from 1.
        batch: usize,
        /// Batches per epoch.
        batches: usize,
    },
    /// An epoch is done.
    Epoch(EpochRecord),
    /// A step is done; its sample grid is at this path.
    Step {
        /// Step.
        step: usize,
        /// The sample grid.
        samples: PathBuf,
    },
}

/// A training set at one resolution: images in [−1, 1] and masks in {0, 1}, `[n, 1, R, R]`.
struct Resolution {
    side: usize,
    images: Vec<f32>,
    masks: Vec<f32>,
}

impl Resolution {
    fn new(frames: &[Frame], side: usize) -> Self {
        let (mut images, mut masks) = (Vec::new(), Vec::new());
        for f in frames {
            let r = resize(f, side);
            images.extend(r.image.iter().map(|&p| f32::from(p) / 127.5 - 1.0));
            masks.extend(r.mask.iter().map(|&m| f32::from(u8::from(m))));
        }
        Self { side, images, masks }
    }

    /// Frames `indices` as tensors on `device`.
    fn batch(&self, indices: &[usize], device: &Device) -> (Tensor<4>, Tensor<4>) {
        let n = self.side * self.side;
        let gather =
            |v: &[f32]| indices.iter().flat_map(|&i| v[i * n..(i + 1) * n].iter().copied()).collect::<Vec<_>>();
        let shape = [indices.len(), 1, self.side, self.side];
        (
            Tensor::from_data(TensorData::new(gather(&self.images), shape), device),
            Tensor::from_data(TensorData::new(gather(&self.masks), shape), device),
        )
    }
}

/// Standard normal noise `[batch, latent]`.
fn noise(rng: &mut SplitMix64, batch: usize, latent: usize, device: &Device) -> Tensor<2> {
    let data: Vec<f32> = (0..batch * latent).map(|_| rng.normal() as f32).collect();
    Tensor::from_data(TensorData::new(data, [batch, latent]), device)
}

fn write_err(path: &Path) -> impl Fn(String) -> TrainError + '_ {
    move |reason| TrainError::Write { path: path.to_path_buf(), reason }
}

/// Trains on `frames` into `out` (module doc); `clock` gives seconds for the epochs' times and
/// the budget; with `resume`, continues the run whose `model.json` is in `out` (its settings
/// are used, not `settings`); with `budget_s`, stops after the first epoch that ends past it
/// (resume later). Returns the model's description ([`ModelInfo::finished`]: all steps done).
pub fn train(
    frames: &[Frame],
    settings: &TrainSettings,
    out: &Path,
    resume: bool,
    budget_s: Option<f64>,
    clock: &dyn Fn() -> f64,
    on_event: &mut dyn FnMut(&TrainEvent),
) -> Result<ModelInfo, TrainError> {
    let run_started = clock();
    if frames.len() < 2 {
        return Err(TrainError::Data(format!("{} frames: training needs at least 2", frames.len())));
    }
    let device = Device::flex().autodiff();
    let (mut info, mut g, mut d) = if resume {
        let (info, g, d) = load_training(out, &device)?;
        if info.frames != frames.len() {
            return Err(TrainError::Data(format!(
                "{}: the run was trained on {} frames, this dataset has {}",
                out.join(MODEL_FILE).display(),
                info.frames,
                frames.len()
            )));
        }
        (info, g, d)
    } else {
        settings.validate()?;
        let info = ModelInfo {
            schema: MODEL_SCHEMA.into(),
            settings: settings.clone(),
            frames: frames.len(),
            history: Vec::new(),
        };
        let (g, d) = initialise(&settings.config, &device, settings.seed);
        (info, g, d)
    };
    let s = info.settings.clone();
    std::fs::create_dir_all(out.join("samples")).map_err(|e| write_err(out)(e.to_string()))?;
    let (first_step, first_epoch) = info.next(frames.len());
    // The noise and masks of every sample grid.
    let sample_count = frames.len().min(8);
    let mut sample_rng = SplitMix64::new(s.seed ^ 0x5A3E);
    let sample_noise: Vec<f32> = (0..sample_count * s.config.latent).map(|_| sample_rng.normal() as f32).collect();
    for step in first_step..s.config.steps() {
        let data = Resolution::new(frames, resolution(step));
        let epochs = s.epochs(step, frames.len());
        let lr = s.learning_rate(step);
        let batches = frames.len().div_ceil(s.batch_size);
        let mut optimisers = Optimisers::new();
        // The run's generator, re-seeded per epoch so a resumed run draws what the whole would.
        for epoch in (if step == first_step { first_epoch } else { 1 })..=epochs {
            let started = clock();
            let mut rng = SplitMix64::new(s.seed ^ ((step as u64) << 32) ^ epoch as u64);
            let mut order: Vec<usize> = (0..frames.len()).collect();
            for i in (1..order.len()).rev() {
                order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
            }
            let (mut sum_d, mut sum_g, mut sum_acc, mut counted) = (0.0, 0.0, 0.0, 0usize);
            let mut alpha = 1.0;
            for (b, batch) in order.chunks(s.batch_size).filter(|c| c.len() >= 2).enumerate() {
                let done = ((epoch - 1) * batches + b + 1) as f64 / (epochs * batches) as f64;
                alpha = if step == 0 { 1.0 } else { done.min(1.0) };
                let (real, mask) = data.batch(batch, &device);
                let at = Iteration { step, epoch, alpha, learning_rate: lr };
                let report;
                (g, d, report) = iteration(g, d, &mut optimisers, real, mask, &mut rng, at)?;
                sum_d += report.loss_d;
                sum_g += report.loss_g;
                sum_acc += report.d_accuracy;
                counted += 1;
                on_event(&TrainEvent::Batch { step, epoch, epochs, batch: b + 1, batches });
            }
            let n = counted.max(1) as f64;
            let record = EpochRecord {
                step,
                resolution: data.side,
                epoch,
                alpha,
                loss_d: sum_d / n,
                loss_g: sum_g / n,
                d_accuracy: sum_acc / n,
                learning_rate: lr,
                seconds: clock() - started,
            };
            let ended = started + record.seconds;
            info.history.push(record.clone());
            save(out, &info, &g, &d)?;
            on_event(&TrainEvent::Epoch(record));
            if budget_s.is_some_and(|b| ended - run_started >= b) {
                if epoch == epochs {
                    write_samples(
                        out,
                        &g,
                        &data,
                        &sample_noise,
                        sample_count,
                        step,
                        s.config.latent,
                        &device,
                        on_event,
                    )?;
                }
                return Ok(info);
            }
        }
        write_samples(out, &g, &data, &sample_noise, sample_count, step, s.config.latent, &device, on_event)?;
    }
    Ok(info)
}

/// Adam's state for both networks (module doc: β₁ = 0, β₂ = 0.99, ε = 10⁻⁸), fresh at every
/// step.
pub struct Optimisers {
    generator: ModuleOptimizer,
    discriminator: ModuleOptimizer,
}

impl Optimisers {
    /// Both optimisers with no moments yet.
    pub fn new() -> Self {
        Self { generator: adam().init(), discriminator: adam().init() }
    }
}

impl Default for Optimisers {
    /// [`Optimisers::new`].
    fn default() -> Self {
        Self::new()
    }
}

/// Where a training iteration stands in the schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Iteration {
    /// Step (resolution `4·2^step`).
    pub step: usize,
    /// Epoch within the step, from 1 (named when a loss diverges).
    pub epoch: usize,
    /// Fade-in α ∈ [0, 1].
    pub alpha: f64,
    /// Adam's learning rate for both networks.
    pub learning_rate: f64,
}

/// What a training iteration measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IterationReport {
    /// The discriminator's loss, before its update.
    pub loss_d: f64,
    /// The generator's loss, against the updated discriminator.
    pub loss_g: f64,
    /// The discriminator's accuracy on the batch, before its update
    /// ([`discriminator_accuracy`]).
    pub d_accuracy: f64,
}

/// One training iteration of [`train`] on a batch of real frames `real` with their masks
/// `mask` (both `[B, 1, R, R]`, R step `at.step`'s resolution, on an autodiff device): the
/// discriminator updated against generated frames it cannot pass gradients into, then the
/// generator updated against the updated discriminator, each from fresh noise of `rng`.
/// Returns both networks after their updates and the losses; a non-finite loss is
/// [`TrainError::Diverged`].
pub fn iteration(
    g: Generator,
    d: Discriminator,
    optimisers: &mut Optimisers,
    real: Tensor<4>,
    mask: Tensor<4>,
    rng: &mut SplitMix64,
    at: Iteration,
) -> Result<(Generator, Discriminator, IterationReport), TrainError> {
    let Iteration { step, epoch, alpha, learning_rate: lr } = at;
    let [batch, _, _, _] = real.dims();
    let device = real.device();
    let pyramid = mask_pyramid(mask.clone(), step);
    // The discriminator against frames the generator may not change.
    let fake = g.forward(noise(rng, batch, g.latent(), &device), &pyramid, step, alpha);
    let real_logits = d.forward(real.clone(), mask.clone(), step, alpha);
    let fake_logits = d.forward(fake.detach(), mask.clone(), step, alpha);
    let d_accuracy = discriminator_accuracy(&values(&real_logits)?, &values(&fake_logits)?);
    let loss_d = discriminator_loss(real_logits, fake_logits);
    let value_d = finite(loss_d.clone().into_scalar::<f32>(), "discriminator", step, epoch)?;
    let grads = GradientsParams::from_grads(loss_d.backward(), &d);
    let d = optimisers.discriminator.step(lr, d, grads);
    // The generator against the updated discriminator.
    let fake = g.forward(noise(rng, batch, g.latent(), &device), &pyramid, step, alpha);
    let loss_g = generator_loss(d.forward(real, mask.clone(), step, alpha), d.forward(fake, mask, step, alpha));
    let value_g = finite(loss_g.clone().into_scalar::<f32>(), "generator", step, epoch)?;
    let grads = GradientsParams::from_grads(loss_g.backward(), &g);
    let g = optimisers.generator.step(lr, g, grads);
    Ok((g, d, IterationReport { loss_d: value_d, loss_g: value_g, d_accuracy }))
}

/// The sample grid of a finished step (module doc).
#[allow(clippy::too_many_arguments)]
fn write_samples(
    out: &Path,
    g: &Generator,
    data: &Resolution,
    sample_noise: &[f32],
    count: usize,
    step: usize,
    latent: usize,
    device: &Device,
    on_event: &mut dyn FnMut(&TrainEvent),
) -> Result<(), TrainError> {
    let samples = out.join("samples").join(format!("step{step}_{}px.png", data.side));
    let z = Tensor::from_data(TensorData::new(sample_noise.to_vec(), [count, latent]), device);
    let (_, mask) = data.batch(&(0..count).collect::<Vec<_>>(), device);
    let frames_out = g.valid().forward(z.inner(), &mask_pyramid(mask.inner(), step), step, 1.0);
    sample_grid(&values4(&frames_out)?, &data.masks[..count * data.side * data.side], data.side)
        .save_png(&samples)
        .map_err(write_err(&samples))?;
    on_event(&TrainEvent::Step { step, samples });
    Ok(())
}

fn adam() -> AdamConfig {
    AdamConfig::new().with_beta_1(0.0).with_beta_2(0.99).with_epsilon(1e-8)
}

fn finite(value: f32, which: &str, step: usize, epoch: usize) -> Result<f64, TrainError> {
    if value.is_finite() {
        Ok(f64::from(value))
    } else {
        Err(TrainError::Diverged(format!(
            "the {which} loss became {value} at step {step}, epoch {epoch}: lower the learning rate"
        )))
    }
}

fn values(t: &Tensor<2>) -> Result<Vec<f32>, TrainError> {
    t.clone().into_data().try_to_vec::<f32>().map_err(|e| TrainError::Diverged(format!("logits: {e:?}")))
}

fn values4(t: &Tensor<4>) -> Result<Vec<f32>, TrainError> {
    t.clone().into_data().try_to_vec::<f32>().map_err(|e| TrainError::Diverged(format!("frames: {e:?}")))
}

/// Writes `model.json` and both networks' weights.
fn save(out: &Path, info: &ModelInfo, g: &Generator, d: &Discriminator) -> Result<(), TrainError> {
    let path = out.join(MODEL_FILE);
    let text = serde_json::to_string_pretty(info).map_err(|e| write_err(&path)(e.to_string()))?;
    std::fs::write(&path, text + "\n").map_err(|e| write_err(&path)(e.to_string()))?;
    let gp = out.join(GENERATOR_FILE);
    g.valid().save_file(&gp).map_err(|e| write_err(&gp)(e.to_string()))?;
    let dp = out.join(DISCRIMINATOR_FILE);
    d.valid().save_file(&dp).map_err(|e| write_err(&dp)(e.to_string()))?;
    write_history(out, &info.history)
}

fn model_err(path: &Path) -> impl Fn(String) -> TrainError + '_ {
    move |reason| TrainError::Model { path: path.to_path_buf(), reason }
}

/// Reads `model.json` of a model directory (its schema and settings checked).
pub fn read_info(dir: &Path) -> Result<ModelInfo, TrainError> {
    let path = dir.join(MODEL_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| model_err(&path)(e.to_string()))?;
    let info: ModelInfo = serde_json::from_str(&text).map_err(|e| model_err(&path)(e.to_string()))?;
    if info.schema != MODEL_SCHEMA {
        return Err(model_err(&path)(format!("schema {:?}, expected {MODEL_SCHEMA:?}", info.schema)));
    }
    info.settings.validate().map_err(|e| model_err(&path)(e.to_string()))?;
    Ok(info)
}

fn load_module<M: Module>(module: M, path: &Path) -> Result<M, TrainError> {
    let bytes = std::fs::read(path).map_err(|e| model_err(path)(e.to_string()))?;
    let record = ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| model_err(path)(format!("not a burnpack file: {e}")))?;
    module.try_load_record(record).map_err(|e| model_err(path)(format!("not weights of this configuration: {e}")))
}

/// The generator of a model directory, for inference on `device`.
pub fn load_generator(dir: &Path, device: &Device) -> Result<(ModelInfo, Generator), TrainError> {
    let info = read_info(dir)?;
    let g = load_module(Generator::to_load(&info.settings.config, device), &dir.join(GENERATOR_FILE))?;
    Ok((info, g))
}

fn load_training(dir: &Path, device: &Device) -> Result<(ModelInfo, Generator, Discriminator), TrainError> {
    let (info, g) = load_generator(dir, device)?;
    let d = load_module(Discriminator::to_load(&info.settings.config, device), &dir.join(DISCRIMINATOR_FILE))?;
    Ok((info, g, d))
}

/// Writes `history.csv` and `losses.png`.
fn write_history(out: &Path, history: &[EpochRecord]) -> Result<(), TrainError> {
    let path = out.join("history.csv");
    let mut text = String::from("step,resolution,epoch,alpha,loss_d,loss_g,d_accuracy,learning_rate,seconds\n");
    for r in history {
        text += &format!(
            "{},{},{},{:.4},{:.5},{:.5},{:.4},{:.6},{:.2}\n",
            r.step, r.resolution, r.epoch, r.alpha, r.loss_d, r.loss_g, r.d_accuracy, r.learning_rate, r.seconds
        );
    }
    let mut f = std::fs::File::create(&path).map_err(|e| write_err(&path)(e.to_string()))?;
    f.write_all(text.as_bytes()).map_err(|e| write_err(&path)(e.to_string()))?;
    let curve = out.join("losses.png");
    loss_curves(history).save_png(&curve).map_err(write_err(&curve))
}

const BACKGROUND: Rgb = [20, 22, 28];
const GREEN: Rgb = [60, 220, 90];
const CYAN: Rgb = [40, 200, 240];
const YELLOW: Rgb = [250, 210, 40];
const GREY: Rgb = [150, 150, 150];

/// Both losses (left, 0–3) and the discriminator's accuracy (right, 0–1) per epoch, the steps'
/// starts marked with their resolution.
fn loss_curves(history: &[EpochRecord]) -> RgbCanvas {
    let (w, h) = (900usize, 360usize);
    let mut c = RgbCanvas::new(w, h, BACKGROUND);
    let n = history.len().max(2) as f64 - 1.0;
    let panels = [(40.0, 3.0, "LOSS D (CYAN) G (YELLOW)"), (480.0, 1.0, "D ACCURACY")];
    let (pw, top, bottom) = (380.0, 40.0, 320.0);
    for (x0, _, title) in panels {
        c.text(x0 as i64, 12, 2, GREY, title);
        c.line((x0, bottom), (x0 + pw, bottom), 1, GREY);
        c.line((x0, top), (x0, bottom), 1, GREY);
    }
    let at = |x0: f64, full: f64, i: usize, v: f64| {
        (x0 + pw * i as f64 / n, bottom - (bottom - top) * (v / full).clamp(0.0, 1.0))
    };
    for (i, r) in history.iter().enumerate() {
        if i == 0 || history[i - 1].step != r.step {
            let (x, _) = at(panels[0].0, 1.0, i, 0.0);
            c.line((x, top), (x, bottom), 1, [60, 60, 70]);
            c.text(x as i64 + 2, bottom as i64 + 6, 1, GREY, &r.resolution.to_string());
        }
        if i == 0 {
            continue;
        }
        let p = &history[i - 1];
        for (x0, full, colour, prev, cur) in [
            (panels[0].0, panels[0].1, CYAN, p.loss_d, r.loss_d),
            (panels[0].0, panels[0].1, YELLOW, p.loss_g, r.loss_g),
            (panels[1].0, panels[1].1, GREEN, p.d_accuracy, r.d_accuracy),
        ] {
            c.line(at(x0, full, i - 1, prev), at(x0, full, i, cur), 2, colour);
        }
    }
    c
}

/// Generated frames (`[n, 1, R, R]` in [−1, 1]) side by side in rows of four, each scaled up to
/// at least 128 px, its mask's outline in green.
pub fn sample_grid(frames: &[f32], masks: &[f32], side: usize) -> RgbCanvas {
    let n = frames.len() / (side * side).max(1);
    let scale = (128 / side).max(1);
    let cell = side * scale;
    let cols = n.clamp(1, 4);
    let rows = n.div_ceil(cols).max(1);
    let mut c = RgbCanvas::new(cols * (cell + 4) + 4, rows * (cell + 4) + 4, BACKGROUND);
    for k in 0..n {
        let (ox, oy) = (4 + (k % cols) * (cell + 4), 4 + (k / cols) * (cell + 4));
        let frame = &frames[k * side * side..(k + 1) * side * side];
        let mask = &masks[k * side * side..(k + 1) * side * side];
        let inside = |x: i64, y: i64| {
            x >= 0 && y >= 0 && (x as usize) < side && (y as usize) < side && mask[y as usize * side + x as usize] > 0.5
        };
        for y in 0..cell {
            for x in 0..cell {
                let (sx, sy) = (x / scale, y / scale);
                let grey = ((frame[sy * side + sx] + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8;
                let (ix, iy) = (sx as i64, sy as i64);
                let edge = inside(ix, iy)
                    && [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().any(|(dx, dy)| !inside(ix + dx, iy + dy));
                c.set((ox + x) as i64, (oy + y) as i64, if edge { GREEN } else { [grey; 3] });
            }
        }
    }
    c
}

/// `n` frames (8-bit grey, `R`×`R` with R the generator's largest resolution) generated from
/// `masks` (each `R·R` booleans, used in turn) with noise from `seed`, faded in with `alpha`:
/// the last step's output weighted α, the step before it up-sampled weighted 1 − α (the
/// thesis' α splits, §3.3).
pub fn generate(
    generator: &Generator,
    masks: &[Vec<bool>],
    side: usize,
    alpha: f64,
    n: usize,
    seed: u64,
    device: &Device,
) -> Result<Vec<Vec<u8>>, TrainError> {
    let step = generator.steps() - 1;
    if resolution(step) != side {
        return Err(TrainError::Data(format!(
            "masks are {side}×{side} px, the generator makes {r}×{r}",
            r = resolution(step)
        )));
    }
    if masks.is_empty() {
        return Err(TrainError::Data("no masks to generate from".into()));
    }
    if let Some((k, m)) = masks.iter().enumerate().find(|(_, m)| m.len() != side * side) {
        return Err(TrainError::Data(format!("mask {k} has {} pixels, {side}×{side} expected", m.len())));
    }
    if !(0.0..=1.0).contains(&alpha) {
        return Err(TrainError::Settings(format!("alpha {alpha} outside [0, 1]")));
    }
    let mut rng = SplitMix64::new(seed);
    let mut out = Vec::with_capacity(n);
    let batch = 8;
    for start in (0..n).step_by(batch) {
        let count = batch.min(n - start);
        let mask: Vec<f32> = (start..start + count)
            .flat_map(|k| masks[k % masks.len()].iter().map(|&m| f32::from(u8::from(m))))
            .collect();
        let mask = Tensor::from_data(TensorData::new(mask, [count, 1, side, side]), device);
        let frames = generator.forward(
            noise(&mut rng, count, generator.latent(), device),
            &mask_pyramid(mask, step),
            step,
            alpha,
        );
        let values = values4(&frames)?;
        out.extend(
            values
                .chunks(side * side)
                .map(|f| f.iter().map(|v| ((v + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8).collect()),
        );
    }
    Ok(out)
}

/// A trained generator on the CPU, ready to generate frames.
pub struct TrainedGenerator {
    /// The model's description.
    pub info: ModelInfo,
    generator: Generator,
    device: Device,
}

impl TrainedGenerator {
    /// The generator of model directory `dir` (see [`load_generator`]).
    pub fn open(dir: &Path) -> Result<Self, TrainError> {
        let device = Device::flex();
        let (info, generator) = load_generator(dir, &device)?;
        Ok(Self { info, generator, device })
    }

    /// Side of the frames it makes, px.
    pub fn side(&self) -> usize {
        self.info.settings.config.max_resolution()
    }

    /// [`generate`] with this generator.
    pub fn generate(&self, masks: &[Vec<bool>], alpha: f64, n: usize, seed: u64) -> Result<Vec<Vec<u8>>, TrainError> {
        generate(&self.generator, masks, self.side(), alpha, n, seed, &self.device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames with a dark disc (the lumen) in speckle, its mask, at 32 px.
    fn frames(n: usize) -> Vec<Frame> {
        let mut rng = SplitMix64::new(3);
        let side = 32;
        (0..n)
            .map(|k| {
                let (cx, cy, r) = (rng.range(10.0, 22.0), rng.range(10.0, 22.0), rng.range(4.0, 7.0));
                let (mut image, mut mask) = (Vec::new(), Vec::new());
                for i in 0..side * side {
                    let (x, y) = ((i % side) as f64, (i / side) as f64);
                    let inside = (x - cx).hypot(y - cy) <= r;
                    image.push(if inside { 20 } else { 90 + (rng.uniform() * 120.0) as u8 });
                    mask.push(inside);
                }
                Frame {
                    image,
                    mask,
                    width: side,
                    height: side,
                    sequence: format!("s{}", k / 4),
                    source: format!("{k}.png").into(),
                }
            })
            .collect()
    }

    fn tiny() -> TrainSettings {
        TrainSettings {
            config: VeganConfig { latent: 8, channels: vec![8, 8, 8, 4] },
            schedule_scale: 0.001,
            batch_size: 4,
            ..TrainSettings::default()
        }
    }

    #[test]
    fn a_short_run_trains_every_step_writes_its_outputs_and_the_discriminator_learns() {
        let dir = tempfile::tempdir().unwrap();
        let data = frames(12);
        let settings = tiny();
        let mut epochs = Vec::new();
        let info = train(&data, &settings, dir.path(), false, None, &|| 0.0, &mut |e| {
            if let TrainEvent::Epoch(r) = e {
                epochs.push(r.clone());
            }
        })
        .unwrap();
        assert!(info.finished());
        assert_eq!(epochs, info.history);
        assert_eq!(epochs.iter().map(|r| r.resolution).collect::<std::collections::BTreeSet<_>>().len(), 4);
        assert!(epochs.iter().all(|r| r.loss_d.is_finite() && r.loss_g.is_finite()));
        // The discriminator is right more often than chance at some point.
        assert!(epochs.iter().any(|r| r.d_accuracy > 0.6), "{epochs:?}");
        // α reaches 1 at every step's end.
        for step in 1..4 {
            let last = epochs.iter().rev().find(|r| r.step == step).unwrap();
            assert!((last.alpha - 1.0).abs() < 1e-9);
        }
        for f in [MODEL_FILE, GENERATOR_FILE, DISCRIMINATOR_FILE, "history.csv", "losses.png", "samples/step3_32px.png"]
        {
            assert!(dir.path().join(f).is_file(), "{f}");
        }
        // Generation from the saved model: frames of the mask's size, deterministic per seed.
        let device = Device::flex();
        let (_, g) = load_generator(dir.path(), &device).unwrap();
        let masks: Vec<Vec<bool>> = data.iter().map(|f| f.mask.clone()).collect();
        let a = generate(&g, &masks, 32, 0.9, 3, 5, &device).unwrap();
        assert_eq!(a.len(), 3);
        assert!(a.iter().all(|f| f.len() == 32 * 32));
        assert_eq!(a, generate(&g, &masks, 32, 0.9, 3, 5, &device).unwrap());
        assert_ne!(a, generate(&g, &masks, 32, 0.2, 3, 5, &device).unwrap());
        assert!(generate(&g, &masks, 64, 0.9, 1, 5, &device).unwrap_err().to_string().contains("64×64"));
    }

    #[test]
    fn a_run_stopped_by_its_budget_resumes_to_the_same_model() {
        let data = frames(8);
        let settings = TrainSettings { config: VeganConfig { latent: 8, channels: vec![8, 8, 4] }, ..tiny() };
        let whole = tempfile::tempdir().unwrap();
        let uninterrupted = train(&data, &settings, whole.path(), false, None, &|| 0.0, &mut |_| {}).unwrap();
        // A clock that advances one second per reading: each epoch reads it twice, so a budget of
        // 2·E₀ s stops the run at the end of step 0 (Adam restarts at every step, as on resume).
        let ticks = std::cell::Cell::new(0.0);
        let clock = || {
            ticks.set(ticks.get() + 1.0);
            ticks.get()
        };
        let e0 = settings.epochs(0, data.len());
        let dir = tempfile::tempdir().unwrap();
        let stopped = train(&data, &settings, dir.path(), false, Some(2.0 * e0 as f64), &clock, &mut |_| {}).unwrap();
        assert!(!stopped.finished());
        assert_eq!(stopped.history.len(), e0);
        assert!(dir.path().join("samples/step0_4px.png").is_file());
        // Resuming needs the same frames.
        let err = train(&data[..6], &settings, dir.path(), true, None, &|| 0.0, &mut |_| {}).unwrap_err();
        assert!(err.to_string().contains("8 frames"), "{err}");
        let resumed = train(&data, &settings, dir.path(), true, None, &|| 0.0, &mut |_| {}).unwrap();
        assert!(resumed.finished());
        let losses =
            |i: &ModelInfo| i.history.iter().map(|r| (r.step, r.epoch, r.loss_d, r.loss_g)).collect::<Vec<_>>();
        assert_eq!(losses(&resumed), losses(&uninterrupted));
        // The same weights (the files differ only in burn's random parameter ids).
        let device = Device::flex();
        let masks: Vec<Vec<bool>> = data.iter().map(|f| resize(f, 16).mask).collect();
        assert!(
            generate(&load_generator(dir.path(), &device).unwrap().1, &[vec![true; 4]], 16, 1.0, 1, 9, &device)
                .unwrap_err()
                .to_string()
                .contains("mask 0 has 4 pixels")
        );
        let frames_of =
            |d: &Path| generate(&load_generator(d, &device).unwrap().1, &masks, 16, 1.0, 4, 9, &device).unwrap();
        assert_eq!(frames_of(dir.path()), frames_of(whole.path()));
        // A model directory with foreign weights is refused by name.
        std::fs::write(dir.path().join(GENERATOR_FILE), b"not weights").unwrap();
        let err = load_generator(dir.path(), &Device::flex()).unwrap_err();
        assert!(err.to_string().contains(GENERATOR_FILE), "{err}");
    }

    #[test]
    fn settings_are_checked_and_the_schedule_follows_the_thesis() {
        let s = TrainSettings::default();
        assert!(s.validate().is_ok());
        // Step 5 (128²): 50 thesis epochs of 3300 frames, 4 % of that, over 300 frames.
        assert_eq!(s.epochs(5, 300), 22);
        assert!((s.learning_rate(0) - 1e-3).abs() < 1e-12 && (s.learning_rate(5) - 1e-4).abs() < 1e-12);
        assert!(TrainSettings { batch_size: 1, ..s.clone() }.validate().unwrap_err().to_string().contains("batch"));
        assert!(
            TrainSettings { schedule_scale: 0.0, ..s.clone() }.validate().unwrap_err().to_string().contains("schedule")
        );
        assert!(TrainSettings { learning_rate_last: 2.0, ..s }.validate().unwrap_err().to_string().contains("last"));
    }
}
