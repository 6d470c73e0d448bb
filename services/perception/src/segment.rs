//! Inference: a trained [`UNet`] loaded from a model directory, and the measurement of one frame
//! (DESIGN §6): resample to the network input, probability map, threshold at 0.5, largest
//! 8-connected component, minimum enclosing circle (the thesis' diameter) and least-squares
//! ellipse (minor axis: the obliquity-corrected diameter), pixel → mm, the centre's offset from
//! the image centre (the (x_u, y_u) of thesis eq. 1) and a confidence.
//!
//! A model directory holds `weights.bpk` (burn's burnpack record) and `model.json`
//! ([`ModelInfo`]: architecture, input size and how it was trained).

use std::path::Path;

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Device;

use crate::engine::{Engine, EngineKind};
use crate::error::PerceptionError;
use crate::geometry;
use crate::model::{UNet, UNetConfig};

/// Schema tag of `model.json`.
pub const MODEL_SCHEMA: &str = "aorta.perception.model.v1";
/// File name of the weights in a model directory.
pub const WEIGHTS_FILE: &str = "weights.bpk";
/// File name of the description in a model directory.
pub const INFO_FILE: &str = "model.json";

/// `services/perception/models/aorta-unet/model.json`, built in.
const BUILTIN_INFO: &str = include_str!("../models/aorta-unet/model.json");
/// `services/perception/models/aorta-unet/weights.bpk`, built in.
const BUILTIN_WEIGHTS: &[u8] = include_bytes!("../models/aorta-unet/weights.bpk");

/// `model.json`: what a model directory holds.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelInfo {
    /// Always [`MODEL_SCHEMA`].
    pub schema: String,
    /// Architecture name (`compact`, `wide`).
    pub arch: String,
    /// Network shape.
    pub unet: UNetConfig,
    /// Square input side, px; frames are resampled to it.
    pub input_size: usize,
    /// Free-form provenance: command, seed, epochs, data, metrics of the selected epoch.
    pub training: serde_json::Value,
}

/// Post-processing settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PostSettings {
    /// Probability at or above which a pixel is aorta.
    pub threshold: f32,
    /// Smallest component area that counts as a detection, mm² (a 10 mm aorta is ≈ 80 mm²).
    pub min_area_mm2: f64,
    /// Smallest mean probability over the component that counts as a detection.
    pub min_confidence: f64,
    /// Smallest ellipse minor/major ratio that counts as a detection (0: off). An aorta cut up
    /// to 40° off transverse is ≥ 0.75, but aortas clipped by the sector's edge are flatter:
    /// 0.6 removed the one validation false detection (an IVC at the edge) and lowered the
    /// validation Dice from 0.957 to 0.926 through missed clipped aortas, so it is off.
    pub min_axis_ratio: f64,
}

impl Default for PostSettings {
    fn default() -> Self {
        Self { threshold: 0.5, min_area_mm2: 20.0, min_confidence: 0.5, min_axis_ratio: 0.0 }
    }
}

impl PostSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            return Err(format!("threshold {} outside (0, 1)", self.threshold));
        }
        if !(self.min_area_mm2.is_finite() && self.min_area_mm2 >= 0.0) {
            return Err(format!("min_area_mm2 {} must be ≥ 0", self.min_area_mm2));
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return Err(format!("min_confidence {} outside [0, 1]", self.min_confidence));
        }
        if !(0.0..=1.0).contains(&self.min_axis_ratio) {
            return Err(format!("min_axis_ratio {} outside [0, 1]", self.min_axis_ratio));
        }
        Ok(())
    }
}

