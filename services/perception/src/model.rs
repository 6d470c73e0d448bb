//! The segmentation network: a compact U-Net (Ronneberger et al. 2015, as in thesis §4.1) with
//! the loss and metrics used to train it. Written against burn's device-generic API, so the same
//! code trains on the pure-Rust `flex` CPU backend (the default) or on a GPU backend.
//!
//! Real time on two CPU cores needs far fewer FLOPs than a textbook U-Net at 256×256, and on
//! this CPU a convolution's cost follows its pixel count more than its channels, so the network
//! works at an eighth of the resolution without losing pixels: a lossless
//! space-to-depth *stem* folds each f×f block of the frame into f² channels, the U-Net runs at
//! (H/f)×(W/f), and a pixel-shuffle *head* (depth-to-space, Shi et al. 2016) turns f² output
//! channels back into full-resolution logits, so boundaries stay at pixel precision. There is
//! no batch norm (nothing to fold for inference); the input is standardised instead.
//!
//! Input: `[batch, 1, H, W]` grey frames scaled to [0, 1], H and W divisible by f·2^depth.
//! Output: `[batch, 1, H, W]` logits of "aorta (lumen + wall)".

use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::interpolate::{Interpolate2d, Interpolate2dConfig, InterpolateMode};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::tensor::{Device, Tensor, activation};

/// Shape of the U-Net.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct UNetConfig {
    /// Channels of the first level; each level below doubles them.
    pub base_channels: usize,
    /// Number of down-sampling levels.
    pub depth: usize,
    /// Space-to-depth factor f of the stem and pixel-shuffle head (1 = plain U-Net).
    pub stem_factor: usize,
}

impl Default for UNetConfig {
    /// The shipped architecture (`--arch compact`).
    fn default() -> Self {
        Self::compact()
    }
}

impl UNetConfig {
    /// `compact`: 24 channels at 32×32 for a 256×256 frame (8×8 stem), three levels.
    pub fn compact() -> Self {
        Self { base_channels: 24, depth: 3, stem_factor: 8 }
    }

    /// `wide`: 16 channels at 128×128, four levels (≈ 4× the compute of `compact`).
    pub fn wide() -> Self {
        Self { base_channels: 16, depth: 4, stem_factor: 2 }
    }

    /// The named architecture (`compact` or `wide`).
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "compact" => Some(Self::compact()),
            "wide" => Some(Self::wide()),
            _ => None,
        }
    }

    /// Frame sides must be a multiple of this.
    pub fn size_multiple(&self) -> usize {
        self.stem_factor << self.depth
    }

    /// Checks the shape.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=64).contains(&self.base_channels) {
            return Err(format!("base_channels {} outside 1..=64", self.base_channels));
        }
        if !(1..=5).contains(&self.depth) {
            return Err(format!("depth {} outside 1..=5", self.depth));
        }
        if !(1..=8).contains(&self.stem_factor) {
            return Err(format!("stem_factor {} outside 1..=8", self.stem_factor));
        }
        Ok(())
    }

    /// Multiply–accumulates of one forward pass on a `side`×`side` frame (convolutions only).
    pub fn macs(&self, side: usize) -> u64 {
        let c = |l: usize| (self.base_channels << l) as u64;
        let px = |l: usize| ((side / self.stem_factor) >> l).pow(2) as u64;
        let block = |i: u64, o: u64| 9 * (i * o + o * o);
        let f2 = (self.stem_factor * self.stem_factor) as u64;
        let bottom = self.depth - 1;
        let mut total = 0;
        for l in 0..self.depth {
            let input = if l == 0 { f2 } else { c(l - 1) };
            total += px(l) * block(input, c(l));
            total += px(l) * block(2 * c(l), if l == 0 { c(0) } else { c(l - 1) });
        }
        total + px(self.depth) * block(c(bottom), c(bottom)) + px(0) * c(0) * f2
    }
}

/// Two 3×3 convolutions, each followed by ReLU.
#[derive(Module, Debug)]
pub struct ConvBlock {
    pub(crate) conv1: Conv2d,
    pub(crate) conv2: Conv2d,
}

impl ConvBlock {
    fn new(input: usize, output: usize, device: &Device) -> ConvBlock {
        let conv = |i, o| Conv2dConfig::new([i, o], [3, 3]).with_padding(PaddingConfig2d::Same).init(device);
        ConvBlock { conv1: conv(input, output), conv2: conv(output, output) }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        activation::relu(self.conv2.forward(activation::relu(self.conv1.forward(x))))
    }
}

