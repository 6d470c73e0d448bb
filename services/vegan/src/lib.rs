//! VEGAN (thesis chapter 3): a progressive GAN that generates ultrasound frames of the abdominal
//! aorta from binary segmentation masks, so that a clinic's few hundred labelled frames can be
//! multiplied into a training set.
//!
//! * [`dataset`]: image + mask PNG pairs with a manifest, near-duplicate removal (SSIM > 0.98
//!   against the previous kept frame, as §3.3), resizing; every bad file refused by name.
//! * [`ssim`]: the structural similarity index (Wang et al. 2004).
//! * [`model`]: the generator of §3.2 (noise + mask, the mask concatenated before every ×2
//!   up-sampling and before every to-output block, PixelNorm in the initial block, BatchNorm
//!   after, fixed linear fade-in) and a progressive discriminator that sees image and mask.
//! * [`loss`]: the relativistic average standard GAN losses (RaSGAN, §3.2).
//! * [`metrics`]: JS distance of grey levels, SSIM across sets, mask fidelity under the
//!   perception network.
//! * [`bench`]: the workloads of `aorta bench vegan` (training iterations, generation).
//! * [`train`]: progressive training with the thesis' schedule, checkpoints, sample grids and
//!   loss curves, resumable; generation from masks with the α of the thesis' splits.
//!
//! Written against burn's device-generic API: the pure-Rust `flex` CPU backend by default.

pub mod bench;
pub mod dataset;
pub mod loss;
pub mod metrics;
pub mod model;
pub mod ssim;
pub mod train;
