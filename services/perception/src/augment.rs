//! Training augmentation as in thesis §4.1: brightness and contrast, horizontal flip, scaling
//! 80–120 % and rotation ±20°, about the image centre. The image is resampled bilinearly; the
//! mask bilinearly and then thresholded at 0.5, so it stays binary. Pixels mapped from outside
//! the frame are black (what the scanner shows outside its sector) and not aorta.
//!
//! Beyond the thesis, image-level domain randomisation of what differs between scanners after
//! the simulator's own randomisation ([`crate::randomise`]): the log-compression curve (a gamma
//! on the displayed intensity), extra blur (another scanner's point spread function or scan
//! conversion), a depth-dependent gain ramp (a mis-set TGC), multiplicative speckle-like noise
//! and additive electronic noise. The mask is unchanged by these.

use aorta_sim::rng::SplitMix64;

/// Ranges the augmentation draws from.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct AugmentSettings {
    /// Added brightness, ± this (intensity in [0, 1]).
    pub brightness: f64,
    /// Contrast factor in `[1 − c, 1 + c]`.
    pub contrast: f64,
    /// Probability of a horizontal flip.
    pub flip_probability: f64,
    /// Scale factor range.
    pub scale: [f64; 2],
    /// Rotation, ± this many degrees.
    pub rotation_deg: f64,
    /// Gamma on the intensity, drawn log-uniformly in `[1/g, g]` (1: none).
    pub gamma: f64,
    /// Largest extra Gaussian blur, px (σ drawn in `[0, this]`).
    pub blur_sigma_px: f64,
    /// Depth gain ramp: the bottom row's gain relative to the top row's, ± this many dB.
    pub tgc_ramp_db: f64,
    /// Largest standard deviation of the multiplicative log-normal noise (σ of ln).
    pub speckle_sigma: f64,
    /// Largest standard deviation of the additive noise (intensity in [0, 1]).
    pub noise_sigma: f64,
}

impl Default for AugmentSettings {
    fn default() -> Self {
        Self {
            brightness: 0.1,
            contrast: 0.2,
            flip_probability: 0.5,
            scale: [0.8, 1.2],
            rotation_deg: 20.0,
            gamma: 1.6,
            blur_sigma_px: 1.2,
            tgc_ramp_db: 6.0,
            speckle_sigma: 0.25,
            noise_sigma: 0.03,
        }
    }
}

impl AugmentSettings {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), String> {
        let ok = self.brightness.is_finite()
            && (0.0..=0.5).contains(&self.brightness)
            && (0.0..1.0).contains(&self.contrast)
            && (0.0..=1.0).contains(&self.flip_probability)
            && self.scale[0] > 0.2
            && self.scale[0] <= self.scale[1]
            && self.scale[1] < 5.0
            && (0.0..=180.0).contains(&self.rotation_deg)
            && (1.0..=4.0).contains(&self.gamma)
            && (0.0..=5.0).contains(&self.blur_sigma_px)
            && (0.0..=30.0).contains(&self.tgc_ramp_db)
            && (0.0..=1.0).contains(&self.speckle_sigma)
            && (0.0..=0.3).contains(&self.noise_sigma);
        if ok { Ok(()) } else { Err(format!("augmentation ranges out of bounds: {self:?}")) }
    }
}

/// One drawn transform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augmentation {
    /// Added brightness.
    pub brightness: f64,
    /// Contrast factor (about mid-grey 0.5).
    pub contrast: f64,
    /// Mirror left–right.
    pub flip: bool,
    /// Scale factor (> 1 enlarges).
    pub scale: f64,
    /// Rotation, rad (counter-clockwise on screen).
    pub rotation_rad: f64,
    /// Gamma on the intensity.
    pub gamma: f64,
    /// Extra Gaussian blur, px (0: none).
    pub blur_sigma_px: f64,
    /// Gain of the bottom row relative to the top row, dB (linear in depth between).
    pub tgc_ramp_db: f64,
    /// Standard deviation of ln of the multiplicative noise.
    pub speckle_sigma: f64,
    /// Standard deviation of the additive noise.
    pub noise_sigma: f64,
    /// Seed of the noise fields.
    pub noise_seed: u64,
}

impl Augmentation {
    /// The identity transform.
    pub const IDENTITY: Augmentation = Augmentation {
        brightness: 0.0,
        contrast: 1.0,
        flip: false,
        scale: 1.0,
        rotation_rad: 0.0,
        gamma: 1.0,
        blur_sigma_px: 0.0,
        tgc_ramp_db: 0.0,
        speckle_sigma: 0.0,
        noise_sigma: 0.0,
        noise_seed: 0,
    };