/// The U-Net: a space-to-depth stem, an encoder of [`ConvBlock`]s with 2×2 max pooling, a
/// bottleneck, a decoder with nearest-neighbour up-sampling and skip connections, a 1×1
/// convolution to f² logit channels and a depth-to-space head.
#[derive(Module, Debug)]
pub struct UNet {
    pub(crate) encoder: Vec<ConvBlock>,
    pub(crate) bottleneck: ConvBlock,
    pub(crate) decoder: Vec<ConvBlock>,
    pub(crate) head: Conv2d,
    pool: MaxPool2d,
    up: Interpolate2d,
    pub(crate) stem_factor: usize,
}

impl UNet {
    /// A freshly initialised network on `device`, its values drawn from burn's RNG unseeded
    /// (through [`materialised`]; also the network to load weights into). `config` must be
    /// valid, see [`UNetConfig::validate`].
    pub fn new(config: UNetConfig, device: &Device) -> UNet {
        materialised(|| Self::build(config, device))
    }

    /// A network on `device` initialised from `seed` (through [`seeded`]: deterministic, also
    /// while other threads build networks). `config` must be valid.
    pub fn seeded(config: UNetConfig, device: &Device, seed: u64) -> UNet {
        seeded(device, seed, || Self::build(config, device))
    }

    fn build(config: UNetConfig, device: &Device) -> UNet {
        let c = |level: usize| config.base_channels << level;
        let f2 = config.stem_factor * config.stem_factor;
        let encoder =
            (0..config.depth).map(|l| ConvBlock::new(if l == 0 { f2 } else { c(l - 1) }, c(l), device)).collect();
        let bottom = config.depth.saturating_sub(1);
        let bottleneck = ConvBlock::new(c(bottom), c(bottom), device);
        // Decoder level l sees the up-sampled features from below (c(l) channels) concatenated
        // with the encoder's skip (c(l)), and outputs the level's width one down.
        let decoder = (0..config.depth)
            .rev()
            .map(|l| ConvBlock::new(2 * c(l), if l == 0 { c(0) } else { c(l - 1) }, device))
            .collect();
        UNet {
            encoder,
            bottleneck,
            decoder,
            head: Conv2dConfig::new([c(0), f2], [1, 1]).init(device),
            pool: MaxPool2dConfig::new([2, 2]).with_strides([2, 2]).init(),
            up: Interpolate2dConfig::new()
                .with_scale_factor(Some([2.0, 2.0]))
                .with_mode(InterpolateMode::Nearest)
                .init(),
            stem_factor: config.stem_factor,
        }
    }

    /// The bottleneck's output and the encoder's skips, deepest last.
    fn encode(&self, x: Tensor<4>) -> (Tensor<4>, Vec<Tensor<4>>) {
        let mut skips = Vec::with_capacity(self.encoder.len());
        // Standardise: frames are mostly mid-grey speckle on black.
        let mut x = space_to_depth((x - 0.35) * 4.0, self.stem_factor);
        for block in &self.encoder {
            let f = block.forward(x);
            skips.push(f.clone());
            x = self.pool.forward(f);
        }
        (self.bottleneck.forward(x), skips)
    }

    /// A descriptor of each frame (in [0, 1]): the bottleneck's features averaged over the frame,
    /// `[batch, channels]` — what the network found in it, for distances between sets of frames
    /// (VEGAN's Fréchet distance on this encoder).
    pub fn features(&self, x: Tensor<4>) -> Tensor<2> {
        let (bottom, _) = self.encode(x);
        let [b, c, _, _] = bottom.dims();
        bottom.mean_dim(3).mean_dim(2).reshape([b, c])
    }

    /// Logits for a batch of frames in [0, 1].
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let (mut x, mut skips) = self.encode(x);
        for block in &self.decoder {
            let skip = skips.pop().unwrap_or_else(|| x.clone());
            x = block.forward(Tensor::cat(vec![self.up.forward(x), skip], 1));
        }
        depth_to_space(self.head.forward(x), self.stem_factor)
    }
}

/// Burn's device RNG, which initialises every parameter, is one per process, and a parameter
/// draws its initial values lazily, on first use: two threads that build and use networks at
/// once (tests, parallel runs) would interleave their draws, so a seeded network would not be
/// the seed's. [`seeded`] and [`materialised`] build under this lock and draw every value
/// before releasing it ([`Materialise`]); every network of the workspace is built through them.
static INITIALISATION: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Draws every lazily initialised parameter's values now.
struct Materialise;