/// The measurement of one frame (frame pixels: x right, y down, centres at integers).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Measurement {
    /// An aorta-sized component was found.
    pub detected: bool,
    /// Minimum enclosing circle centre, frame px.
    pub center_px: [f64; 2],
    /// The same, mm from the top-left pixel centre.
    pub center_mm: [f64; 2],
    /// Centre minus image centre, mm (x right, y down).
    pub offset_mm: [f64; 2],
    /// Minimum enclosing circle diameter, mm (the thesis' measurement).
    pub mec_diameter_mm: f64,
    /// Ellipse major axis, mm.
    pub ellipse_major_mm: f64,
    /// Ellipse minor axis, mm: the obliquity-corrected diameter.
    pub minor_diameter_mm: f64,
    /// Ellipse major-axis angle from +x, rad.
    pub ellipse_angle_rad: f64,
    /// Mean aorta probability over the component, [0, 1] (0 when nothing is detected).
    pub confidence: f64,
    /// Component area, frame px.
    pub area_px: f64,
}

/// A loaded network with its input buffers, reused frame after frame.
pub struct Segmenter {
    net: UNet,
    engine: Engine,
    info: ModelInfo,
    post: PostSettings,
    input: Vec<f32>,
    logits: Vec<f32>,
    mask: Vec<u8>,
    component: Vec<usize>,
}

impl Segmenter {
    /// Loads `dir/model.json` and `dir/weights.bpk` on the CPU (`flex`) device.
    pub fn load(dir: &Path, post: PostSettings) -> Result<Segmenter, PerceptionError> {
        let info_path = dir.join(INFO_FILE);
        let weights_path = dir.join(WEIGHTS_FILE);
        let bad = |path: &Path, reason: String| PerceptionError::Model { path: path.to_owned(), reason };
        let text = std::fs::read_to_string(&info_path).map_err(|e| bad(&info_path, e.to_string()))?;
        let weights = std::fs::read(&weights_path).map_err(|e| bad(&weights_path, e.to_string()))?;
        Segmenter::from_parts(&text, weights, &info_path, &weights_path, post)
    }

    /// The model shipped in the repository (`services/perception/models/aorta-unet`), built into the binary.
    pub fn builtin(post: PostSettings) -> Result<Segmenter, PerceptionError> {
        let dir = Path::new("services/perception/models/aorta-unet (built in)");
        Segmenter::from_parts(
            BUILTIN_INFO,
            BUILTIN_WEIGHTS.to_vec(),
            &dir.join(INFO_FILE),
            &dir.join(WEIGHTS_FILE),
            post,
        )
    }

