//! VEGAN's networks (thesis §3.2, Fig. 15): a progressive generator conditioned on the aorta's
//! binary mask, and a progressive discriminator that judges image and mask together.
//!
//! **Steps and resolutions.** Step s works at `4·2^s` pixels square: step 0 at 4×4, step 5 at
//! 128×128 (the CPU default), step 7 at 512×512 (the thesis). Each step adds one block to both
//! networks; training grows them step by step (ProGAN, Karras et al. 2018).
//!
//! **Generator.** An *initial* block maps the noise z to 4×4 features (a linear layer, then a 3×3
//! convolution, each followed by PixelNorm — `x / √(mean_c x² + 10⁻⁸)` — and LeakyReLU 0.2;
//! PixelNorm only here, as the thesis). *Progressive* block s takes the previous features
//! concatenated with the mask at their resolution, up-samples ×2 (nearest) and applies two 3×3
//! convolutions, each followed by BatchNorm and LeakyReLU (the thesis found BatchNorm better
//! than PixelNorm there). The *to-output* block s takes the features concatenated with the mask
//! at step s's resolution and reduces them to one channel by a 1×1 convolution and tanh, so
//! frames are in [−1, 1].
//!
//! **Fade-in.** At step s the output is `α·out_s + (1 − α)·up(out_{s−1})` with α fixed (not
//! learnt): 0 at the start of the step's training, rising linearly to 1 at its last epoch. α = 0
//! is the previous step's output up-sampled, α = 1 the new block's alone.
//!
//! **Discriminator** (the thesis does not describe it; ProGAN's, chosen because it mirrors the
//! generator's growth, so both learn each resolution together): a *from-input* 1×1 convolution
//! of image and mask (2 channels) at step s's resolution, then per step a block of two 3×3
//! convolutions with LeakyReLU and a 2× average pooling, the same fade-in on its input side
//! (`α·block_s(from_input_s(x)) + (1 − α)·from_input_{s−1}(pool(x))`), and at 4×4 ProGAN's
//! minibatch standard deviation as an extra channel (the batch's feature spread: a collapsed
//! generator is easy to spot), a 3×3 convolution and a linear layer to one logit. No
//! normalisation in the discriminator: the relativistic loss compares each logit with the
//! batch's mean of the other kind, which BatchNorm would mix. No equalised learning rate
//! (standard initialisation, Adam's per-parameter scaling does most of the same).

use aorta_perception::model::{materialised, seeded};
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::interpolate::{Interpolate2d, Interpolate2dConfig, InterpolateMode};
use burn::nn::pool::{AvgPool2d, AvgPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::{Device, Tensor, activation};

/// LeakyReLU's negative slope (ProGAN's).
const LEAKY_SLOPE: f64 = 0.2;

/// Shape of both networks.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VeganConfig {
    /// Dimension of the noise z.
    pub latent: usize,
    /// Feature channels at each step's resolution (4, 8, 16, …); its length is the number of
    /// steps, so the largest resolution is `4·2^(len − 1)`.
    pub channels: Vec<usize>,
}

impl Default for VeganConfig {
    /// [`VeganConfig::cpu`].
    fn default() -> Self {
        Self::cpu()
    }
}

impl VeganConfig {
    /// Up to 128×128 with narrow layers, for training on two CPU cores (the thesis trained
    /// to 512×512 on a GPU; its widths are not given).
    pub fn cpu() -> Self {
        Self { latent: 64, channels: vec![64, 64, 48, 32, 16, 8] }
    }

    /// Up to 512×512 (the thesis' resolution), for a GPU.
    pub fn full() -> Self {
        Self { latent: 128, channels: vec![256, 256, 256, 128, 64, 32, 16, 8] }
    }

    /// The configuration whose largest resolution is `max_resolution` (the CPU widths, halved
    /// beyond 128 down to 4 channels).
    pub fn for_resolution(max_resolution: usize) -> Result<Self, String> {
        let steps = steps_for(max_resolution)?;
        let mut channels = Self::cpu().channels;
        while channels.len() < steps {
            let last = channels.last().copied().unwrap_or(8);
            channels.push((last / 2).max(4));
        }
        channels.truncate(steps);
        Ok(Self { latent: Self::cpu().latent, channels })
    }

