//! PNG output and the labelled contact sheet of `aorta sim gallery`.

use std::path::Path;

use crate::error::SimError;

/// Writes an 8-bit greyscale image as PNG.
pub fn save_png_gray(path: &Path, width: usize, height: usize, pixels: &[u8]) -> Result<(), SimError> {
    if pixels.len() != width * height {
        return Err(SimError::Encode(format!("{} bytes for a {width}×{height} image", pixels.len())));
    }
    let file = std::fs::File::create(path).map_err(|e| SimError::Io { path: path.to_owned(), source: e })?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(|e| SimError::Encode(format!("{}: {e}", path.display())))?;
    w.write_image_data(pixels).map_err(|e| SimError::Encode(format!("{}: {e}", path.display())))?;
    w.finish().map_err(|e| SimError::Encode(format!("{}: {e}", path.display())))
}

/// Reads a PNG as 8-bit greyscale (colour images by their luma, 16-bit by their high byte,
/// alpha dropped): `(width, height, pixels)`.
pub fn load_png_gray(path: &Path) -> Result<(usize, usize, Vec<u8>), SimError> {
    let bad = |e: &dyn std::fmt::Display| SimError::Encode(format!("{}: not a readable PNG: {e}", path.display()));
    let file = std::fs::File::open(path).map_err(|e| SimError::Io { path: path.to_owned(), source: e })?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().map_err(|e| bad(&e))?;
    let size = reader.output_buffer_size().ok_or_else(|| bad(&"image too large"))?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(|e| bad(&e))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let channels = info.color_type.samples();
    let px = buf[..info.buffer_size()].chunks_exact(channels);
    let gray = match info.color_type {
        png::ColorType::Grayscale | png::ColorType::GrayscaleAlpha => px.map(|c| c[0]).collect(),
        png::ColorType::Rgb | png::ColorType::Rgba => {
            px.map(|c| ((299 * u32::from(c[0]) + 587 * u32::from(c[1]) + 114 * u32::from(c[2])) / 1000) as u8).collect()
        }
        png::ColorType::Indexed => return Err(bad(&"palette image was not expanded")),
    };
    Ok((w, h, gray))
}

/// 5×7 bitmap glyphs (rows top to bottom, bit 4 = leftmost column) for labels.
pub fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        _ => [0; 7],
    }
}

/// A greyscale canvas for contact sheets.
pub struct Canvas {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Pixels, row-major.
    pub pixels: Vec<u8>,
}

impl Canvas {
    /// A canvas filled with `value`.
    pub fn new(width: usize, height: usize, value: u8) -> Canvas {
        Canvas { width, height, pixels: vec![value; width * height] }
    }

    /// Copies a `w`×`h` image with its top-left corner at (`x`, `y`), clipped.
    pub fn blit(&mut self, x: usize, y: usize, w: usize, h: usize, src: &[u8]) {
        for r in 0..h.min(self.height.saturating_sub(y)) {
            let n = w.min(self.width.saturating_sub(x));
            let dst = (y + r) * self.width + x;
            self.pixels[dst..dst + n].copy_from_slice(&src[r * w..r * w + n]);
        }
    }

    /// Draws `text` with its top-left corner at (`x`, `y`), each font pixel `scale`×`scale`.
    pub fn text(&mut self, x: usize, y: usize, scale: usize, value: u8, text: &str) {
        for (i, c) in text.chars().enumerate() {
            let g = glyph(c);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        for dy in 0..scale {
                            for dx in 0..scale {
                                let px = x + (i * 6 + col) * scale + dx;
                                let py = y + row * scale + dy;
                                if px < self.width && py < self.height {
                                    self.pixels[py * self.width + px] = value;
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// Draws the outline of a circle (for marking the true section).
    pub fn circle(&mut self, cx: f64, cy: f64, r: f64, value: u8) {
        let n = (r * 8.0).max(16.0) as usize;
        for k in 0..n {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            let (x, y) = (cx + r * a.cos(), cy + r * a.sin());
            if x >= 0.0 && y >= 0.0 && (x as usize) < self.width && (y as usize) < self.height {
                self.pixels[y as usize * self.width + x as usize] = value;
            }
        }
    }

    /// Writes the canvas as PNG.
    pub fn save(&self, path: &Path) -> Result<(), SimError> {
        save_png_gray(path, self.width, self.height, &self.pixels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_marks_pixels_and_png_writes() {
        let mut c = Canvas::new(64, 16, 0);
        c.text(1, 1, 1, 255, "AORTA 21.0");
        assert!(c.pixels.iter().filter(|&&p| p == 255).count() > 40);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.png");
        c.save(&p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert!(save_png_gray(&p, 3, 3, &[0; 8]).is_err());
    }

    #[test]
    fn grey_png_round_trips_and_garbage_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.png");
        let px: Vec<u8> = (0..12 * 7).map(|i| (i * 3) as u8).collect();
        save_png_gray(&path, 12, 7, &px).unwrap();
        assert_eq!(load_png_gray(&path).unwrap(), (12, 7, px));
        std::fs::write(&path, b"not a png").unwrap();
        let e = load_png_gray(&path).unwrap_err().to_string();
        assert!(e.contains("not a readable PNG"), "{e}");
    }
}