    /// A segmenter from the text of `model.json` and the bytes of `weights.bpk` (paths name
    /// them in errors).
    pub fn from_parts(
        info_text: &str,
        weights: Vec<u8>,
        info_path: &Path,
        weights_path: &Path,
        post: PostSettings,
    ) -> Result<Segmenter, PerceptionError> {
        let bad = |path: &Path, reason: String| PerceptionError::Model { path: path.to_owned(), reason };
        let info: ModelInfo = serde_json::from_str(info_text).map_err(|e| bad(info_path, e.to_string()))?;
        if info.schema != MODEL_SCHEMA {
            return Err(bad(info_path, format!("schema {:?}, expected {MODEL_SCHEMA:?}", info.schema)));
        }
        info.unet.validate().map_err(|e| bad(info_path, e))?;
        if info.input_size == 0 || info.input_size > 1024 || !info.input_size.is_multiple_of(info.unet.size_multiple())
        {
            return Err(bad(
                info_path,
                format!(
                    "input_size {} is not a positive multiple of {} (≤ 1024)",
                    info.input_size,
                    info.unet.size_multiple()
                ),
            ));
        }
        let device = Device::flex();
        let record = ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(weights))
            .map_err(|e| bad(weights_path, format!("not a burnpack file: {e}")))?;
        let net = UNet::new(info.unet, &device)
            .try_load_record(record)
            .map_err(|e| bad(weights_path, format!("not weights for {:?}: {e}", info.unet)))?;
        Segmenter::new(net, info, device, post)
    }

    /// A segmenter around an in-memory network (training validation, tests).
    pub fn new(net: UNet, info: ModelInfo, device: Device, post: PostSettings) -> Result<Segmenter, PerceptionError> {
        post.validate().map_err(PerceptionError::Frame)?;
        let n = info.input_size * info.input_size;
        let engine = Engine::Burn(Box::new(net.clone()), device);
        Ok(Segmenter {
            net,
            engine,
            info,
            post,
            input: vec![0.0; n],
            logits: vec![0.0; n],
            mask: vec![0; n],
            component: Vec::new(),
        })
    }

    /// Runs the network on `kind` from now on (the weights stay the same).
    pub fn with_engine(mut self, kind: EngineKind) -> Result<Segmenter, PerceptionError> {
        self.engine = Engine::new(kind, &self.net, self.info.input_size)?;
        Ok(self)
    }

    /// The model's description.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// The network.
    pub fn net(&self) -> &UNet {
        &self.net
    }

    /// The network's descriptor of a `width`×`height` frame ([`UNet::features`]), computed on
    /// the CPU with burn.
    pub fn features(&mut self, pixels: &[u8], width: usize, height: usize) -> Result<Vec<f32>, PerceptionError> {
        check_frame(pixels, width, height)?;
        let n = self.info.input_size;
        resample_into(pixels, width, height, n, &mut self.input);
        let device = Device::flex();
        let x = burn::tensor::Tensor::<4>::from_data(
            burn::tensor::TensorData::new(self.input.clone(), [1, 1, n, n]),
            &device,
        );
        let features = self.net.features(x).into_data().try_to_vec::<f32>();
        match features {
            Ok(v) if v.iter().all(|x| x.is_finite()) => Ok(v),
            _ => Err(PerceptionError::Frame("network features are not finite".into())),
        }
    }

    /// Aorta logits (log-odds) at the network resolution for a `width`×`height` frame
    /// (resampled bilinearly to the input size).
    pub fn logits(&mut self, pixels: &[u8], width: usize, height: usize) -> Result<&[f32], PerceptionError> {
        check_frame(pixels, width, height)?;
        let n = self.info.input_size;
        resample_into(pixels, width, height, n, &mut self.input);
        let logits = self.engine.logits(&self.input, n)?;
        if logits.len() != n * n || logits.iter().any(|v| v.is_nan()) {
            return Err(PerceptionError::Frame("network output is not a finite logit map".into()));
        }
        self.logits = logits;
        Ok(&self.logits)
    }

    /// Segments and measures one frame of spacing `mm_per_px`.
    pub fn measure(
        &mut self,
        pixels: &[u8],
        width: usize,
        height: usize,
        mm_per_px: f64,
    ) -> Result<Measurement, PerceptionError> {
        if !(mm_per_px.is_finite() && mm_per_px > 0.0 && mm_per_px < 10.0) {
            return Err(PerceptionError::Frame(format!("mm_per_px {mm_per_px} is not a spacing in (0, 10) mm")));
        }
        self.logits(pixels, width, height)?;
        let n = self.info.input_size;
        // p ≥ t ⇔ z ≥ ln(t / (1 − t)); σ is evaluated only over the detected component (65 k
        // exponentials a frame cost 8 ms here).
        let t = f64::from(self.post.threshold);
        let z_threshold = (t / (1.0 - t)).ln() as f32;
        for (m, z) in self.mask.iter_mut().zip(&self.logits) {
            *m = if *z >= z_threshold { 255 } else { 0 };
        }
        self.component.clear();
        let region = geometry::largest_component(&self.mask, n, n, 128)?;
        let boundary = geometry::boundary_points(&region, n, n);
        // Network pixels → frame pixels (square frames, so one factor).
        let scale = width as f64 / n as f64;
        let to_frame = |v: f64| (v + 0.5) * scale - 0.5;
        let area_px = region.len() as f64 * scale * scale;
        let mut m = Measurement { area_px, ..Measurement::default() };
        let Some(mec) = geometry::min_enclosing_circle(&geometry::edge_pixel_centres(&region, n, n)) else {
            return Ok(m);
        };
        let sigmoid = |z: f32| 1.0 / (1.0 + (-f64::from(z)).exp());
        let confidence = region.iter().map(|&i| sigmoid(self.logits[i])).sum::<f64>() / region.len() as f64;
        if area_px * mm_per_px * mm_per_px < self.post.min_area_mm2 || confidence < self.post.min_confidence {
            return Ok(m);
        }
        let ellipse = geometry::fit_ellipse(&boundary).ok();
        if ellipse.is_some_and(|e| e.minor < self.post.min_axis_ratio * e.major) {
            return Ok(m);
        }
        m.detected = true;
        m.confidence = confidence;
        m.center_px = [to_frame(mec.cx), to_frame(mec.cy)];
        m.center_mm = [m.center_px[0] * mm_per_px, m.center_px[1] * mm_per_px];
        let centre = [(width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0];
        m.offset_mm = [(m.center_px[0] - centre[0]) * mm_per_px, (m.center_px[1] - centre[1]) * mm_per_px];
        // A pixel covers ±½ px around its centre, so the circle through the outermost centres
        // under-reads the diameter by one pixel.
        m.mec_diameter_mm = (2.0 * mec.r + 1.0) * scale * mm_per_px;
        if let Some(e) = ellipse {
            m.ellipse_major_mm = e.major * scale * mm_per_px;
            m.minor_diameter_mm = e.minor * scale * mm_per_px;
            m.ellipse_angle_rad = e.angle_deg.to_radians();
        } else {
            m.minor_diameter_mm = m.mec_diameter_mm;
            m.ellipse_major_mm = m.mec_diameter_mm;
        }
        self.component = region;
        Ok(m)
    }

    /// Pixel indices (network resolution) of the last frame's detected component; empty when
    /// nothing was detected.
    pub fn last_component(&self) -> &[usize] {
        &self.component
    }
}