    /// Number of steps.
    pub fn steps(&self) -> usize {
        self.channels.len()
    }

    /// The largest resolution, px.
    pub fn max_resolution(&self) -> usize {
        resolution(self.steps().saturating_sub(1))
    }

    /// Checks the shape; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=1024).contains(&self.latent) {
            return Err(format!("latent {} outside 1..=1024", self.latent));
        }
        if !(1..=MAX_STEPS).contains(&self.channels.len()) {
            return Err(format!("channels has {} steps, need 1..={MAX_STEPS} (4×4 to 512×512)", self.channels.len()));
        }
        if let Some(c) = self.channels.iter().find(|c| !(1..=1024).contains(*c)) {
            return Err(format!("channels: {c} outside 1..=1024"));
        }
        Ok(())
    }
}

/// Most steps: 4×4 … 512×512.
pub const MAX_STEPS: usize = 8;

/// Side of step `step`'s frames, px: `4·2^step`.
pub fn resolution(step: usize) -> usize {
    4 << step
}

/// Steps needed to reach `side` px (a power of two from 4 to 512).
pub fn steps_for(side: usize) -> Result<usize, String> {
    (0..MAX_STEPS)
        .find(|&s| resolution(s) == side)
        .map(|s| s + 1)
        .ok_or_else(|| format!("resolution {side} is not one of 4, 8, 16, …, 512"))
}

/// PixelNorm (ProGAN): each pixel's feature vector scaled to unit root-mean-square.
fn pixel_norm(x: Tensor<4>) -> Tensor<4> {
    let rms = x.clone().square().mean_dim(1).add_scalar(1e-8).sqrt();
    x / rms
}

fn conv(input: usize, output: usize, kernel: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([input, output], [kernel, kernel]).with_padding(PaddingConfig2d::Same).init(device)
}

fn up2() -> Interpolate2d {
    Interpolate2dConfig::new().with_scale_factor(Some([2.0, 2.0])).with_mode(InterpolateMode::Nearest).init()
}

fn pool2() -> AvgPool2d {
    AvgPool2dConfig::new([2, 2]).with_strides([2, 2]).init()
}

/// The mask at every step's resolution up to `step`, from the mask at step `step`'s
/// resolution (`[B, 1, R, R]`, 1 = aorta): 2× average pooling, so a coarse pixel holds the
/// aorta's area fraction. Index i is step i.
pub fn mask_pyramid(mask: Tensor<4>, step: usize) -> Vec<Tensor<4>> {
    let pool = pool2();
    let mut levels = vec![mask];
    for _ in 0..step {
        let coarser = levels.last().map(|m| pool.forward(m.clone()));
        levels.extend(coarser);
    }
    levels.reverse();
    levels
}

/// Progressive block of the generator: ×2 up-sampling, then two 3×3 convolutions with BatchNorm
/// and LeakyReLU.
#[derive(Module, Debug)]
pub struct UpBlock {
    conv1: Conv2d,
    norm1: BatchNorm,
    conv2: Conv2d,
    norm2: BatchNorm,
}

impl UpBlock {
    fn new(input: usize, output: usize, device: &Device) -> Self {
        Self {
            conv1: conv(input, output, 3, device),
            norm1: BatchNormConfig::new(output).init(device),
            conv2: conv(output, output, 3, device),
            norm2: BatchNormConfig::new(output).init(device),
        }
    }

    fn forward(&self, x: Tensor<4>, up: &Interpolate2d) -> Tensor<4> {
        let x = activation::leaky_relu(self.norm1.forward(self.conv1.forward(up.forward(x))), LEAKY_SLOPE);
        activation::leaky_relu(self.norm2.forward(self.conv2.forward(x)), LEAKY_SLOPE)
    }
}

/// The generator G(z, m) (module doc).
#[derive(Module, Debug)]
pub struct Generator {
    initial: Linear,
    initial_conv: Conv2d,
    blocks: Vec<UpBlock>,
    to_output: Vec<Conv2d>,
    up: Interpolate2d,
    latent: usize,
    base_channels: usize,
}

