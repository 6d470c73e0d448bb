//! The relativistic average standard GAN losses (RaSGAN, Jolicoeur-Martineau 2019; thesis §3.2),
//! for both networks. With the discriminator's logits C(x) of a batch's real frames x_r and
//! generated frames x_f = G(z, m):
//!
//! * `D̃(x_r) = σ(C(x_r) − E_f[C(x_f)])`, `D̃(x_f) = σ(C(x_f) − E_r[C(x_r)])`;
//! * discriminator: `L_D = −E_r[ln D̃(x_r)] − E_f[ln(1 − D̃(x_f))]`;
//! * generator: `L_G = −E_f[ln D̃(x_f)] − E_r[ln(1 − D̃(x_r))]`.
//!
//! Evaluated as `ln σ(t)` and `ln(1 − σ(t)) = ln σ(−t)` (burn's stable log-sigmoid), so large
//! logits neither overflow nor lose the gradient.

use burn::tensor::{Tensor, activation};

/// The relative logits `(C(x_r) − E_f[C(x_f)], C(x_f) − E_r[C(x_r)])` of `[B, 1]` logits.
fn relative(real: Tensor<2>, fake: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    let (real_mean, fake_mean) = (real.clone().mean().reshape([1, 1]), fake.clone().mean().reshape([1, 1]));
    (real - fake_mean, fake - real_mean)
}

/// `L_D` (module doc) of the discriminator's logits for real and generated frames.
pub fn discriminator_loss(real: Tensor<2>, fake: Tensor<2>) -> Tensor<1> {
    let (r, f) = relative(real, fake);
    activation::log_sigmoid(r).mean().neg() - activation::log_sigmoid(f.neg()).mean()
}

/// `L_G` (module doc) of the discriminator's logits for real and generated frames.
pub fn generator_loss(real: Tensor<2>, fake: Tensor<2>) -> Tensor<1> {
    let (r, f) = relative(real, fake);
    activation::log_sigmoid(f).mean().neg() - activation::log_sigmoid(r.neg()).mean()
}

/// The discriminator's accuracy: the fraction of real frames with `D̃(x_r) > ½` and generated
/// ones with `D̃(x_f) < ½`, over both (½ means it cannot tell them apart).
pub fn discriminator_accuracy(real: &[f32], fake: &[f32]) -> f64 {
    let mean = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len().max(1) as f64;
    let (mr, mf) = (mean(real), mean(fake));
    let right =
        real.iter().filter(|&&r| f64::from(r) > mf).count() + fake.iter().filter(|&&f| f64::from(f) < mr).count();
    right as f64 / (real.len() + fake.len()).max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn logits(v: &[f32], device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v.to_vec(), [v.len(), 1]), device)
    }

    fn sigma(t: f64) -> f64 {
        1.0 / (1.0 + (-t).exp())
    }

    /// The module doc's formulas written out for a small batch.
    #[test]
    fn both_losses_equal_the_hand_computation() {
        let device = Device::flex();
        let (real, fake) = ([1.0f32, 2.0, -0.5], [0.0f32, -1.0]);
        let mr = (1.0 + 2.0 - 0.5) / 3.0;
        let mf = (0.0 - 1.0) / 2.0;
        let d = -(real.iter().map(|&r| sigma(f64::from(r) - mf).ln()).sum::<f64>() / 3.0)
            - fake.iter().map(|&f| (1.0 - sigma(f64::from(f) - mr)).ln()).sum::<f64>() / 2.0;
        let g = -(fake.iter().map(|&f| sigma(f64::from(f) - mr).ln()).sum::<f64>() / 2.0)
            - real.iter().map(|&r| (1.0 - sigma(f64::from(r) - mf)).ln()).sum::<f64>() / 3.0;
        let ld = discriminator_loss(logits(&real, &device), logits(&fake, &device)).into_scalar::<f32>();
        let lg = generator_loss(logits(&real, &device), logits(&fake, &device)).into_scalar::<f32>();
        assert!((f64::from(ld) - d).abs() < 1e-5, "{ld} vs {d}");
        assert!((f64::from(lg) - g).abs() < 1e-5, "{lg} vs {g}");
        // Indistinguishable logits: both losses are 2 ln 2.
        let same = discriminator_loss(logits(&[0.3, 0.3], &device), logits(&[0.3, 0.3], &device)).into_scalar::<f32>();
        assert!((f64::from(same) - 2.0 * std::f64::consts::LN_2).abs() < 1e-6);
    }

    #[test]
    fn large_logits_stay_finite() {
        let device = Device::flex();
        let (real, fake) = (logits(&[200.0, 150.0], &device), logits(&[-300.0, -250.0], &device));
        let ld = discriminator_loss(real.clone(), fake.clone()).into_scalar::<f32>();
        let lg = generator_loss(real, fake).into_scalar::<f32>();
        assert!(ld.is_finite() && ld.abs() < 1e-3, "a perfect discriminator: L_D → 0, got {ld}");
        assert!(lg.is_finite() && lg > 100.0, "a beaten generator: L_G large, got {lg}");
    }

    #[test]
    fn accuracy_counts_each_side_against_the_other_sides_mean() {
        assert_eq!(discriminator_accuracy(&[2.0, 3.0], &[-1.0, 0.0]), 1.0);
        assert_eq!(discriminator_accuracy(&[-1.0, 0.0], &[2.0, 3.0]), 0.0);
        assert_eq!(discriminator_accuracy(&[1.0, 1.0], &[1.0, 1.0]), 0.0);
    }
}