    /// Draws a transform from `settings`.
    pub fn draw(settings: &AugmentSettings, rng: &mut SplitMix64) -> Augmentation {
        Augmentation {
            brightness: rng.range(-settings.brightness, settings.brightness),
            contrast: rng.range(1.0 - settings.contrast, 1.0 + settings.contrast),
            flip: rng.uniform() < settings.flip_probability,
            scale: rng.range(settings.scale[0], settings.scale[1]),
            rotation_rad: rng.range(-settings.rotation_deg, settings.rotation_deg).to_radians(),
            gamma: settings.gamma.powf(rng.range(-1.0, 1.0)),
            blur_sigma_px: rng.range(0.0, settings.blur_sigma_px),
            tgc_ramp_db: rng.range(-settings.tgc_ramp_db, settings.tgc_ramp_db),
            speckle_sigma: rng.range(0.0, settings.speckle_sigma),
            noise_sigma: rng.range(0.0, settings.noise_sigma),
            noise_seed: rng.next_u64(),
        }
    }

    /// Applies the transform to a `size`×`size` frame and mask (u8), writing the network input
    /// (intensity in [0, 1]) and the target (0 or 1) into `image_out` and `mask_out`.
    pub fn apply(&self, size: usize, image: &[u8], mask: &[u8], image_out: &mut [f32], mask_out: &mut [f32]) {
        let c = (size as f64 - 1.0) / 2.0;
        let (sin, cos) = self.rotation_rad.sin_cos();
        let sample = |src: &[u8], x: f64, y: f64| -> f64 {
            if x < 0.0 || y < 0.0 || x > size as f64 - 1.0 || y > size as f64 - 1.0 {
                return 0.0;
            }
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(size - 1), (y0 + 1).min(size - 1));
            let (fx, fy) = (x - x0 as f64, y - y0 as f64);
            let v = |xx: usize, yy: usize| f64::from(src[yy * size + xx]);
            let top = v(x0, y0) * (1.0 - fx) + v(x1, y0) * fx;
            let bottom = v(x0, y1) * (1.0 - fx) + v(x1, y1) * fx;
            top * (1.0 - fy) + bottom * fy
        };
        for row in 0..size {
            for col in 0..size {
                // Inverse map: output pixel → source pixel (undo flip, rotation, scale).
                let x = if self.flip { size as f64 - 1.0 - col as f64 } else { col as f64 } - c;
                let y = row as f64 - c;
                let (sx, sy) = ((cos * x - sin * y) / self.scale + c, (sin * x + cos * y) / self.scale + c);
                let i = row * size + col;
                let v = sample(image, sx, sy) / 255.0;
                image_out[i] = (((v - 0.5) * self.contrast + 0.5 + self.brightness).clamp(0.0, 1.0)) as f32;
                mask_out[i] = if sample(mask, sx, sy) >= 127.5 { 1.0 } else { 0.0 };
            }
        }
        self.scanner_look(size, image_out);
    }

    /// The image-level domain randomisation (module docs), in place on intensities in [0, 1].
    fn scanner_look(&self, size: usize, image: &mut [f32]) {
        if self.blur_sigma_px > 0.05 {
            blur(size, image, self.blur_sigma_px);
        }
        let mut rng = SplitMix64::new(self.noise_seed);
        let ramp_per_row = self.tgc_ramp_db / 20.0 / (size.max(2) - 1) as f64;
        let gamma = self.gamma as f32;
        for (i, v) in image.iter_mut().enumerate() {
            // Black stays black: outside the sector there is no echo to amplify or disturb.
            if *v <= 0.0 {
                continue;
            }
            let gain = 10f64.powf(ramp_per_row * (i / size) as f64);
            let speckle = (self.speckle_sigma * rng.normal()).exp();
            let x = f64::from(v.powf(gamma)) * gain * speckle + self.noise_sigma * rng.normal();
            *v = x.clamp(0.0, 1.0) as f32;
        }
    }
}

