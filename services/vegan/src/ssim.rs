//! The structural similarity index of Wang, Bovik, Sheikh & Simoncelli (2004), "Image quality
//! assessment: from error visibility to structural similarity", IEEE TIP 13(4).
//!
//! For two 8-bit grey frames `a` and `b`, at every pixel where the whole window fits:
//!
//! ```text
//! SSIM = ((2μaμb + C1)(2σab + C2)) / ((μa² + μb² + C1)(σa² + σb² + C2))
//! ```
//!
//! with μ, σ², σab the Gaussian-weighted local means, population variances and covariance
//! (σ = 1.5 px, truncated at 3.5σ: an 11×11 window), C1 = (K1·L)², C2 = (K2·L)², K1 = 0.01,
//! K2 = 0.03, L = 255. The index is the mean of that map over the pixels at least
//! [`WINDOW_RADIUS`] from every border. These are scikit-image's
//! `structural_similarity(a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
//! data_range=255)` settings, against which the tests check it.

/// Standard deviation of the Gaussian window, px.
pub const SIGMA: f64 = 1.5;

/// Half-width of the window: the Gaussian truncated at 3.5σ, `int(3.5·1.5 + 0.5)` = 5 px.
pub const WINDOW_RADIUS: usize = 5;

/// Side of the square window, px (11).
pub const WINDOW: usize = 2 * WINDOW_RADIUS + 1;

/// Dynamic range of an 8-bit frame (L).
const DATA_RANGE: f64 = 255.0;

/// Luminance stabiliser C1 = (0.01·L)².
const C1: f64 = (0.01 * DATA_RANGE) * (0.01 * DATA_RANGE);

/// Contrast stabiliser C2 = (0.03·L)².
const C2: f64 = (0.03 * DATA_RANGE) * (0.03 * DATA_RANGE);

/// Why two buffers have no SSIM.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum SsimError {
    /// The two frames hold different numbers of pixels.
    #[error("the two frames differ in size: {first} and {second} pixels")]
    SizesDiffer {
        /// Pixels in the first frame.
        first: usize,
        /// Pixels in the second frame.
        second: usize,
    },
    /// A buffer does not hold `width·height` pixels.
    #[error("a {width}×{height} frame has {expected} pixels, the buffers hold {len}")]
    Length {
        /// Pixels in each buffer.
        len: usize,
        /// Stated width, px.
        width: usize,
        /// Stated height, px.
        height: usize,
        /// `width·height`, or `usize::MAX` where that overflows.
        expected: usize,
    },
    /// The frame is narrower or lower than the window.
    #[error("a {width}×{height} frame is smaller than the {WINDOW}×{WINDOW} SSIM window")]
    TooSmall {
        /// Width, px.
        width: usize,
        /// Height, px.
        height: usize,
    },
}

/// The normalised Gaussian weights of the window, centre at index [`WINDOW_RADIUS`].
fn gaussian_weights() -> [f64; WINDOW] {
    let mut w = [0.0; WINDOW];
    for (i, wi) in w.iter_mut().enumerate() {
        let x = i as f64 - WINDOW_RADIUS as f64;
        *wi = (-0.5 * x * x / (SIGMA * SIGMA)).exp();
    }
    let sum: f64 = w.iter().sum();
    w.iter_mut().for_each(|wi| *wi /= sum);
    w
}