impl Generator {
    /// A generator of `config` on `device` to load weights into (its initial values come from
    /// burn's RNG unseeded, all drawn now by [`materialised`], so that it cannot disturb
    /// another thread's [`initialise`]; `config` must be valid).
    pub fn to_load(config: &VeganConfig, device: &Device) -> Self {
        materialised(|| Self::new(config, device))
    }

    fn new(config: &VeganConfig, device: &Device) -> Self {
        let c = &config.channels;
        Self {
            initial: LinearConfig::new(config.latent, c[0] * 16).init(device),
            initial_conv: conv(c[0], c[0], 3, device),
            blocks: (1..c.len()).map(|s| UpBlock::new(c[s - 1] + 1, c[s], device)).collect(),
            to_output: c.iter().map(|&ch| conv(ch + 1, 1, 1, device)).collect(),
            up: up2(),
            latent: config.latent,
            base_channels: c[0],
        }
    }

    /// Dimension of z.
    pub fn latent(&self) -> usize {
        self.latent
    }

    /// Number of steps it has blocks for.
    pub fn steps(&self) -> usize {
        self.to_output.len()
    }

    fn to_output(&self, step: usize, features: Tensor<4>, mask: Tensor<4>) -> Tensor<4> {
        activation::tanh(self.to_output[step].forward(Tensor::cat(vec![features, mask], 1)))
    }

    /// Frames `[B, 1, R, R]` in [−1, 1] at step `step`'s resolution R from noise `z` (`[B,
    /// latent]`) and the masks of [`mask_pyramid`] (`masks[i]` at step i's resolution, at
    /// least `step + 1` of them), faded in with `alpha` ∈ [0, 1] (module doc; ignored at step 0).
    pub fn forward(&self, z: Tensor<2>, masks: &[Tensor<4>], step: usize, alpha: f64) -> Tensor<4> {
        let [batch, _] = z.dims();
        let x = self.initial.forward(z).reshape([batch, self.base_channels, 4, 4]);
        let x = activation::leaky_relu(pixel_norm(x), LEAKY_SLOPE);
        let mut features = activation::leaky_relu(pixel_norm(self.initial_conv.forward(x)), LEAKY_SLOPE);
        let mut previous = None;
        for (s, block) in self.blocks.iter().enumerate().take(step) {
            let input = Tensor::cat(vec![features.clone(), masks[s].clone()], 1);
            if s + 1 == step && alpha < 1.0 {
                previous = Some(features.clone());
            }
            features = block.forward(input, &self.up);
        }
        let out = self.to_output(step, features, masks[step].clone());
        match previous {
            Some(p) if step > 0 => {
                let coarse = self.up.forward(self.to_output(step - 1, p, masks[step - 1].clone()));
                out * alpha + coarse * (1.0 - alpha)
            }
            _ => out,
        }
    }
}

/// Both networks of `config`, initialised from `seed` on `device` (through perception's
/// [`seeded`]: deterministic, also while other threads build networks, theirs or U-Nets).
pub fn initialise(config: &VeganConfig, device: &Device, seed: u64) -> (Generator, Discriminator) {
    seeded(device, seed, || (Generator::new(config, device), Discriminator::new(config, device)))
}

/// Block of the discriminator: two 3×3 convolutions with LeakyReLU, then 2× average pooling.
#[derive(Module, Debug)]
pub struct DownBlock {
    conv1: Conv2d,
    conv2: Conv2d,
}

impl DownBlock {
    fn new(input: usize, output: usize, device: &Device) -> Self {
        Self { conv1: conv(input, input, 3, device), conv2: conv(input, output, 3, device) }
    }

    fn forward(&self, x: Tensor<4>, pool: &AvgPool2d) -> Tensor<4> {
        let x = activation::leaky_relu(self.conv1.forward(x), LEAKY_SLOPE);
        pool.forward(activation::leaky_relu(self.conv2.forward(x), LEAKY_SLOPE))
    }
}

