//! Training (thesis §4.1): BCE + Dice loss, Adam with a cosine learning-rate decay,
//! augmentation ([`crate::augment`]), validation Dice / IoU / false detections after every epoch,
//! a checkpoint per epoch, the best epoch (validation Dice) kept as the model, `history.csv` and
//! the training curve.
//!
//! Deterministic for a given seed: the initialisation ([`UNet::seeded`], also while other
//! threads build networks), the shuffling and the augmentation are all seeded from
//! [`TrainSettings::seed`].

use std::io::Write;
use std::path::{Path, PathBuf};

use aorta_sim::rng::SplitMix64;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};

use crate::augment::{AugmentSettings, Augmentation};
use crate::dataset::Sample;
use crate::error::PerceptionError;
use crate::eval::{EvalReport, evaluate};
use crate::model::{UNet, UNetConfig, segmentation_loss};
use crate::overlay::{CYAN, GREEN, GREY, RED, Rgb, RgbCanvas, WHITE, YELLOW};
use crate::segment::{INFO_FILE, MODEL_SCHEMA, ModelInfo, PostSettings, Segmenter, WEIGHTS_FILE};

/// Errors of training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A setting is unusable.
    #[error("{0}")]
    Settings(String),
    /// Writing results failed.
    #[error("{path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        reason: String,
    },
    /// Validation failed.
    #[error(transparent)]
    Perception(#[from] PerceptionError),
}

/// Settings of a training run.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TrainSettings {
    /// Architecture name (see [`UNetConfig::by_name`]).
    pub arch: String,
    /// Network shape.
    pub unet: UNetConfig,
    /// Passes over the training split.
    pub epochs: usize,
    /// Frames per step.
    pub batch_size: usize,
    /// Adam's initial learning rate (cosine decay to 1 % of it).
    pub learning_rate: f64,
    /// Seed of initialisation, shuffling and augmentation.
    pub seed: u64,
    /// Augmentation ranges (`None`: no augmentation).
    pub augment: Option<AugmentSettings>,
    /// Post-processing used for validation.
    pub post: PostSettings,
}

impl Default for TrainSettings {
    fn default() -> Self {
        Self {
            arch: "compact".into(),
            unet: UNetConfig::compact(),
            epochs: 20,
            batch_size: 8,
            learning_rate: 2e-3,
            seed: 1,
            augment: Some(AugmentSettings::default()),
            post: PostSettings::default(),
        }
    }
}

impl TrainSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: String| Err(TrainError::Settings(m));
        self.unet.validate().map_err(TrainError::Settings)?;
        if !(1..=1000).contains(&self.epochs) {
            return bad(format!("epochs {} outside 1..=1000", self.epochs));
        }
        if !(1..=256).contains(&self.batch_size) {
            return bad(format!("batch size {} outside 1..=256", self.batch_size));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate < 1.0) {
            return bad(format!("learning rate {} outside (0, 1)", self.learning_rate));
        }
        if let Some(a) = &self.augment {
            a.validate().map_err(TrainError::Settings)?;
        }
        self.post.validate().map_err(TrainError::Settings)
    }

    /// Cosine decay from the initial rate to 1 % of it over `total` steps.
    fn learning_rate_at(&self, step: usize, total: usize) -> f64 {
        let t = step as f64 / total.max(1) as f64;
        self.learning_rate * (0.01 + 0.99 * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
    }
}

/// The metrics of one epoch.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EpochMetrics {
    /// Epoch, from 1.
    pub epoch: usize,
    /// Mean training loss (BCE + Dice) over the epoch's steps.
    pub train_loss: f64,
    /// Validation Dice / IoU / false detections.
    pub val: EvalReport,
    /// Learning rate at the epoch's end.
    pub learning_rate: f64,
}

/// What training reports while it runs.
#[derive(Clone, Debug)]
pub enum TrainEvent {
    /// A step finished.
    Step {
        /// Epoch, from 1.
        epoch: usize,
        /// Step within the epoch, from 1.
        step: usize,
        /// Steps per epoch.
        steps: usize,
        /// The step's loss.
        loss: f64,
    },
    /// An epoch finished and was validated.
    Epoch(Box<EpochMetrics>),
}

/// The result of a run.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// Every epoch's metrics.
    pub history: Vec<EpochMetrics>,
    /// The epoch kept as the model (best validation Dice).
    pub best_epoch: usize,
}

fn write_err(path: &Path) -> impl FnOnce(String) -> TrainError + '_ {
    move |reason| TrainError::Write { path: path.to_owned(), reason }
}

