//! The simulated patient and ultrasound machine for a robot this crate does not simulate
//! (`aorta sim scanner`): a vendor controller on the C shim, or the UDP driver's external arm.
//!
//! The scanner follows the probe pose that robot publishes on `robot/state`, computes the tissue
//! indentation and indenting force there from the patient model ([`PatientWorld`]), and renders
//! `us/frame` with the same simulator the sim driver uses — what the ultrasound machine and the
//! patient on the table are for a real arm. States older than `max_state_age_s` give no frames
//! (the scanner does not image a probe it has lost track of).
//!
//! This module is the pure part: the settings and the state → frame step, with the time passed
//! in; [`crate::service`] runs it on zenoh.

use std::path::PathBuf;

use aorta_proto::v1;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::control::ScannerControl;
use crate::patient::Patient;
use crate::probe::ScannerSettings;
use crate::tissue::TissueState;
use crate::world::PatientWorld;

/// Settings of `aorta sim scanner` (`[service]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScannerServiceSettings {
    /// `aorta.patient.v2` file (or v1, upgraded on load); empty: the built-in example patient P017.
    pub patient: String,
    /// The navel in the robot base frame, m (patient head towards +x, supine).
    pub navel_m: [f64; 3],
    /// `us/frame` rate, Hz.
    pub frame_rate_hz: f64,
    /// A robot state older than this gives no frame, s.
    pub max_state_age_s: f64,
    /// Simulator threads.
    pub scanner_threads: usize,
    /// The simulated scanner's configured settings (`us/settings` requests change depth, gain,
    /// focal depth and frequency while it runs).
    pub scanner: ScannerSettings,
}

impl Default for ScannerServiceSettings {
    fn default() -> Self {
        Self {
            patient: String::new(),
            navel_m: [0.55, 0.0, 0.25],
            frame_rate_hz: 30.0,
            max_state_age_s: 0.1,
            scanner_threads: 1,
            scanner: ScannerSettings::default(),
        }
    }
}

impl ScannerServiceSettings {
    /// Checks every value, naming the first bad one.
    pub fn check(&self) -> Result<(), String> {
        if !self.navel_m.iter().all(|v| v.is_finite()) {
            return Err(format!("service.navel_m = {:?}: must be finite", self.navel_m));
        }
        if !(self.frame_rate_hz > 0.0 && self.frame_rate_hz <= 60.0) {
            return Err(format!("service.frame_rate_hz = {}: use (0, 60]", self.frame_rate_hz));
        }
        if !(self.max_state_age_s > 0.0 && self.max_state_age_s <= 1.0) {
            return Err(format!("service.max_state_age_s = {}: use (0, 1]", self.max_state_age_s));
        }
        if !(1..=16).contains(&self.scanner_threads) {
            return Err(format!("service.scanner_threads = {}: use 1 to 16", self.scanner_threads));
        }
        self.scanner.validate().map_err(|e| format!("service.scanner: {e}"))
    }

    /// The configured patient (the file, or the built-in example) on the table.
    pub(crate) fn world(&self) -> Result<PatientWorld, String> {
        let patient = if self.patient.is_empty() {
            Patient::from_json(crate::patient::EXAMPLE_PATIENT).map_err(|e| format!("built-in patient: {e}"))?
        } else {
            Patient::load(&PathBuf::from(&self.patient)).map_err(|e| format!("service.patient: {e}"))?
        };
        Ok(PatientWorld::new(patient, Vector3::from(self.navel_m)))
    }
}

