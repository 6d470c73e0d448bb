//! Scanner control (DESIGN §10, `us/settings`): the operator's knobs — imaging depth, gain, transmit
//! focal depth and centre frequency — commanded over the wire and acknowledged in every frame.
//!
//! A request is applied whole or not at all. Every value must lie in the simulator's own ranges
//! ([`ScannerSettings::validate`]) and the focus inside the image (a focal depth below the imaging
//! depth is no focus at all); a refusal names the field and its range, is counted, and shows in
//! the next frames (`refused_settings_seq`, `settings_refusal`), and the frames keep the settings
//! they had. An accepted request shows as `settings_seq` in the first frame acquired with it, so
//! the requester knows from which frame on the image geometry is the one it asked for.
//!
//! The robot's sim driver, `aorta sim scanner` and the in-process simulation
//! (`aorta simulate-exam`) all image through this type, so a simulated exam sees the settings the
//! live cell would. Pure: no clock, no I/O.

use aorta_proto::v1;

use crate::error::SimError;
use crate::probe::ScannerSettings;
use crate::render::{Frame, Simulator};

/// Simulators kept for settings used before (a depth the planner returns to, the next exam's
/// default): building one sets up the scan-conversion tables, a few milliseconds at 512².
const CACHED_SIMULATORS: usize = 4;

/// Counts of handled `us/settings` requests, since start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ControlCounters {
    /// Requests applied (including those that changed nothing).
    pub applied: u64,
    /// Requests refused (a value out of the scanner's range).
    pub refused: u64,
    /// Simulators built for new settings (cache misses).
    pub rebuilds: u64,
}

/// The newest refused request.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Refusal {
    /// Its `seq`.
    pub seq: u64,
    /// Why, naming the field and its allowed range.
    pub reason: String,
}

/// The scanner's current settings, the simulator for them, and the acknowledgement state.
pub struct ScannerControl {
    sim: Simulator,
    /// Simulators of settings used before, newest last.
    cache: Vec<Simulator>,
    threads: usize,
    applied_seq: u64,
    refusal: Option<Refusal>,
    counters: ControlCounters,
}

impl ScannerControl {
    /// A scanner with its configured `settings` (validated), rendering with `threads` workers.
    pub fn new(settings: ScannerSettings, threads: usize) -> Result<ScannerControl, SimError> {
        let threads = threads.max(1);
        let sim = Simulator::new(settings)?.with_threads(threads);
        Ok(ScannerControl {
            sim,
            cache: Vec::new(),
            threads,
            applied_seq: 0,
            refusal: None,
            counters: ControlCounters::default(),
        })
    }

    /// The settings frames are acquired with now.
    pub fn settings(&self) -> &ScannerSettings {
        self.sim.settings()
    }

    /// The simulator for the current settings.
    pub fn simulator(&self) -> &Simulator {
        &self.sim
    }

    /// The simulator for the current settings, to render with.
    pub fn simulator_mut(&mut self) -> &mut Simulator {
        &mut self.sim
    }

    /// `seq` of the request the current settings came from (0: the configured ones).
    pub fn applied_seq(&self) -> u64 {
        self.applied_seq
    }

    /// The newest refused request.
    pub fn refusal(&self) -> Option<&Refusal> {
        self.refusal.as_ref()
    }

    /// What was handled so far.
    pub fn counters(&self) -> ControlCounters {
        self.counters
    }

    /// The settings `request` asks for, on top of the current ones, or why they are refused.
    pub fn requested(&self, request: &v1::ScannerSettings) -> Result<ScannerSettings, SimError> {
        let next = ScannerSettings {
            depth_mm: request.depth_mm,
            gain_db: request.gain_db,
            focal_depth_mm: request.focal_depth_mm,
            frequency_mhz: request.frequency_mhz,
            ..self.sim.settings().clone()
        };
        next.validate()?;
        if next.focal_depth_mm > next.depth_mm {
            return Err(SimError::Settings {
                field: "focal_depth_mm",
                reason: format!(
                    "{} is below the imaging depth: use at most depth_mm = {}",
                    next.focal_depth_mm, next.depth_mm
                ),
            });
        }
        Ok(next)
    }

    /// Applies `request` or refuses it, keeping the current settings: the wire message's own
    /// checks ([`aorta_proto::Validate`], as every subscriber decodes it), then the scanner's
    /// ranges. The simulator is rebuilt only when the settings change and none built before fits.
    pub fn apply(&mut self, request: &v1::ScannerSettings) -> Result<(), SimError> {
        let checked = aorta_proto::Validate::validate(request)
            .map_err(|e| SimError::Settings { field: "us/settings", reason: e.to_string() })
            .and_then(|()| self.requested(request));
        let next = match checked {
            Ok(next) => next,
            Err(e) => {
                self.counters.refused += 1;
                self.refusal = Some(Refusal { seq: request.seq, reason: e.to_string() });
                return Err(e);
            }
        };
        if next != *self.sim.settings() {
            let sim = match self.cache.iter().position(|s| *s.settings() == next) {
                Some(i) => self.cache.remove(i),
                None => {
                    self.counters.rebuilds += 1;
                    Simulator::new(next)?.with_threads(self.threads)
                }
            };
            let previous = std::mem::replace(&mut self.sim, sim);
            self.cache.push(previous);
            if self.cache.len() > CACHED_SIMULATORS {
                self.cache.remove(0);
            }
        }
        self.applied_seq = request.seq;
        self.counters.applied += 1;
        Ok(())
    }

