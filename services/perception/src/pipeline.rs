//! The per-frame work of the perception service, free of I/O: a frame in, an
//! `AortaMeasurement` out (every frame) and an `UltrasoundPreview` JPEG (at most every
//! [`PipelineSettings::preview_interval_ms`]). Time comes in as a clock argument, so the service
//! and tests run the same code.

use aorta_proto::v1;

use crate::error::PerceptionError;
use crate::overlay;
use crate::segment::{Measurement, Segmenter};

/// Settings of the pipeline.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSettings {
    /// Minimum time between previews, ms (100 = 10 Hz).
    pub preview_interval_ms: f64,
    /// JPEG quality of previews, 1–100.
    pub preview_quality: u8,
}

impl Default for PipelineSettings {
    fn default() -> Self {
        Self { preview_interval_ms: 100.0, preview_quality: 80 }
    }
}

impl PipelineSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.preview_interval_ms.is_finite() && (10.0..=60_000.0).contains(&self.preview_interval_ms)) {
            return Err(format!("preview_interval_ms = {} must be in [10, 60000]", self.preview_interval_ms));
        }
        if !(1..=100).contains(&self.preview_quality) {
            return Err(format!("preview_quality = {} must be in [1, 100]", self.preview_quality));
        }
        Ok(())
    }
}

/// A frame to process (the fields of `UltrasoundFrame` the pipeline uses).
#[derive(Clone, Copy, Debug)]
pub struct FrameIn<'a> {
    /// Acquisition stamp, ns.
    pub stamp_ns: u64,
    /// Frame sequence number.
    pub seq: u64,
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Pixel spacing, mm.
    pub mm_per_px: f64,
    /// The scanner settings the frame was acquired with (`UltrasoundFrame.settings_seq`), passed
    /// on in the measurement so the planner knows which depth it was measured at.
    pub settings_seq: u64,
    /// Grey pixels, row-major.
    pub pixels: &'a [u8],
}

/// What one frame produced.
#[derive(Clone, Debug)]
pub struct Output {
    /// The measurement (published for every processed frame).
    pub measurement: v1::AortaMeasurement,
    /// A preview is due: render it with [`Pipeline::preview`] after publishing the measurement
    /// (the JPEG takes a few ms that the measurement should not wait for).
    pub preview_due: bool,
}

/// Counters of the pipeline.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PipelineCounters {
    /// Frames measured.
    pub processed: u64,
    /// Frames with an aorta detected.
    pub detected: u64,
    /// Frames refused (size, spacing, network output).
    pub rejected: u64,
    /// Previews produced.
    pub previews: u64,
}

/// Segmenter + preview timing + sequence numbers.
pub struct Pipeline {
    segmenter: Segmenter,
    settings: PipelineSettings,
    next_preview_ns: Option<u64>,
    seq: u64,
    counters: PipelineCounters,
    last: Option<(Measurement, Option<v1::Header>)>,
}

impl Pipeline {
    /// A pipeline around a loaded segmenter.
    pub fn new(segmenter: Segmenter, settings: PipelineSettings) -> Result<Pipeline, PerceptionError> {
        settings.validate().map_err(PerceptionError::Frame)?;
        Ok(Pipeline {
            segmenter,
            settings,
            next_preview_ns: None,
            seq: 0,
            counters: PipelineCounters::default(),
            last: None,
        })
    }

    /// The counters so far.
    pub fn counters(&self) -> PipelineCounters {
        self.counters
    }

