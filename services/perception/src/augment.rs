//! Training augmentation as in thesis §4.1: brightness and contrast, horizontal flip, scaling
//! 80–120 % and rotation ±20°, about the image centre. The image is resampled bilinearly; the
//! mask bilinearly and then thresholded at 0.5, so it stays binary. Pixels mapped from outside
//! the frame are black (what the scanner shows outside its sector) and not aorta.

use aorta_sim::rng::SplitMix64;

/// Ranges the augmentation draws from.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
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
}

impl Default for AugmentSettings {
    fn default() -> Self {
        Self { brightness: 0.1, contrast: 0.2, flip_probability: 0.5, scale: [0.8, 1.2], rotation_deg: 20.0 }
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
            && (0.0..=180.0).contains(&self.rotation_deg);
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
}

impl Augmentation {
    /// The identity transform.
    pub const IDENTITY: Augmentation =
        Augmentation { brightness: 0.0, contrast: 1.0, flip: false, scale: 1.0, rotation_rad: 0.0 };

    /// Draws a transform from `settings`.
    pub fn draw(settings: &AugmentSettings, rng: &mut SplitMix64) -> Augmentation {
        Augmentation {
            brightness: rng.range(-settings.brightness, settings.brightness),
            contrast: rng.range(1.0 - settings.contrast, 1.0 + settings.contrast),
            flip: rng.uniform() < settings.flip_probability,
            scale: rng.range(settings.scale[0], settings.scale[1]),
            rotation_rad: rng.range(-settings.rotation_deg, settings.rotation_deg).to_radians(),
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