/// The discriminator D(x, m) (module doc): one logit per frame.
#[derive(Module, Debug)]
pub struct Discriminator {
    from_input: Vec<Conv2d>,
    blocks: Vec<DownBlock>,
    final_conv: Conv2d,
    final_linear: Linear,
    pool: AvgPool2d,
    base_channels: usize,
}

impl Discriminator {
    /// A discriminator of `config` on `device` to load weights into (see
    /// [`Generator::to_load`]).
    pub fn to_load(config: &VeganConfig, device: &Device) -> Self {
        materialised(|| Self::new(config, device))
    }

    fn new(config: &VeganConfig, device: &Device) -> Self {
        let c = &config.channels;
        Self {
            from_input: c.iter().map(|&ch| conv(2, ch, 1, device)).collect(),
            blocks: (1..c.len()).map(|s| DownBlock::new(c[s], c[s - 1], device)).collect(),
            final_conv: conv(c[0] + 1, c[0], 3, device),
            final_linear: LinearConfig::new(c[0] * 16, 1).init(device),
            pool: pool2(),
            base_channels: c[0],
        }
    }

    fn input_features(&self, step: usize, image: Tensor<4>, mask: Tensor<4>) -> Tensor<4> {
        activation::leaky_relu(self.from_input[step].forward(Tensor::cat(vec![image, mask], 1)), LEAKY_SLOPE)
    }

    /// Logits `[B, 1]` of frames `image` (`[B, 1, R, R]` in [−1, 1], R step `step`'s resolution)
    /// with their masks (`[B, 1, R, R]`), faded in with `alpha` (module doc).
    pub fn forward(&self, image: Tensor<4>, mask: Tensor<4>, step: usize, alpha: f64) -> Tensor<2> {
        let mut x = self.input_features(step, image.clone(), mask.clone());
        if step > 0 {
            x = self.blocks[step - 1].forward(x, &self.pool);
            if alpha < 1.0 {
                let coarse = self.input_features(step - 1, self.pool.forward(image), self.pool.forward(mask));
                x = x * alpha + coarse * (1.0 - alpha);
            }
            for s in (1..step).rev() {
                x = self.blocks[s - 1].forward(x, &self.pool);
            }
        }
        let [batch, _, _, _] = x.dims();
        let x = Tensor::cat(vec![x.clone(), minibatch_stddev(x)], 1);
        let x = activation::leaky_relu(self.final_conv.forward(x), LEAKY_SLOPE);
        self.final_linear.forward(x.reshape([batch, self.base_channels * 16]))
    }
}