/// Refuses frames that cannot be measured.
fn check_frame(pixels: &[u8], width: usize, height: usize) -> Result<(), PerceptionError> {
    if width == 0 || height == 0 || width > 4096 || height > 4096 {
        return Err(PerceptionError::Frame(format!("size {width}×{height} outside 1..=4096 px")));
    }
    if width != height {
        return Err(PerceptionError::Frame(format!("{width}×{height} is not square (the model takes square frames)")));
    }
    if pixels.len() != width * height {
        return Err(PerceptionError::Frame(format!("{} bytes for a {width}×{height} frame", pixels.len())));
    }
    Ok(())
}

/// Bilinear resampling of a square `width`×`height` u8 frame to `n`×`n` intensities in [0, 1]
/// (pixel centres aligned; an exact halving averages 2×2 blocks).
pub fn resample_into(pixels: &[u8], width: usize, height: usize, n: usize, out: &mut [f32]) {
    if width == n && height == n {
        for (o, p) in out.iter_mut().zip(pixels) {
            *o = f32::from(*p) / 255.0;
        }
        return;
    }
    let (sx, sy) = (width as f64 / n as f64, height as f64 / n as f64);
    for row in 0..n {
        let y = ((row as f64 + 0.5) * sy - 0.5).clamp(0.0, height as f64 - 1.0);
        let (y0, fy) = (y.floor() as usize, y.fract());
        let y1 = (y0 + 1).min(height - 1);
        for col in 0..n {
            let x = ((col as f64 + 0.5) * sx - 0.5).clamp(0.0, width as f64 - 1.0);
            let (x0, fx) = (x.floor() as usize, x.fract());
            let x1 = (x0 + 1).min(width - 1);
            let v = |xx: usize, yy: usize| f64::from(pixels[yy * width + xx]);
            let top = v(x0, y0) * (1.0 - fx) + v(x1, y0) * fx;
            let bottom = v(x0, y1) * (1.0 - fx) + v(x1, y1) * fx;
            out[row * n + col] = ((top * (1.0 - fy) + bottom * fy) / 255.0) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(n: usize) -> ModelInfo {
        ModelInfo {
            schema: MODEL_SCHEMA.into(),
            arch: "test".into(),
            unet: UNetConfig { base_channels: 2, depth: 1, stem_factor: 2 },
            input_size: n,
            training: serde_json::Value::Null,
        }
    }

    #[test]
    fn bad_frames_and_settings_are_refused_by_name() {
        let device = Device::flex();
        let net = UNet::new(info(32).unet, &device);
        let mut s = Segmenter::new(net, info(32), device.clone(), PostSettings::default()).unwrap();
        let err = |r: Result<Measurement, PerceptionError>| r.unwrap_err().to_string();
        assert!(err(s.measure(&[0; 10], 32, 32, 0.5)).contains("10 bytes"));
        assert!(err(s.measure(&[0; 64 * 32], 64, 32, 0.5)).contains("not square"));
        assert!(err(s.measure(&[0; 1024], 32, 32, f64::NAN)).contains("mm_per_px"));
        assert!(err(s.measure(&[], 0, 0, 0.5)).contains("size 0×0"));
        // Frames of another size are resampled.
        assert!(s.measure(&[0; 64 * 64], 64, 64, 0.5).is_ok());
        let post = PostSettings { threshold: 1.5, ..PostSettings::default() };
        assert!(Segmenter::new(UNet::new(info(32).unet, &device), info(32), device, post).is_err());
    }

    #[test]
    fn missing_or_corrupt_model_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = Segmenter::load(dir.path(), PostSettings::default()).err().unwrap().to_string();
        assert!(e.contains("model.json"), "{e}");
        std::fs::write(dir.path().join(INFO_FILE), serde_json::to_string(&info(32)).unwrap()).unwrap();
        let e = Segmenter::load(dir.path(), PostSettings::default()).err().unwrap().to_string();
        assert!(e.contains("weights.bpk"), "{e}");
        std::fs::write(dir.path().join(WEIGHTS_FILE), b"not a burnpack").unwrap();
        let e = Segmenter::load(dir.path(), PostSettings::default()).err().unwrap().to_string();
        assert!(e.contains("weights.bpk"), "{e}");
        let mut wrong = info(32);
        wrong.input_size = 33;
        std::fs::write(dir.path().join(INFO_FILE), serde_json::to_string(&wrong).unwrap()).unwrap();
        let e = Segmenter::load(dir.path(), PostSettings::default()).err().unwrap().to_string();
        assert!(e.contains("input_size 33"), "{e}");
        // Weights of another architecture do not load.
        let device = Device::flex();
        UNet::new(UNetConfig { base_channels: 3, depth: 1, stem_factor: 2 }, &device)
            .save_file(dir.path().join(WEIGHTS_FILE))
            .unwrap();
        std::fs::write(dir.path().join(INFO_FILE), serde_json::to_string(&info(32)).unwrap()).unwrap();
        assert!(Segmenter::load(dir.path(), PostSettings::default()).is_err());
        // The right ones do.
        UNet::new(info(32).unet, &device).save_file(dir.path().join(WEIGHTS_FILE)).unwrap();
        assert!(Segmenter::load(dir.path(), PostSettings::default()).is_ok());
    }

    #[test]
    fn halving_averages_two_by_two_blocks() {
        let px: Vec<u8> = (0..16).map(|i| (i * 10) as u8).collect();
        let mut out = vec![0.0; 4];
        resample_into(&px, 4, 4, 2, &mut out);
        assert!((out[0] * 255.0 - (0.0 + 10.0 + 40.0 + 50.0) / 4.0).abs() < 1e-3, "{out:?}");
    }
}
