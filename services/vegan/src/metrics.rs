//! How close a synthetic set is to a real one (thesis §3.3, Table 3), the measures that need no
//! feature network:
//!
//! * **JS distance** of the grey-level histograms: `√JSD(P‖Q)` with `JSD = ½ KL(P‖M) + ½
//!   KL(Q‖M)`, `M = ½(P + Q)`, in bits, so it lies in [0, 1] (0: the same histogram). The thesis
//!   does not give its base; scipy's `jensenshannon` in natural logs is this value × √ln 2.
//! * **SSIM across the sets**: the mean SSIM ([`crate::ssim`]) of seeded random (real, synthetic)
//!   pairs — structure shared by frames that are not copies of each other (the thesis' Table 3
//!   column; real vs real held-out was 0.41 there).
//! * **Mask fidelity**: each synthetic frame segmented by the project's perception network; the
//!   generation failed where the Dice of that segmentation with the conditioning mask is below
//!   0.5 (the thesis reviewed such failures by hand, about 20 %).
//! * **Fréchet distance and KID on the perception encoder's features** ([`frechet_distance`],
//!   [`kernel_inception_distance`]): FID's and KID's formulas (Heusel et al. 2017, Bińkowski et
//!   al. 2018) on the descriptors of the project's own segmentation network
//!   (`aorta_perception::model::UNet::features`) instead of Inception-v3's — an ultrasound-aware
//!   feature space, not comparable with published FIDs — scaled by the real set's RMS feature
//!   value ([`normalise_features`]).

use crate::ssim::{SsimError, ssim};

/// Grey levels of every frame of a set, normalised to a distribution over 0–255.
pub fn grey_histogram<'a>(frames: impl IntoIterator<Item = &'a [u8]>) -> [f64; 256] {
    let mut h = [0.0; 256];
    for f in frames {
        for &p in f {
            h[usize::from(p)] += 1.0;
        }
    }
    let total: f64 = h.iter().sum();
    if total > 0.0 {
        h.iter_mut().for_each(|v| *v /= total);
    }
    h
}

/// The Jensen–Shannon distance of two distributions over the same bins, in bits (module doc).
pub fn js_distance(p: &[f64], q: &[f64]) -> f64 {
    let kl = |a: f64, m: f64| if a > 0.0 { a * (a / m).log2() } else { 0.0 };
    let jsd: f64 = p
        .iter()
        .zip(q)
        .map(|(&a, &b)| {
            let m = 0.5 * (a + b);
            0.5 * kl(a, m) + 0.5 * kl(b, m)
        })
        .sum();
    jsd.max(0.0).sqrt()
}

/// The mean SSIM of `pairs` seeded random pairs, one frame from each set (every frame `side`×
/// `side`).
pub fn cross_ssim(
    real: &[Vec<u8>],
    synthetic: &[Vec<u8>],
    side: usize,
    pairs: usize,
    seed: u64,
) -> Result<f64, SsimError> {
    let mut rng = aorta_sim::rng::SplitMix64::new(seed);
    let mut sum = 0.0;
    for _ in 0..pairs {
        let a = &real[(rng.next_u64() % real.len().max(1) as u64) as usize];
        let b = &synthetic[(rng.next_u64() % synthetic.len().max(1) as u64) as usize];
        sum += ssim(a, b, side, side)?;
    }
    Ok(sum / pairs.max(1) as f64)
}

/// Dice of two masks of the same pixels (1 when both are empty).
pub fn dice(a: &[bool], b: &[bool]) -> f64 {
    let (mut both, mut total) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        both += usize::from(x && y);
        total += usize::from(x) + usize::from(y);
    }
    if total == 0 { 1.0 } else { 2.0 * both as f64 / total as f64 }
}

/// Below this Dice with its conditioning mask a generated frame counts as failed.
pub const FIDELITY_FAILURE_DICE: f64 = 0.5;

/// The mask-fidelity figures of a synthetic set.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Fidelity {
    /// Frames segmented.
    pub frames: usize,
    /// Mean Dice of the segmentation with the conditioning mask.
    pub mean_dice: f64,
    /// Fraction of frames with Dice below [`FIDELITY_FAILURE_DICE`].
    pub failure_rate: f64,
}

/// Mask fidelity from the Dice of each frame's segmentation with its conditioning mask.
pub fn fidelity(dices: &[f64]) -> Fidelity {
    let n = dices.len();
    Fidelity {
        frames: n,
        mean_dice: dices.iter().sum::<f64>() / n.max(1) as f64,
        failure_rate: dices.iter().filter(|&&d| d < FIDELITY_FAILURE_DICE).count() as f64 / n.max(1) as f64,
    }
}