    /// Measures `frame`; `clock()` gives the current time in ns (the latency is clock after
    /// measuring minus the frame's stamp; previews are timed by it too).
    pub fn process(&mut self, frame: &FrameIn, clock: &mut dyn FnMut() -> u64) -> Result<Output, PerceptionError> {
        let m = match self.segmenter.measure(frame.pixels, frame.width, frame.height, frame.mm_per_px) {
            Ok(m) => m,
            Err(e) => {
                self.counters.rejected += 1;
                return Err(e);
            }
        };
        let done_ns = clock();
        self.seq += 1;
        self.counters.processed += 1;
        self.counters.detected += u64::from(m.detected);
        let header = v1::Header { stamp_ns: frame.stamp_ns, seq: self.seq, frame_id: "image".into() };
        let point = |p: [f64; 2]| Some(v1::Point2 { x: p[0], y: p[1] });
        let latency_ms = done_ns.saturating_sub(frame.stamp_ns) as f64 / 1e6;
        let measurement = v1::AortaMeasurement {
            header: Some(header),
            frame_seq: frame.seq,
            detected: m.detected,
            center_px: point(m.center_px),
            center_mm: point(m.center_mm),
            offset_mm: point(m.offset_mm),
            mec_diameter_mm: m.mec_diameter_mm,
            ellipse_major_mm: m.ellipse_major_mm,
            minor_diameter_mm: m.minor_diameter_mm.min(m.ellipse_major_mm),
            ellipse_angle_rad: m.ellipse_angle_rad,
            confidence: m.confidence.clamp(0.0, 1.0),
            latency_ms: latency_ms.min(60_000.0),
            settings_seq: frame.settings_seq,
        };
        // Previews on a fixed grid of the interval, with a tenth of it as slack: frames at 30 Hz
        // land just before or after each 100 ms mark, and without slack every fourth frame
        // (7.5 Hz) would be the first one past it.
        let interval_ns = (self.settings.preview_interval_ms * 1e6) as u64;
        let preview_due = self.next_preview_ns.is_none_or(|t| done_ns + interval_ns / 10 >= t);
        if preview_due {
            // Fell behind (no frames for a while): restart the grid from now.
            let next = match self.next_preview_ns {
                Some(t) if done_ns <= t + interval_ns => t + interval_ns,
                _ => done_ns + interval_ns,
            };
            self.next_preview_ns = Some(next);
        }
        self.last = Some((m, measurement.header.clone()));
        Ok(Output { measurement, preview_due })
    }

    /// The preview of `frame` (the one last given to [`Pipeline::process`]) with its overlay.
    pub fn preview(&mut self, frame: &FrameIn) -> Result<v1::UltrasoundPreview, PerceptionError> {
        let (m, header) = self.last.clone().ok_or_else(|| PerceptionError::Frame("no frame measured yet".into()))?;
        let picture = overlay::preview(frame.pixels, frame.width, frame.height, frame.mm_per_px, &m);
        let jpeg = picture.jpeg(self.settings.preview_quality).map_err(PerceptionError::Frame)?;
        self.counters.previews += 1;
        Ok(v1::UltrasoundPreview {
            header,
            frame_seq: frame.seq,
            width: frame.width as u32,
            height: frame.height as u32,
            jpeg,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::PostSettings;
    use aorta_proto::Validate;

    #[test]
    fn every_frame_gets_a_valid_measurement_and_previews_come_at_the_set_rate() {
        let seg = Segmenter::builtin(PostSettings::default()).unwrap();
        let mut p = Pipeline::new(seg, PipelineSettings::default()).unwrap();
        let pixels = vec![90u8; 256 * 256];
        let mut now = 1_000_000_000u64;
        let mut previews = 0;
        for k in 0..30u64 {
            // 30 frames/s, processed 5 ms after acquisition.
            let stamp = 1_000_000_000 + k * 33_333_333;
            now = now.max(stamp + 5_000_000);
            let f = FrameIn {
                stamp_ns: stamp,
                seq: k,
                width: 256,
                height: 256,
                mm_per_px: 0.6,
                settings_seq: 3,
                pixels: &pixels,
            };
            let out = p.process(&f, &mut || now).unwrap();
            out.measurement.validate().unwrap();
            assert_eq!(out.measurement.frame_seq, k);
            assert_eq!(out.measurement.settings_seq, 3, "the frame's settings acknowledgement is passed on");
            assert!((out.measurement.latency_ms - 5.0).abs() < 1e-9);
            if out.preview_due {
                p.preview(&f).unwrap().validate().unwrap();
                previews += 1;
            }
        }
        // One second of frames at a 100 ms interval: 10 previews.
        assert_eq!(previews, 10);
        let bad = FrameIn {
            stamp_ns: now,
            seq: 99,
            width: 256,
            height: 255,
            mm_per_px: 0.6,
            settings_seq: 0,
            pixels: &pixels,
        };
        assert!(p.process(&bad, &mut || now).is_err());
        let c = p.counters();
        assert_eq!((c.processed, c.rejected, c.previews), (30, 1, 10));
        assert!(PipelineSettings { preview_quality: 0, ..Default::default() }.validate().is_err());
    }
}