    /// [`ScannerControl::apply`] for a service: an applied request is logged with what it set, a
    /// refusal as a warning naming the field, its range and the count so far. True when applied.
    pub fn apply_logged(&mut self, request: &v1::ScannerSettings) -> bool {
        match self.apply(request) {
            Ok(()) => {
                let s = self.sim.settings();
                tracing::info!(
                    seq = request.seq,
                    source = %request.source,
                    depth_mm = s.depth_mm,
                    gain_db = s.gain_db,
                    focal_depth_mm = s.focal_depth_mm,
                    frequency_mhz = s.frequency_mhz,
                    "scanner settings applied"
                );
                true
            }
            Err(e) => {
                tracing::warn!(
                    seq = request.seq,
                    source = %request.source,
                    refused = self.counters.refused,
                    "scanner settings refused, keeping the current ones: {e}"
                );
                false
            }
        }
    }

    /// The wire frame of `frame` (rendered with [`ScannerControl::simulator_mut`]), carrying the
    /// settings it was acquired with and the acknowledgement.
    pub fn frame_message(&self, frame: Frame, header: v1::Header, probe_pose: Option<v1::Pose>) -> v1::UltrasoundFrame {
        let mut m = crate::wire::frame_message(frame, self.sim.settings(), header, probe_pose);
        m.settings_seq = self.applied_seq;
        if let Some(r) = &self.refusal {
            m.refused_settings_seq = r.seq;
            m.settings_refusal = r.reason.chars().take(aorta_proto::validate::MAX_STRING_BYTES / 4).collect();
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::probe::ProbePose;
    use crate::{EXAMPLE_PATIENT, Patient};

    fn small() -> ScannerSettings {
        ScannerSettings { width_px: 128, height_px: 128, lines: 64, ..ScannerSettings::default() }
    }

    fn request(seq: u64, depth_mm: f64, focal_depth_mm: f64) -> v1::ScannerSettings {
        v1::ScannerSettings {
            header: Some(v1::Header::default()),
            seq,
            depth_mm,
            gain_db: 3.0,
            focal_depth_mm,
            frequency_mhz: 3.5,
            source: "test".into(),
        }
    }

    fn frame(c: &mut ScannerControl, seq: u64) -> v1::UltrasoundFrame {
        let patient = Patient::from_json(EXAMPLE_PATIENT).unwrap();
        let pose = ProbePose::parse("0,20,5,0,0,0").unwrap();
        let f = c.simulator_mut().render_patient(&patient, &pose, 5.0, 0.0, &crate::TissueState::default());
        let header = v1::Header { stamp_ns: 1, seq, frame_id: "probe".into() };
        c.frame_message(f, header, aorta_proto::samples::pose(0.5, 0.0, 0.3))
    }

    #[test]
    fn an_accepted_request_changes_the_next_frames_and_is_acknowledged() {
        let mut c = ScannerControl::new(small(), 1).unwrap();
        let before = frame(&mut c, 1);
        assert_eq!((before.depth_mm, before.settings_seq, before.focal_depth_mm), (160.0, 0, 80.0));
        c.apply(&request(7, 100.0, 60.0)).unwrap();
        let after = frame(&mut c, 2);
        assert_eq!(after.settings_seq, 7, "the ack names the request");
        assert_eq!((after.depth_mm, after.gain_db, after.focal_depth_mm), (100.0, 3.0, 60.0));
        assert!(after.mm_per_px < before.mm_per_px, "a shallower image has finer pixels");
        assert!(aorta_proto::Validate::validate(&after).is_ok());
        // The same settings again: acknowledged, nothing rebuilt; back to a previous depth: cached.
        c.apply(&request(8, 100.0, 60.0)).unwrap();
        assert_eq!(c.counters().rebuilds, 1);
        let mut back = request(9, 160.0, 80.0);
        back.gain_db = 0.0;
        c.apply(&back).unwrap();
        assert_eq!(c.counters(), ControlCounters { applied: 3, refused: 0, rebuilds: 1 });
        assert_eq!(frame(&mut c, 3).settings_seq, 9);
    }

    #[test]
    fn a_refused_value_is_named_counted_and_not_applied() {
        let mut c = ScannerControl::new(small(), 1).unwrap();
        c.apply(&request(1, 120.0, 70.0)).unwrap();
        let e = c.apply(&request(2, 500.0, 70.0)).unwrap_err().to_string();
        assert!(e.contains("depth_mm") && e.contains("500"), "{e}");
        let f = frame(&mut c, 1);
        assert_eq!((f.depth_mm, f.settings_seq), (120.0, 1), "the refused depth is not applied");
        assert_eq!(f.refused_settings_seq, 2);
        assert!(f.settings_refusal.contains("depth_mm"), "{}", f.settings_refusal);
        let e = c.apply(&request(3, 100.0, 150.0)).unwrap_err().to_string();
        assert!(e.starts_with("focal_depth_mm") && e.contains("depth_mm = 100"), "{e}");
        let mut hot = request(4, 100.0, 50.0);
        hot.frequency_mhz = 15.0;
        assert!(c.apply(&hot).unwrap_err().to_string().starts_with("frequency_mhz"));
        let mut unnumbered = request(0, 100.0, 50.0);
        unnumbered.seq = 0;
        let e = c.apply(&unnumbered).unwrap_err().to_string();
        assert!(e.contains("ScannerSettings.seq"), "the wire checks apply too: {e}");
        assert_eq!(c.counters().refused, 4);
        assert_eq!((c.settings().depth_mm, c.applied_seq()), (120.0, 1));
        assert_eq!(c.refusal().map(|r| r.seq), Some(0));
    }
}