/// [`Fidelity`] of `frames` (each its image and its conditioning mask) under `segmenter`: the
/// network's aorta map (logit ≥ 0, i.e. p ≥ ½, every pixel — not only the largest component,
/// so a second blob counts against the frame) against the mask resampled to the network's input
/// size (nearest).
pub fn mask_fidelity(
    segmenter: &mut aorta_perception::segment::Segmenter,
    frames: &[crate::dataset::Frame],
) -> Result<Fidelity, aorta_perception::error::PerceptionError> {
    let n = segmenter.info().input_size;
    let mut dices = Vec::with_capacity(frames.len());
    for f in frames {
        let found: Vec<bool> = segmenter.logits(&f.image, f.width, f.height)?.iter().map(|&z| z >= 0.0).collect();
        let truth: Vec<bool> = (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) * f.width / n, (i / n) * f.height / n);
                f.mask[y * f.width + x]
            })
            .collect();
        dices.push(dice(&found, &truth));
    }
    Ok(fidelity(&dices))
}

/// Mean and covariance (population) of feature vectors.
fn moments(features: &[Vec<f64>]) -> (nalgebra::DVector<f64>, nalgebra::DMatrix<f64>) {
    let d = features.first().map_or(0, Vec::len);
    let n = features.len().max(1) as f64;
    let mut mean = nalgebra::DVector::zeros(d);
    for f in features {
        mean += nalgebra::DVector::from_column_slice(f);
    }
    mean /= n;
    let mut cov = nalgebra::DMatrix::zeros(d, d);
    for f in features {
        let x = nalgebra::DVector::from_column_slice(f) - &mean;
        cov += &x * x.transpose();
    }
    (mean, cov / n)
}

/// The principal square root of a symmetric positive semi-definite matrix (negative rounding
/// in its eigenvalues clipped to 0).
fn sqrt_psd(m: &nalgebra::DMatrix<f64>) -> nalgebra::DMatrix<f64> {
    let e = nalgebra::linalg::SymmetricEigen::new((m + m.transpose()) * 0.5);
    let roots = e.eigenvalues.map(|v| v.max(0.0).sqrt());
    &e.eigenvectors * nalgebra::DMatrix::from_diagonal(&roots) * e.eigenvectors.transpose()
}

/// The Fréchet distance between Gaussians fitted to two sets of feature vectors (FID's formula):
/// `‖μ_a − μ_b‖² + tr(Σ_a + Σ_b − 2 (Σ_a^½ Σ_b Σ_a^½)^½)`, the product's root taken in its
/// symmetric form so that it stays real.
pub fn frechet_distance(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let (ma, ca) = moments(a);
    let (mb, cb) = moments(b);
    let root_a = sqrt_psd(&ca);
    let cross = sqrt_psd(&(&root_a * &cb * &root_a));
    ((ma - mb).norm_squared() + ca.trace() + cb.trace() - 2.0 * cross.trace()).max(0.0)
}

/// The kernel inception distance on the same features (Bińkowski et al. 2018): the unbiased
/// squared maximum mean discrepancy with the cubic polynomial kernel `k(x, y) = (xᵀy/d + 1)³`.
/// Unlike the Fréchet distance it is unbiased for small sets (it can be slightly negative).
pub fn kernel_inception_distance(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let d = a.first().map_or(1, Vec::len).max(1) as f64;
    let k = |x: &[f64], y: &[f64]| (x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>() / d + 1.0).powi(3);
    let within = |s: &[Vec<f64>]| {
        let n = s.len();
        if n < 2 {
            return 0.0;
        }
        let mut sum = 0.0;
        for i in 0..n {
            for j in 0..n {
                if i != j {
                    sum += k(&s[i], &s[j]);
                }
            }
        }
        sum / (n * (n - 1)) as f64
    };
    let mut across = 0.0;
    for x in a {
        for y in b {
            across += k(x, y);
        }
    }
    within(a) + within(b) - 2.0 * across / (a.len() * b.len()).max(1) as f64
}

/// Divides every feature vector of both sets by the root-mean-square feature value of
/// `reference` (one number), so that distances do not depend on the network's feature scale
/// and KID's `xᵀy/d` is of order one.
pub fn normalise_features(reference: &mut [Vec<f64>], other: &mut [Vec<f64>]) {
    let count = reference.iter().map(Vec::len).sum::<usize>().max(1) as f64;
    let rms = (reference.iter().flatten().map(|v| v * v).sum::<f64>() / count).sqrt();
    if rms > 0.0 && rms.is_finite() {
        for v in reference.iter_mut().chain(other.iter_mut()).flatten() {
            *v /= rms;
        }
    }
}