/// Trains a network on `train`, validates on `val` and writes the model directory `out`
/// (`weights.bpk` + `model.json` of the best epoch, `checkpoints/epoch_NNN.bpk`,
/// `history.csv`, `training_curve.png`). `provenance` goes into `model.json` (the command).
pub fn train(
    settings: &TrainSettings,
    train: &[Sample],
    val: &[Sample],
    out: &Path,
    provenance: serde_json::Value,
    mut on_event: impl FnMut(&TrainEvent),
) -> Result<TrainOutcome, TrainError> {
    settings.validate()?;
    let size = train.first().map(|s| s.size).ok_or_else(|| TrainError::Settings("no training frames".into()))?;
    if train.iter().chain(val).any(|s| s.size != size) {
        return Err(TrainError::Settings("every frame must have the same size".into()));
    }
    if !size.is_multiple_of(settings.unet.size_multiple()) {
        return Err(TrainError::Settings(format!(
            "frame side {size} is not a multiple of {} ({:?})",
            settings.unet.size_multiple(),
            settings.unet
        )));
    }
    let checkpoints = out.join("checkpoints");
    std::fs::create_dir_all(&checkpoints).map_err(|e| write_err(&checkpoints)(e.to_string()))?;

    let device = Device::flex().autodiff();
    let mut net = UNet::seeded(settings.unet, &device, settings.seed);
    let mut optim = AdamConfig::new().init();
    let mut rng = SplitMix64::new(settings.seed ^ 0xA07A);
    let steps = train.len().div_ceil(settings.batch_size);
    let total_steps = steps * settings.epochs;
    let n = size * size;
    let (mut images, mut masks) = (vec![0f32; settings.batch_size * n], vec![0f32; settings.batch_size * n]);
    let mut order: Vec<usize> = (0..train.len()).collect();
    let mut history: Vec<EpochMetrics> = Vec::new();
    let mut best: Option<(usize, f64)> = None;
    let val_frames = val.len();
    let info = |epoch: usize, report: &EvalReport| ModelInfo {
        schema: MODEL_SCHEMA.into(),
        arch: settings.arch.clone(),
        unet: settings.unet,
        input_size: size,
        training: serde_json::json!({
            "provenance": provenance,
            "settings": settings,
            "train_frames": train.len(),
            "val_frames": val_frames,
            "epoch": epoch,
            "val": report,
        }),
    };
    for epoch in 1..=settings.epochs {
        // Fisher–Yates with the run's generator.
        for i in (1..order.len()).rev() {
            order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        let mut loss_sum = 0.0;
        for (step, batch) in order.chunks(settings.batch_size).enumerate() {
            for (k, &i) in batch.iter().enumerate() {
                let s = &train[i];
                let aug = match &settings.augment {
                    Some(a) => Augmentation::draw(a, &mut rng),
                    None => Augmentation::IDENTITY,
                };
                aug.apply(size, &s.image, &s.mask, &mut images[k * n..(k + 1) * n], &mut masks[k * n..(k + 1) * n]);
            }
            let b = batch.len();
            let x = Tensor::<4>::from_data(TensorData::new(images[..b * n].to_vec(), [b, 1, size, size]), &device);
            let y = Tensor::<4>::from_data(TensorData::new(masks[..b * n].to_vec(), [b, 1, size, size]), &device);
            let loss = segmentation_loss(net.forward(x), y);
            let value = f64::from(loss.clone().into_scalar::<f32>());
            if !value.is_finite() {
                return Err(TrainError::Settings(format!(
                    "loss became {value} at epoch {epoch} step {}: lower the learning rate",
                    step + 1
                )));
            }
            loss_sum += value;
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            let lr = settings.learning_rate_at((epoch - 1) * steps + step, total_steps);
            net = optim.step(lr, net, grads);
            on_event(&TrainEvent::Step { epoch, step: step + 1, steps, loss: value });
        }
        let valid = net.valid();
        let report = {
            let mut seg =
                Segmenter::new(valid.clone(), info(epoch, &EvalReport::default()), Device::flex(), settings.post)?;
            evaluate(&mut seg, val, None)?
        };
        let path = checkpoints.join(format!("epoch_{epoch:03}.bpk"));
        valid.clone().save_file(&path).map_err(|e| write_err(&path)(e.to_string()))?;
        if best.is_none_or(|(_, d)| report.dice > d) {
            best = Some((epoch, report.dice));
            let weights = out.join(WEIGHTS_FILE);
            valid.save_file(&weights).map_err(|e| write_err(&weights)(e.to_string()))?;
            let info_path = out.join(INFO_FILE);
            let text = serde_json::to_string_pretty(&info(epoch, &report))
                .map_err(|e| write_err(&info_path)(e.to_string()))?;
            std::fs::write(&info_path, text + "\n").map_err(|e| write_err(&info_path)(e.to_string()))?;
        }
        let metrics = EpochMetrics {
            epoch,
            train_loss: loss_sum / steps as f64,
            val: report,
            learning_rate: settings.learning_rate_at(epoch * steps, total_steps),
        };
        history.push(metrics.clone());
        write_history(out, &history)?;
        on_event(&TrainEvent::Epoch(Box::new(metrics)));
    }
    let best_epoch = best.map_or(1, |(e, _)| e);
    Ok(TrainOutcome { history, best_epoch })
}

/// Writes `history.csv` and `training_curve.png`.
fn write_history(out: &Path, history: &[EpochMetrics]) -> Result<(), TrainError> {
    let path = out.join("history.csv");
    let mut text = String::from("epoch,train_loss,val_dice,val_iou,val_false_detection_rate,learning_rate\n");
    for m in history {
        text += &format!(
            "{},{:.5},{:.5},{:.5},{:.5},{:.6}\n",
            m.epoch, m.train_loss, m.val.dice, m.val.iou, m.val.false_detection_rate, m.learning_rate
        );
    }
    let mut f = std::fs::File::create(&path).map_err(|e| write_err(&path)(e.to_string()))?;
    f.write_all(text.as_bytes()).map_err(|e| write_err(&path)(e.to_string()))?;
    let curve = out.join("training_curve.png");
    training_curve(history).save_png(&curve).map_err(|e| write_err(&curve)(e))
}

/// One plotted line: panel x, full-scale value, colour, value of an epoch.
type Series = (f64, f64, Rgb, fn(&EpochMetrics) -> f64);

/// The training curve (like thesis Figure 23): training loss (left panel) and validation Dice, IoU and false-detection
/// rate (right panel) per epoch.
fn training_curve(history: &[EpochMetrics]) -> RgbCanvas {
    let (w, h) = (900usize, 360usize);
    let mut c = RgbCanvas::new(w, h, [20, 22, 28]);
    let panels = [(40.0, "TRAIN LOSS (BCE+DICE)"), (490.0, "VALIDATION DICE / IOU / FALSE DET.")];
    let (pw, ph, top) = (400.0, 270.0, 40.0);
    for (x0, title) in panels {
        c.text(x0 as i64, 12, 2, WHITE, title);
        c.line((x0, top), (x0, top + ph), 1, GREY);
        c.line((x0, top + ph), (x0 + pw, top + ph), 1, GREY);
    }
    let n = history.len().max(2) as f64 - 1.0;
    let x_at = |x0: f64, i: usize| x0 + pw * i as f64 / n;
    let max_loss = history.iter().map(|m| m.train_loss).fold(1e-9, f64::max);
    let series: [Series; 4] = [
        (40.0, max_loss, YELLOW, |m| m.train_loss),
        (490.0, 1.0, GREEN, |m| m.val.dice),
        (490.0, 1.0, CYAN, |m| m.val.iou),
        (490.0, 1.0, RED, |m| m.val.false_detection_rate),
    ];
    for (x0, scale, colour, f) in series {
        let pts: Vec<(f64, f64)> = history
            .iter()
            .enumerate()
            .map(|(i, m)| (x_at(x0, i), top + ph * (1.0 - (f(m) / scale).clamp(0.0, 1.0))))
            .collect();
        for p in pts.windows(2) {
            c.line(p[0], p[1], 2, colour);
        }
        for p in &pts {
            c.cross(p.0, p.1, 2.0, 1, colour);
        }
    }
    c.text(40, (top + ph + 10.0) as i64, 2, GREY, &format!("EPOCH 1-{}   MAX LOSS {max_loss:.3}", history.len()));
    c.text(490, (top + ph + 10.0) as i64, 2, GREEN, "DICE");
    c.text(560, (top + ph + 10.0) as i64, 2, CYAN, "IOU");
    c.text(620, (top + ph + 10.0) as i64, 2, RED, "FALSE DET.");
    if let Some(last) = history.last() {
        c.text(
            490,
            (top + ph + 30.0) as i64,
            2,
            WHITE,
            &format!("LAST DICE {:.3} IOU {:.3}", last.val.dice, last.val.iou),
        );
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_are_validated_and_the_rate_decays() {
        let s = TrainSettings::default();
        assert!(s.validate().is_ok());
        assert!(TrainSettings { epochs: 0, ..s.clone() }.validate().is_err());
        assert!(TrainSettings { learning_rate: f64::NAN, ..s.clone() }.validate().is_err());
        assert!((s.learning_rate_at(0, 100) - s.learning_rate).abs() < 1e-12);
        assert!((s.learning_rate_at(100, 100) - 0.01 * s.learning_rate).abs() < 1e-12);
        assert!(s.learning_rate_at(30, 100) > s.learning_rate_at(60, 100));
    }
}