/// Separable Gaussian blur of a `size`×`size` image, edges clamped.
fn blur(size: usize, image: &mut [f32], sigma_px: f64) {
    let half = (3.0 * sigma_px).ceil() as isize;
    let kernel: Vec<f32> =
        (-half..=half).map(|k| (-((k * k) as f64) / (2.0 * sigma_px * sigma_px)).exp() as f32).collect();
    let total: f32 = kernel.iter().sum();
    let mut tmp = vec![0.0f32; image.len()];
    let n = size as isize;
    let at = |k: isize| k.clamp(0, n - 1) as usize;
    for r in 0..size {
        for c in 0..size {
            let acc: f32 =
                kernel.iter().enumerate().map(|(t, w)| w * image[r * size + at(c as isize + t as isize - half)]).sum();
            tmp[r * size + c] = acc / total;
        }
    }
    for r in 0..size {
        for c in 0..size {
            let acc: f32 =
                kernel.iter().enumerate().map(|(t, w)| w * tmp[at(r as isize + t as isize - half) * size + c]).sum();
            image[r * size + c] = acc / total;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(size: usize, cx: f64, cy: f64, r: f64) -> Vec<u8> {
        (0..size * size)
            .map(|i| if ((i % size) as f64 - cx).hypot((i / size) as f64 - cy) <= r { 255 } else { 0 })
            .collect()
    }

    fn area(mask: &[f32]) -> f32 {
        mask.iter().sum()
    }

    #[test]
    fn identity_reproduces_the_input() {
        let m = disc(32, 10.0, 12.0, 5.0);
        let (mut img, mut msk) = (vec![0.0; 1024], vec![0.0; 1024]);
        Augmentation::IDENTITY.apply(32, &m, &m, &mut img, &mut msk);
        for i in 0..1024 {
            assert_eq!(msk[i], f32::from(m[i] / 255));
            assert!((img[i] - f32::from(m[i]) / 255.0).abs() < 1e-6);
        }
    }

    #[test]
    fn flip_mirrors_scale_grows_rotation_moves_about_the_centre() {
        let size = 64;
        let m = disc(size, 20.0, 31.5, 6.0);
        let (mut img, mut msk) = (vec![0.0; size * size], vec![0.0; size * size]);
        let flip = Augmentation { flip: true, ..Augmentation::IDENTITY };
        flip.apply(size, &m, &m, &mut img, &mut msk);
        assert_eq!(msk[31 * size + 63 - 20], 1.0);
        assert_eq!(msk[31 * size + 20], 0.0);
        let big = Augmentation { scale: 1.2, ..Augmentation::IDENTITY };
        big.apply(size, &m, &m, &mut img, &mut msk);
        let a = area(&msk);
        let base = m.iter().filter(|&&v| v > 0).count() as f32;
        assert!((a / base - 1.44).abs() < 0.1, "{a} vs {base}");
        // A quarter turn moves a disc left of the centre to above or below it, area kept.
        let turn = Augmentation { rotation_rad: std::f64::consts::FRAC_PI_2, ..Augmentation::IDENTITY };
        turn.apply(size, &m, &m, &mut img, &mut msk);
        assert!((area(&msk) / base - 1.0).abs() < 0.05);
        assert_eq!(msk[31 * size + 20], 0.0);
        assert!(msk[20 * size + 31] == 1.0 || msk[43 * size + 31] == 1.0);
    }

    #[test]
    fn scanner_look_blurs_ramps_and_adds_noise_but_keeps_black_and_the_mask() {
        let size = 64;
        let m = disc(size, 31.5, 31.5, 10.0);
        let grey = vec![128u8; size * size];
        let (mut base, mut msk) = (vec![0.0; size * size], vec![0.0; size * size]);
        Augmentation::IDENTITY.apply(size, &grey, &m, &mut base, &mut msk);
        let ramp = Augmentation { tgc_ramp_db: 6.0, ..Augmentation::IDENTITY };
        let (mut out, mut msk2) = (vec![0.0; size * size], vec![0.0; size * size]);
        ramp.apply(size, &grey, &m, &mut out, &mut msk2);
        assert_eq!(msk, msk2, "the mask does not change");
        let ratio = out[(size - 1) * size] / out[0];
        assert!((ratio - 10f32.powf(6.0 / 20.0)).abs() < 0.02, "bottom/top gain {ratio} for +6 dB");
        let noisy = Augmentation { speckle_sigma: 0.3, noise_seed: 9, ..Augmentation::IDENTITY };
        noisy.apply(size, &grey, &m, &mut out, &mut msk2);
        let mean = out.iter().sum::<f32>() / out.len() as f32;
        let sd = (out.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / out.len() as f32).sqrt();
        assert!(sd > 0.1 * mean, "multiplicative noise spreads a flat grey: sd {sd}, mean {mean}");
        let mut edge = vec![0u8; size * size];
        edge.iter_mut().enumerate().for_each(|(i, v)| *v = if i % size >= size / 2 { 200 } else { 100 });
        let blurred = Augmentation { blur_sigma_px: 2.0, ..Augmentation::IDENTITY };
        blurred.apply(size, &edge, &m, &mut out, &mut msk2);
        let step = out[10 * size + size / 2] - out[10 * size + size / 2 - 1];
        assert!(step < 0.5 * (100.0 / 255.0), "blur softens a step edge: {step}");
        let dark = vec![0u8; size * size];
        let all = Augmentation { tgc_ramp_db: 6.0, speckle_sigma: 0.3, noise_sigma: 0.05, ..Augmentation::IDENTITY };
        all.apply(size, &dark, &m, &mut out, &mut msk2);
        assert!(out.iter().all(|&v| v == 0.0), "outside the sector stays black");
    }

    #[test]
    fn brightness_and_contrast_stay_in_range_and_drawn_values_respect_settings() {
        let s = AugmentSettings::default();
        assert!(s.validate().is_ok());
        assert!(AugmentSettings { scale: [1.2, 0.8], ..s.clone() }.validate().is_err());
        let mut rng = SplitMix64::new(3);
        for _ in 0..200 {
            let a = Augmentation::draw(&s, &mut rng);
            assert!((0.8..=1.2).contains(&a.scale) && a.rotation_rad.abs() <= 20f64.to_radians());
            assert!(a.brightness.abs() <= 0.1 && (0.8..=1.2).contains(&a.contrast));
        }
        let img: Vec<u8> = (0..=255).collect();
        let (mut out, mut msk) = (vec![0.0; 256], vec![0.0; 256]);
        Augmentation { brightness: 0.3, contrast: 1.5, ..Augmentation::IDENTITY }
            .apply(16, &img, &img, &mut out, &mut msk);
        assert!(out.iter().all(|v| (0.0..=1.0).contains(v)));
        assert_eq!(out[255], 1.0);
    }
}
