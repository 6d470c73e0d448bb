//! Pictures: an RGB canvas with lines, circles and text, and the `us/preview` overlay (enclosing
//! circle, its centre, the image-centre marker and the diameter, like thesis Figures 22d and
//! 24). The training curve ([`crate::train`]) is drawn with the same canvas and palette.

use std::path::Path;

use crate::segment::Measurement;

/// An RGB colour.
pub type Rgb = [u8; 3];

pub(crate) const GREEN: Rgb = [60, 220, 90];
pub(crate) const YELLOW: Rgb = [250, 210, 40];
pub(crate) const CYAN: Rgb = [40, 200, 240];
pub(crate) const RED: Rgb = [240, 70, 60];
pub(crate) const WHITE: Rgb = [255, 255, 255];
pub(crate) const GREY: Rgb = [150, 150, 150];

/// An RGB raster, row-major.
pub struct RgbCanvas {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// `3 · width · height` bytes.
    pub pixels: Vec<u8>,
}

impl RgbCanvas {
    /// A canvas filled with `colour`.
    pub fn new(width: usize, height: usize, colour: Rgb) -> RgbCanvas {
        RgbCanvas { width, height, pixels: colour.repeat(width * height) }
    }

    /// A grey frame as RGB.
    fn from_gray(width: usize, height: usize, gray: &[u8]) -> RgbCanvas {
        RgbCanvas { width, height, pixels: gray.iter().flat_map(|&g| [g, g, g]).collect() }
    }

    /// Sets one pixel (clipped).
    pub fn set(&mut self, x: i64, y: i64, colour: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = 3 * (y as usize * self.width + x as usize);
            self.pixels[i..i + 3].copy_from_slice(&colour);
        }
    }

    /// A `thickness`-px line from (x0, y0) to (x1, y1).
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), thickness: i64, colour: Rgb) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = ((x0 + t * (x1 - x0)).round() as i64, (y0 + t * (y1 - y0)).round() as i64);
            for dy in 0..thickness {
                for dx in 0..thickness {
                    self.set(x + dx - thickness / 2, y + dy - thickness / 2, colour);
                }
            }
        }
    }

    /// A circle outline.
    pub fn circle(&mut self, cx: f64, cy: f64, r: f64, thickness: i64, colour: Rgb) {
        let n = ((r * 8.0) as usize).max(24);
        for k in 0..n {
            let (a0, a1) =
                (std::f64::consts::TAU * k as f64 / n as f64, std::f64::consts::TAU * (k + 1) as f64 / n as f64);
            self.line(
                (cx + r * a0.cos(), cy + r * a0.sin()),
                (cx + r * a1.cos(), cy + r * a1.sin()),
                thickness,
                colour,
            );
        }
    }

    /// A `+` marker of half-size `r`.
    pub fn cross(&mut self, cx: f64, cy: f64, r: f64, thickness: i64, colour: Rgb) {
        self.line((cx - r, cy), (cx + r, cy), thickness, colour);
        self.line((cx, cy - r), (cx, cy + r), thickness, colour);
    }

    /// Text in the 5×7 font of `aorta_sim::image`, each font pixel `scale`×`scale`.
    pub fn text(&mut self, x: i64, y: i64, scale: i64, colour: Rgb, text: &str) {
        for (i, c) in text.chars().enumerate() {
            for (row, bits) in aorta_sim::image::glyph(c).iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        for d in 0..scale * scale {
                            let px = x + (i as i64 * 6 + col) * scale + d % scale;
                            self.set(px, y + row as i64 * scale + d / scale, colour);
                        }
                    }
                }
            }
        }
    }

    /// PNG bytes.
    pub fn png(&self) -> Result<Vec<u8>, String> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(&self.pixels).map_err(|e| e.to_string())?;
        w.finish().map_err(|e| e.to_string())?;
        Ok(out)
    }

    /// PNG file.
    pub fn save_png(&self, path: &Path) -> Result<(), String> {
        std::fs::write(path, self.png()?).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// JPEG bytes at `quality` (1–100).
    pub fn jpeg(&self, quality: u8) -> Result<Vec<u8>, String> {
        let (w, h) = (u16::try_from(self.width), u16::try_from(self.height));
        let (Ok(w), Ok(h)) = (w, h) else { return Err(format!("{}×{} too large for JPEG", self.width, self.height)) };
        let mut out = Vec::new();
        jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100))
            .encode(&self.pixels, w, h, jpeg_encoder::ColorType::Rgb)
            .map_err(|e| e.to_string())?;
        Ok(out)
    }
}

/// The preview of a frame: the enclosing circle (green), its centre (yellow), the image centre
/// (cyan cross) and the diameter (or "NO AORTA" in red).
pub fn preview(pixels: &[u8], width: usize, height: usize, mm_per_px: f64, m: &Measurement) -> RgbCanvas {
    let mut c = RgbCanvas::from_gray(width, height, pixels);
    let s = (width / 256).max(1) as i64;
    c.cross((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0, 6.0 * s as f64, s, CYAN);
    if m.detected {
        let r = m.mec_diameter_mm / mm_per_px / 2.0;
        c.circle(m.center_px[0], m.center_px[1], r, s, GREEN);
        c.cross(m.center_px[0], m.center_px[1], 3.0 * s as f64, s, YELLOW);
        let label = format!("D {:.1} MM  MIN {:.1} MM", m.mec_diameter_mm, m.minor_diameter_mm);
        c.text(4 * s, 4 * s, s, GREEN, &label);
        c.text(4 * s, 14 * s, s, WHITE, &format!("CONF {:.0}%", 100.0 * m.confidence));
    } else {
        c.text(4 * s, 4 * s, s, RED, "NO AORTA");
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preview_draws_the_circle_and_encodes_as_jpeg() {
        let m = Measurement {
            detected: true,
            center_px: [100.0, 80.0],
            mec_diameter_mm: 20.0,
            minor_diameter_mm: 19.0,
            confidence: 0.9,
            ..Measurement::default()
        };
        let c = preview(&vec![0; 256 * 256], 256, 256, 0.5, &m);
        // The circle (r = 20 px) passes through (120, 80); the image-centre cross at (127.5, 127.5).
        let at = |x: usize, y: usize| &c.pixels[3 * (y * 256 + x)..3 * (y * 256 + x) + 3];
        assert_eq!(at(120, 80), GREEN);
        assert_eq!(at(100, 80), YELLOW);
        assert_eq!(at(128, 124), CYAN);
        let jpeg = c.jpeg(80).unwrap();
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
        assert!(jpeg.len() > 500 && jpeg.len() < 64 * 1024, "{}", jpeg.len());
        let none = preview(&vec![0; 64 * 64], 64, 64, 0.5, &Measurement::default());
        assert!(none.pixels.chunks(3).any(|p| p == RED));
    }
}