/// ProGAN's minibatch standard deviation: the features' standard deviation over the batch,
/// averaged to one number, as a constant channel `[B, 1, H, W]`.
fn minibatch_stddev(x: Tensor<4>) -> Tensor<4> {
    let [batch, _, h, w] = x.dims();
    let mean = x.clone().mean_dim(0);
    let spread = (x.clone() - mean).square().mean_dim(0).add_scalar(1e-8).sqrt().mean();
    Tensor::<4>::ones([batch, 1, h, w], &x.device()) * spread.reshape([1, 1, 1, 1])
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn masks(batch: usize, side: usize, device: &Device) -> Tensor<4> {
        let data: Vec<f32> = (0..batch * side * side)
            .map(|i| {
                let (x, y) = ((i % side) as f64, ((i / side) % side) as f64);
                let c = side as f64 / 2.0;
                f32::from(u8::from((x - c).hypot(y - c) < side as f64 / 4.0))
            })
            .collect();
        Tensor::from_data(TensorData::new(data, [batch, 1, side, side]), device)
    }

    fn noise(batch: usize, latent: usize, device: &Device) -> Tensor<2> {
        let mut rng = aorta_sim::rng::SplitMix64::new(7);
        let data: Vec<f32> = (0..batch * latent).map(|_| rng.normal() as f32).collect();
        Tensor::from_data(TensorData::new(data, [batch, latent]), device)
    }

    fn small() -> VeganConfig {
        VeganConfig { latent: 8, channels: vec![8, 8, 6, 4, 4] }
    }

    #[test]
    fn both_networks_have_the_right_shapes_at_every_step_and_alpha() {
        let device = Device::flex();
        let config = small();
        let (g, d) = initialise(&config, &device, 1);
        for step in 0..config.steps() {
            let side = resolution(step);
            let pyramid = mask_pyramid(masks(3, side, &device), step);
            assert_eq!(pyramid.len(), step + 1);
            for (s, m) in pyramid.iter().enumerate() {
                assert_eq!(m.dims(), [3, 1, resolution(s), resolution(s)]);
            }
            for alpha in [0.0, 0.5, 1.0] {
                let frames = g.forward(noise(3, 8, &device), &pyramid, step, alpha);
                assert_eq!(frames.dims(), [3, 1, side, side], "step {step} α {alpha}");
                let values = frames.clone().into_data().try_to_vec::<f32>().expect("f32 data");
                assert!(values.iter().all(|v| v.is_finite() && v.abs() <= 1.0));
                let logits = d.forward(frames, pyramid[step].clone(), step, alpha);
                assert_eq!(logits.dims(), [3, 1]);
            }
        }
    }

    #[test]
    fn fade_in_blends_the_previous_step_up_sampled_into_the_new_block() {
        let device = Device::flex();
        let config = small();
        let g = initialise(&config, &device, 2).0.valid();
        let step = 3;
        let pyramid = mask_pyramid(masks(2, resolution(step), &device), step);
        let z = noise(2, 8, &device);
        let at =
            |alpha: f64| g.forward(z.clone(), &pyramid, step, alpha).into_data().try_to_vec::<f32>().expect("f32 data");
        let (old, new, half) = (at(0.0), at(1.0), at(0.5));
        // α = 0: the previous step's frames, each pixel repeated 2×2.
        let previous =
            g.forward(z.clone(), &pyramid[..step], step - 1, 1.0).into_data().try_to_vec::<f32>().expect("f32 data");
        let side = resolution(step);
        for b in 0..2 {
            for y in 0..side {
                for x in 0..side {
                    let coarse = previous[b * (side / 2).pow(2) + (y / 2) * (side / 2) + x / 2];
                    assert!((old[b * side * side + y * side + x] - coarse).abs() < 1e-6);
                }
            }
        }
        // α = ½: the mean of the two.
        for ((h, o), n) in half.iter().zip(&old).zip(&new) {
            assert!((h - 0.5 * (o + n)).abs() < 1e-5);
        }
        assert!(old.iter().zip(&new).any(|(o, n)| (o - n).abs() > 1e-3), "the new block changes the frames");
    }

    #[test]
    fn the_mask_changes_what_is_generated() {
        let device = Device::flex();
        let g = initialise(&small(), &device, 3).0.valid();
        let step = 2;
        let z = noise(1, 8, &device);
        let disc = mask_pyramid(masks(1, resolution(step), &device), step);
        let empty = mask_pyramid(Tensor::zeros([1, 1, resolution(step), resolution(step)], &device), step);
        let a = g.forward(z.clone(), &disc, step, 1.0).into_data().try_to_vec::<f32>().expect("f32 data");
        let b = g.forward(z, &empty, step, 1.0).into_data().try_to_vec::<f32>().expect("f32 data");
        assert!(a.iter().zip(&b).any(|(x, y)| (x - y).abs() > 1e-4));
    }

    #[test]
    fn configurations_are_checked_and_sized_by_resolution() {
        assert_eq!(VeganConfig::cpu().max_resolution(), 128);
        assert_eq!(VeganConfig::full().max_resolution(), 512);
        assert_eq!(VeganConfig::for_resolution(256).unwrap().channels, vec![64, 64, 48, 32, 16, 8, 4]);
        assert_eq!(VeganConfig::for_resolution(32).unwrap().steps(), 4);
        assert!(VeganConfig::for_resolution(100).unwrap_err().contains("100"));
        assert!(VeganConfig { latent: 0, ..small() }.validate().unwrap_err().contains("latent"));
        assert!(VeganConfig { channels: vec![], ..small() }.validate().unwrap_err().contains("steps"));
        assert!(VeganConfig { channels: vec![8, 0], ..small() }.validate().unwrap_err().contains("channels"));
        assert!(small().validate().is_ok());
    }
}