/// Renders the frame for the robot `state` at time `now_ns` with the scanner's current settings
/// (acknowledged in the frame), or `None` when the state is older than `max_age_s`; `tissue`
/// carries the bowel's graded compression from frame to frame.
pub fn image(
    scanner: &mut ScannerControl,
    world: &PatientWorld,
    tissue: &mut TissueState,
    state: &v1::RobotState,
    now_ns: u64,
    max_age_s: f64,
    seq: u64,
) -> Option<v1::UltrasoundFrame> {
    let stamp = state.header.as_ref().map_or(0, |h| h.stamp_ns);
    if now_ns.saturating_sub(stamp) as f64 * 1e-9 > max_age_s {
        return None;
    }
    let tcp = aorta_proto::geometry::pose(&state.ee_pose);
    let t_s = now_ns as f64 * 1e-9;
    let probe = world.sim_probe_pose(&tcp, t_s);
    let force = world.indenting_force_n(&tcp, t_s);
    *tissue = tissue.advanced(&world.patient, force, t_s);
    let frame = scanner.simulator_mut().render_patient(&world.patient, &probe, force, t_s, tissue);
    let header = v1::Header { stamp_ns: now_ns, seq, frame_id: "probe".into() };
    Some(scanner.frame_message(frame, header, state.ee_pose))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state_at(pose: &nalgebra::Isometry3<f64>, stamp_ns: u64) -> v1::RobotState {
        v1::RobotState {
            header: Some(v1::Header { stamp_ns, seq: 1, frame_id: "base".into() }),
            ee_pose: aorta_proto::geometry::to_pose(pose),
            ..Default::default()
        }
    }

    #[test]
    fn images_the_reported_pose_and_not_a_stale_one() {
        let s = ScannerServiceSettings::default();
        s.check().expect("defaults are valid");
        let world = s.world().expect("world");
        let mut sim = ScannerControl::new(s.scanner.clone(), 1).expect("simulator");
        let now = 1_800_000_000_000_000_000;
        // 10 mm into the abdomen over the navel: the aorta is in the image.
        let pressed = world.probe_pose_above(0.0, 20.0, 10.0);
        let f = image(&mut sim, &world, &mut TissueState::default(), &state_at(&pressed, now), now, 0.1, 7)
            .expect("a frame");
        assert_eq!((f.width, f.height), (512, 512));
        assert_eq!(f.pixels.len(), 512 * 512);
        assert_eq!(f.header.as_ref().map(|h| h.seq), Some(7));
        assert_eq!(f.probe_pose, aorta_proto::geometry::to_pose(&pressed));
        assert!(aorta_proto::Validate::validate(&f).is_ok(), "a valid wire frame");
        let mean =
            |f: &v1::UltrasoundFrame| f.pixels.iter().map(|p| f64::from(*p)).sum::<f64>() / f.pixels.len() as f64;
        // In the air above the skin the probe sees nothing.
        let lifted = world.probe_pose_above(0.0, 20.0, -30.0);
        let air = image(&mut sim, &world, &mut TissueState::default(), &state_at(&lifted, now), now, 0.1, 8)
            .expect("a frame");
        assert!(mean(&f) > 5.0 * mean(&air).max(0.2), "tissue {} vs air {}", mean(&f), mean(&air));
        // A state older than max_state_age_s: no frame.
        assert!(
            image(&mut sim, &world, &mut TissueState::default(), &state_at(&pressed, now - 200_000_000), now, 0.1, 9)
                .is_none()
        );
        // A shallower image requested: the next frame is acquired with it and says so.
        let request = v1::ScannerSettings {
            header: Some(v1::Header::default()),
            seq: 3,
            depth_mm: 110.0,
            gain_db: 0.0,
            focal_depth_mm: 70.0,
            frequency_mhz: 3.5,
            source: "test".into(),
        };
        sim.apply(&request).expect("in range");
        let f = image(&mut sim, &world, &mut TissueState::default(), &state_at(&pressed, now), now, 0.1, 10)
            .expect("a frame");
        assert_eq!((f.depth_mm, f.focal_depth_mm, f.settings_seq), (110.0, 70.0, 3));
    }

    #[test]
    fn bad_settings_are_named() {
        let bad = |f: fn(&mut ScannerServiceSettings)| {
            let mut s = ScannerServiceSettings::default();
            f(&mut s);
            s.check().expect_err("refused")
        };
        assert!(bad(|s| s.frame_rate_hz = 0.0).contains("frame_rate_hz"));
        assert!(bad(|s| s.navel_m[2] = f64::NAN).contains("navel_m"));
        assert!(bad(|s| s.max_state_age_s = 5.0).contains("max_state_age_s"));
        assert!(bad(|s| s.scanner_threads = 0).contains("scanner_threads"));
    }
}