/// The mean structural similarity of two `width`×`height` 8-bit grey frames (row-major), in
/// [-1, 1], 1 for identical frames.
///
/// Separable filtering, O(W·H·[`WINDOW`]); one work buffer of 5·(W − 10)·H `f64` is allocated
/// per call (the horizontally filtered a, b, a², b², ab), the vertical pass reduces straight
/// into the mean.
pub fn ssim(a: &[u8], b: &[u8], width: usize, height: usize) -> Result<f64, SsimError> {
    if a.len() != b.len() {
        return Err(SsimError::SizesDiffer { first: a.len(), second: b.len() });
    }
    let expected = width.saturating_mul(height);
    if a.len() != expected {
        return Err(SsimError::Length { len: a.len(), width, height, expected });
    }
    if width < WINDOW || height < WINDOW {
        return Err(SsimError::TooSmall { width, height });
    }
    let g = gaussian_weights();
    let out_w = width - 2 * WINDOW_RADIUS;
    let plane = out_w * height;
    // Horizontal pass over the columns where the window fits, every row.
    let mut h = vec![0.0; 5 * plane];
    for y in 0..height {
        let row_a = &a[y * width..(y + 1) * width];
        let row_b = &b[y * width..(y + 1) * width];
        for x in 0..out_w {
            let mut s = [0.0; 5];
            for (k, &wk) in g.iter().enumerate() {
                let (pa, pb) = (f64::from(row_a[x + k]), f64::from(row_b[x + k]));
                s[0] += wk * pa;
                s[1] += wk * pb;
                s[2] += wk * (pa * pa);
                s[3] += wk * (pb * pb);
                s[4] += wk * (pa * pb);
            }
            for (q, sq) in s.iter().enumerate() {
                h[q * plane + y * out_w + x] = *sq;
            }
        }
    }
    // Vertical pass over the rows where the window fits, reduced into the mean.
    let out_h = height - 2 * WINDOW_RADIUS;
    let mut total = 0.0;
    for y in 0..out_h {
        for x in 0..out_w {
            let mut s = [0.0; 5];
            for (k, &wk) in g.iter().enumerate() {
                let at = (y + k) * out_w + x;
                for (q, sq) in s.iter_mut().enumerate() {
                    *sq += wk * h[q * plane + at];
                }
            }
            let [mu_a, mu_b, aa, bb, ab] = s;
            let var_a = aa - mu_a * mu_a;
            let var_b = bb - mu_b * mu_b;
            let cov = ab - mu_a * mu_b;
            total += ((2.0 * mu_a * mu_b + C1) * (2.0 * cov + C2))
                / ((mu_a * mu_a + mu_b * mu_b + C1) * (var_a + var_b + C2));
        }
    }
    Ok(total / (out_w * out_h) as f64)
}

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};

    use proptest::prelude::*;

    use super::*;

    /// A deterministic speckle-like frame (xorshift noise over a smooth ramp).
    fn pattern(width: usize, height: usize, seed: u64) -> Vec<u8> {
        let mut state = seed | 1;
        (0..width * height)
            .map(|i| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let ramp = (i % width) as u64 * 100 / width as u64;
                (ramp + state % 120) as u8
            })
            .collect()
    }

    fn fixtures() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
    }

    fn read_grey_png(path: &Path) -> (usize, usize, Vec<u8>) {
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.color_type, info.bit_depth), (png::ColorType::Grayscale, png::BitDepth::Eight));
        buf.truncate(info.buffer_size());
        (info.width as usize, info.height as usize, buf)
    }

    #[test]
    fn identical_frames_score_one() {
        let a = pattern(40, 30, 7);
        assert!((ssim(&a, &a, 40, 30).unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn an_offset_or_noise_lowers_the_index() {
        let a = pattern(40, 30, 7);
        let offset: Vec<u8> = a.iter().map(|&p| p + 30).collect();
        let noisy: Vec<u8> = a.iter().zip(pattern(40, 30, 99)).map(|(&p, n)| p.saturating_add(n / 3)).collect();
        let s_offset = ssim(&a, &offset, 40, 30).unwrap();
        let s_noisy = ssim(&a, &noisy, 40, 30).unwrap();
        assert!(s_offset < 1.0 - 1e-3 && s_offset > 0.5, "{s_offset}");
        assert!(s_noisy < 0.95, "{s_noisy}");
    }

    #[test]
    fn it_is_symmetric() {
        let (a, b) = (pattern(23, 17, 3), pattern(23, 17, 5));
        assert_eq!(ssim(&a, &b, 23, 17).unwrap(), ssim(&b, &a, 23, 17).unwrap());
    }

    #[test]
    fn constant_frames_reduce_to_the_luminance_term() {
        // σ = 0 everywhere: SSIM = (2·100·150 + C1) / (100² + 150² + C1), C1 = 2.55².
        let (a, b) = (vec![100; 12 * 11], vec![150; 12 * 11]);
        let c1 = 2.55 * 2.55;
        let expected = (2.0 * 100.0 * 150.0 + c1) / (100.0 * 100.0 + 150.0 * 150.0 + c1);
        assert!((ssim(&a, &b, 12, 11).unwrap() - expected).abs() < 1e-9);
        // Black against white: C1 / (255² + C1), about 1.0e-4.
        let s = ssim(&[0; 121], &[255; 121], 11, 11).unwrap();
        assert!((s - c1 / (255.0 * 255.0 + c1)).abs() < 1e-12, "{s}");
    }

    #[test]
    fn bad_buffers_are_refused_with_what_is_wrong() {
        let e = ssim(&[0; 200], &[0; 199], 20, 10).unwrap_err();
        assert_eq!(e.to_string(), "the two frames differ in size: 200 and 199 pixels");
        let e = ssim(&[0; 200], &[0; 200], 20, 11).unwrap_err();
        assert_eq!(e.to_string(), "a 20×11 frame has 220 pixels, the buffers hold 200");
        let e = ssim(&[0; 200], &[0; 200], 20, 10).unwrap_err();
        assert_eq!(e.to_string(), "a 20×10 frame is smaller than the 11×11 SSIM window");
        assert!(matches!(ssim(&[], &[], usize::MAX, 2), Err(SsimError::Length { expected: usize::MAX, .. })));
    }

    #[test]
    fn agrees_with_scikit_image_on_the_fixtures() {
        let text = std::fs::read_to_string(fixtures().join("ssim_expected.json")).unwrap();
        let expected: serde_json::Value = serde_json::from_str(&text).unwrap();
        let pairs = expected["pairs"].as_array().unwrap();
        assert_eq!(pairs.len(), 3);
        for pair in pairs {
            let (w, h, a) = read_grey_png(&fixtures().join(pair["a"].as_str().unwrap()));
            let (wb, hb, b) = read_grey_png(&fixtures().join(pair["b"].as_str().unwrap()));
            assert_eq!((w, h), (wb, hb));
            assert_eq!((w as u64, h as u64), (pair["width"].as_u64().unwrap(), pair["height"].as_u64().unwrap()));
            let reference = pair["ssim"].as_f64().unwrap();
            let ours = ssim(&a, &b, w, h).unwrap();
            assert!((ours - reference).abs() < 1e-9, "{}: ours {ours}, scikit-image {reference}", pair["a"]);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        #[test]
        fn it_is_bounded_and_symmetric(w in 11usize..20, h in 11usize..20, sa: u64, sb: u64) {
            let (a, b) = (pattern(w, h, sa), pattern(w, h, sb));
            let s = ssim(&a, &b, w, h).unwrap();
            prop_assert!((-1.0..=1.0 + 1e-12).contains(&s));
            prop_assert_eq!(s, ssim(&b, &a, w, h).unwrap());
        }
    }
}