impl ModuleVisitor for Materialise {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        drop(param.val());
    }
}

/// The module(s) `build` makes (a tuple for several), initialised from `seed` on `device`:
/// deterministic, also while other threads build modules through this function or
/// [`materialised`]. `build` must construct on `device` and must not call either function.
pub fn seeded<M: Module>(device: &Device, seed: u64, build: impl FnOnce() -> M) -> M {
    let _only_us = INITIALISATION.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    device.seed(seed);
    let module = build();
    module.visit(&mut Materialise);
    module
}

/// The module(s) `build` makes, every initial value drawn now from burn's RNG unseeded (for a
/// module to load weights into, or whose values do not matter), so that it draws nothing
/// later, while another thread's [`seeded`] runs. `build` must not call either function.
pub fn materialised<M: Module>(build: impl FnOnce() -> M) -> M {
    let _only_us = INITIALISATION.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let module = build();
    module.visit(&mut Materialise);
    module
}

/// `[B, C, H, W]` → `[B, C·f², H/f, W/f]`: each f×f block becomes f² channels (lossless).
pub fn space_to_depth(x: Tensor<4>, f: usize) -> Tensor<4> {
    if f == 1 {
        return x;
    }
    let [b, c, h, w] = x.dims();
    x.reshape([b, c, h / f, f, w / f, f]).permute([0, 1, 3, 5, 2, 4]).reshape([b, c * f * f, h / f, w / f])
}

/// `[B, C·f², h, w]` → `[B, C, h·f, w·f]`, the inverse of [`space_to_depth`].
pub fn depth_to_space(x: Tensor<4>, f: usize) -> Tensor<4> {
    if f == 1 {
        return x;
    }
    let [b, cf, h, w] = x.dims();
    let c = cf / (f * f);
    x.reshape([b, c, f, f, h, w]).permute([0, 1, 4, 2, 5, 3]).reshape([b, c, h * f, w * f])
}

/// Binary cross-entropy on logits, in the stable form `max(z, 0) − z·y + ln(1 + e^−|z|)`
/// (burn's BCE expects integer targets), averaged over every pixel.
fn bce_with_logits(logits: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let positive = logits.clone().clamp_min(0.0);
    let soft = (logits.clone().abs().neg().exp() + 1.0).log();
    (positive - logits * target + soft).mean()
}

/// Soft Dice loss `1 − (2 Σ p·y + 1) / (Σ p + Σ y + 1)` over the whole batch (+1 smooths frames
/// without an aorta).
fn dice_loss(logits: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let p = activation::sigmoid(logits);
    let inter = (p.clone() * target.clone()).sum();
    let total = p.sum() + target.sum();
    (inter * 2.0 + 1.0).div(total + 1.0).neg() + 1.0
}

/// The training loss: BCE + Dice (thesis §4.1).
pub fn segmentation_loss(logits: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    bce_with_logits(logits.clone(), target.clone()) + dice_loss(logits, target)
}