/// The perception network's descriptor of every frame (8-bit grey, `width`×`height`).
pub fn encoder_features(
    segmenter: &mut aorta_perception::segment::Segmenter,
    frames: &[Vec<u8>],
    width: usize,
    height: usize,
) -> Result<Vec<Vec<f64>>, aorta_perception::error::PerceptionError> {
    frames.iter().map(|f| Ok(segmenter.features(f, width, height)?.into_iter().map(f64::from).collect())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn js_distance_is_zero_for_one_histogram_one_for_disjoint_ones_and_symmetric() {
        let frames: Vec<Vec<u8>> = (0..4).map(|k| (0..100).map(|i| ((i * 7 + k * 13) % 256) as u8).collect()).collect();
        let p = grey_histogram(frames.iter().map(|f| f.as_slice()));
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(js_distance(&p, &p) < 1e-12);
        let (dark, bright) = (grey_histogram([[10u8; 50].as_slice()]), grey_histogram([[200u8; 50].as_slice()]));
        assert!((js_distance(&dark, &bright) - 1.0).abs() < 1e-12);
        // By hand: P = (½, ½, 0), Q = (0, ½, ½): M = (¼, ½, ¼), JSD = ½ bit, distance √½.
        let (a, b) = ([0.5, 0.5, 0.0], [0.0, 0.5, 0.5]);
        assert!((js_distance(&a, &b) - 0.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(js_distance(&a, &b), js_distance(&b, &a));
    }

    #[test]
    fn cross_ssim_is_one_for_copies_and_lower_for_other_frames() {
        let side = 24;
        let frame = |seed: u64| {
            let mut rng = aorta_sim::rng::SplitMix64::new(seed);
            (0..side * side).map(|_| (rng.uniform() * 255.0) as u8).collect::<Vec<u8>>()
        };
        let set = vec![frame(1)];
        assert!((cross_ssim(&set, &set, side, 5, 3).unwrap() - 1.0).abs() < 1e-12);
        let other = vec![frame(2), frame(3)];
        assert!(cross_ssim(&set, &other, side, 10, 3).unwrap() < 0.2);
        assert!(cross_ssim(&set, &[vec![0u8; 4]], side, 1, 3).is_err());
    }

    /// Gaussian samples of mean `shift` in every coordinate.
    fn samples(n: usize, d: usize, shift: f64, seed: u64) -> Vec<Vec<f64>> {
        let mut rng = aorta_sim::rng::SplitMix64::new(seed);
        (0..n).map(|_| (0..d).map(|_| rng.normal() + shift).collect()).collect()
    }

    #[test]
    fn frechet_distance_matches_the_closed_form_and_grows_with_a_shift() {
        let a = samples(400, 3, 0.0, 1);
        assert!(frechet_distance(&a, &a) < 1e-9);
        // Two Gaussians with the same covariance: the squared distance of the means.
        let b: Vec<Vec<f64>> = a.iter().map(|x| x.iter().map(|v| v + 2.0).collect()).collect();
        assert!((frechet_distance(&a, &b) - 12.0).abs() < 1e-9);
        // Scaled by 2: ‖μ − 2μ‖² + tr(Σ + 4Σ − 2·2Σ) = ‖μ‖² + tr(Σ).
        let c: Vec<Vec<f64>> = a.iter().map(|x| x.iter().map(|v| 2.0 * v).collect()).collect();
        let (mean, cov) = moments(&a);
        assert!((frechet_distance(&a, &c) - mean.norm_squared() - cov.trace()).abs() < 1e-6);
    }

    #[test]
    fn kid_is_near_zero_for_one_distribution_and_positive_for_a_shifted_one() {
        let (a, b) = (samples(200, 4, 0.0, 2), samples(200, 4, 0.0, 3));
        let same = kernel_inception_distance(&a, &b);
        let shifted = kernel_inception_distance(&a, &samples(200, 4, 1.0, 4));
        assert!(same.abs() < 0.1 * shifted, "{same} vs {shifted}");
        assert!(shifted > 0.0);
    }

    #[test]
    fn dice_and_fidelity_count_failures_below_a_half() {
        assert_eq!(dice(&[true, true, false], &[true, false, false]), 2.0 / 3.0);
        assert_eq!(dice(&[false; 3], &[false; 3]), 1.0);
        let f = fidelity(&[0.9, 0.4, 0.6, 0.1]);
        assert_eq!(f.frames, 4);
        assert!((f.failure_rate - 0.5).abs() < 1e-12 && (f.mean_dice - 0.5).abs() < 1e-12);
    }
}
