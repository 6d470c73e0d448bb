//! The workloads of `aorta bench vegan`: the real training iteration ([`train::iteration`]) and
//! the real generation ([`train::generate`]) on seeded random frames and masks, for timing
//! (services/vegan/README.md, "Speed"; `scripts/torch_bench.py` is the same in PyTorch).

use aorta_sim::rng::SplitMix64;
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};

use crate::model::{Discriminator, Generator, VeganConfig, initialise, resolution};
use crate::train::{self, Iteration, IterationReport, Optimisers, TrainError};

/// Learning rate of the benchmark's iterations (the CPU schedule's last step's).
pub const LEARNING_RATE: f64 = 1e-4;

/// Seeded random masks: `count` discs of random centre and radius, `side`×`side` px, row-major.
pub fn random_masks(rng: &mut SplitMix64, count: usize, side: usize) -> Vec<Vec<bool>> {
    (0..count)
        .map(|_| {
            let s = side as f64;
            let (cx, cy) = (s * (0.3 + 0.4 * rng.uniform()), s * (0.3 + 0.4 * rng.uniform()));
            let r = s * (0.08 + 0.12 * rng.uniform());
            (0..side * side).map(|i| ((i % side) as f64 - cx).hypot((i / side) as f64 - cy) < r).collect()
        })
        .collect()
}

/// Training iterations of one configuration at its last step, α = 1, on one fixed random
/// batch (frames uniform in [−1, 1], [`random_masks`]) on `Device::flex().autodiff()`.
pub struct TrainingBench {
    networks: Option<(Generator, Discriminator)>,
    optimisers: Optimisers,
    real: Tensor<4>,
    mask: Tensor<4>,
    rng: SplitMix64,
    step: usize,
}

impl TrainingBench {
    /// Both networks of `config` initialised from `seed`, and a batch of `batch` frames.
    pub fn new(config: &VeganConfig, batch: usize, seed: u64) -> Result<Self, TrainError> {
        config.validate().map_err(TrainError::Settings)?;
        if batch < 2 {
            return Err(TrainError::Settings(format!("batch {batch}: training needs at least 2 frames")));
        }
        let device = Device::flex().autodiff();
        let step = config.steps() - 1;
        let side = resolution(step);
        let mut rng = SplitMix64::new(seed);
        let images: Vec<f32> = (0..batch * side * side).map(|_| (2.0 * rng.uniform() - 1.0) as f32).collect();
        let masks: Vec<f32> =
            random_masks(&mut rng, batch, side).iter().flatten().map(|&m| f32::from(u8::from(m))).collect();
        let shape = [batch, 1, side, side];
        Ok(Self {
            networks: Some(initialise(config, &device, seed)),
            optimisers: Optimisers::new(),
            real: Tensor::from_data(TensorData::new(images, shape), &device),
            mask: Tensor::from_data(TensorData::new(masks, shape), &device),
            rng,
            step,
        })
    }

    /// Side of the frames, px.
    pub fn side(&self) -> usize {
        resolution(self.step)
    }

    /// Parameters of the generator and of the discriminator (burn's `num_params`).
    pub fn parameters(&self) -> (usize, usize) {
        self.networks.as_ref().map_or((0, 0), |(g, d)| (g.num_params(), d.num_params()))
    }

    /// One training iteration ([`train::iteration`]: a discriminator update, then a generator
    /// update).
    pub fn iteration(&mut self) -> Result<IterationReport, TrainError> {
        let (g, d) = self
            .networks
            .take()
            .ok_or_else(|| TrainError::Diverged("an earlier iteration failed; the networks are gone".into()))?;
        let at = Iteration { step: self.step, epoch: 1, alpha: 1.0, learning_rate: LEARNING_RATE };
        let (g, d, report) =
            train::iteration(g, d, &mut self.optimisers, self.real.clone(), self.mask.clone(), &mut self.rng, at)?;
        self.networks = Some((g, d));
        Ok(report)
    }
}

/// Generation ([`train::generate`], batches of 8, α = 1) by a generator of one configuration
/// at its largest resolution on `Device::flex()`, from [`random_masks`].
pub struct GenerationBench {
    generator: Generator,
    masks: Vec<Vec<bool>>,
    device: Device,
    seed: u64,
}

impl GenerationBench {
    /// A generator of `config` initialised from `seed`, and 8 masks.
    pub fn new(config: &VeganConfig, seed: u64) -> Result<Self, TrainError> {
        config.validate().map_err(TrainError::Settings)?;
        let device = Device::flex();
        let mut rng = SplitMix64::new(seed);
        let masks = random_masks(&mut rng, 8, config.max_resolution());
        Ok(Self { generator: initialise(config, &device, seed).0, masks, device, seed })
    }

    /// `n` 8-bit frames generated from the masks.
    pub fn generate(&mut self, n: usize) -> Result<Vec<Vec<u8>>, TrainError> {
        self.seed = self.seed.wrapping_add(1);
        let side = resolution(self.generator.steps() - 1);
        train::generate(&self.generator, &self.masks, side, 1.0, n, self.seed, &self.device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_workloads_run_on_a_small_configuration() {
        let config = VeganConfig { latent: 8, channels: vec![8, 8, 4] };
        let mut t = TrainingBench::new(&config, 3, 1).unwrap();
        assert_eq!(t.side(), 16);
        let (g, d) = t.parameters();
        assert!(g > 0 && d > 0);
        for _ in 0..2 {
            let r = t.iteration().unwrap();
            assert!(r.loss_d.is_finite() && r.loss_g.is_finite() && (0.0..=1.0).contains(&r.d_accuracy));
        }
        assert!(TrainingBench::new(&config, 1, 1).is_err());
        let frames = GenerationBench::new(&config, 2).unwrap().generate(10).unwrap();
        assert_eq!(frames.len(), 10);
        assert!(frames.iter().all(|f| f.len() == 16 * 16));
        let masks = random_masks(&mut SplitMix64::new(3), 4, 32);
        assert!(masks.iter().all(|m| m.iter().any(|&p| p) && m.iter().any(|&p| !p)));
    }
}