/// Dice and IoU of binary masks (`prediction` and `truth` as booleans per pixel); both 1 when
/// both masks are empty.
pub fn dice_iou(prediction: &[bool], truth: &[bool]) -> (f64, f64) {
    let (mut inter, mut p, mut t) = (0usize, 0usize, 0usize);
    for (a, b) in prediction.iter().zip(truth) {
        inter += usize::from(*a && *b);
        p += usize::from(*a);
        t += usize::from(*b);
    }
    if p + t == 0 {
        return (1.0, 1.0);
    }
    let union = p + t - inter;
    (2.0 * inter as f64 / (p + t) as f64, inter as f64 / union as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::TensorData;

    /// A batch of noisy frames with a dark disc and its mask.
    fn batch(n: usize, size: usize, seed: u64, device: &Device) -> (Tensor<4>, Tensor<4>) {
        let mut rng = aorta_sim::rng::SplitMix64::new(seed);
        let (mut img, mut mask) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let (cx, cy, r) =
                (rng.range(8.0, size as f64 - 8.0), rng.range(8.0, size as f64 - 8.0), rng.range(3.0, 7.0));
            for i in 0..size * size {
                let (x, y) = ((i % size) as f64, (i / size) as f64);
                let inside = (x - cx).hypot(y - cy) <= r;
                img.push((if inside { 0.1 } else { 0.6 } + 0.2 * rng.uniform()) as f32);
                mask.push(if inside { 1.0f32 } else { 0.0 });
            }
        }
        let shape = [n, 1, size, size];
        (
            Tensor::from_data(TensorData::new(img, shape), device),
            Tensor::from_data(TensorData::new(mask, shape), device),
        )
    }

    #[test]
    fn output_has_the_input_shape_at_every_depth() {
        let device = Device::flex();
        for depth in 1..=3 {
            for stem_factor in [1, 2, 4] {
                let net = UNet::new(UNetConfig { base_channels: 4, depth, stem_factor }, &device);
                let y = net.forward(Tensor::zeros([2, 1, 32, 32], &device));
                assert_eq!(y.dims(), [2, 1, 32, 32]);
            }
        }
    }

    #[test]
    fn features_describe_each_frame_by_the_bottleneck_channels() {
        let device = Device::flex();
        let config = UNetConfig { base_channels: 4, depth: 2, stem_factor: 2 };
        let net = UNet::seeded(config, &device, 5);
        let (x, _) = batch(3, 32, 2, &device);
        let f = net.features(x.clone());
        // The bottleneck keeps the deepest level's width: base << (depth − 1).
        assert_eq!(f.dims(), [3, 8]);
        let v = f.into_data().try_to_vec::<f32>().unwrap();
        assert!(v.iter().all(|x| x.is_finite()));
        assert_ne!(v[..8], v[8..16], "two different frames, two descriptors");
        // One frame alone gets the descriptor it had in the batch.
        let one = net.features(x.slice([0..1, 0..1, 0..32, 0..32])).into_data().try_to_vec::<f32>().unwrap();
        for (a, b) in one.iter().zip(&v[..8]) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    #[test]
    fn depth_to_space_inverts_space_to_depth() {
        let device = Device::flex();
        let data: Vec<f32> = (0..2 * 16 * 8).map(|i| i as f32).collect();
        let x = Tensor::<4>::from_data(TensorData::new(data.clone(), [2, 1, 16, 8]), &device);
        let folded = space_to_depth(x, 4);
        assert_eq!(folded.dims(), [2, 16, 4, 2]);
        // Channel k of block (0, 0) holds pixel (k / 4, k % 4).
        let v: Vec<f32> = folded.clone().to_data().try_to_vec::<f32>().unwrap_or_default();
        assert_eq!(v[5 * 8], data[8 + 1]);
        let back: Vec<f32> = depth_to_space(folded, 4).to_data().try_to_vec::<f32>().unwrap_or_default();
        assert_eq!(back, data);
    }

    #[test]
    fn compact_stays_under_a_tenth_of_a_gigamac() {
        let macs = UNetConfig::compact().macs(256);
        assert!((50_000_000..100_000_000).contains(&macs), "{macs}");
        assert!(UNetConfig::wide().macs(256) > 3 * macs);
        assert_eq!(UNetConfig::compact().size_multiple(), 64);
        assert!(UNetConfig { base_channels: 0, ..UNetConfig::compact() }.validate().is_err());
    }

    #[test]
    fn losses_are_finite_and_small_for_confident_correct_logits() {
        let device = Device::flex();
        let (_, mask) = batch(2, 16, 1, &device);
        let good = mask.clone() * 20.0 - 10.0;
        let bad = good.clone().neg();
        let lg = segmentation_loss(good, mask.clone()).into_scalar::<f32>();
        let lb = segmentation_loss(bad, mask).into_scalar::<f32>();
        assert!(lg.is_finite() && lg < 0.01, "{lg}");
        assert!(lb > 5.0, "{lb}");
        assert_eq!(dice_iou(&[true, true, false], &[true, false, false]), (2.0 / 3.0, 0.5));
        assert_eq!(dice_iou(&[false; 4], &[false; 4]), (1.0, 1.0));
    }

    /// The training smoke test: 40 Adam steps on synthetic discs lower the loss by over 20 %.
    #[test]
    fn a_few_training_steps_lower_the_loss() {
        let device = Device::flex().autodiff();
        let mut net = UNet::seeded(UNetConfig { base_channels: 4, depth: 2, stem_factor: 2 }, &device, 11);
        let mut optim = AdamConfig::new().init();
        let (x, y) = batch(4, 32, 7, &device);
        let mut losses = Vec::new();
        for _ in 0..40 {
            let loss = segmentation_loss(net.forward(x.clone()), y.clone());
            losses.push(loss.clone().into_scalar::<f32>());
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(1e-2, net, grads);
        }
        let (first, last) = (losses[0], losses[losses.len() - 1]);
        assert!(last < 0.8 * first, "loss {first} → {last}: {losses:?}");
    }
}
