//! Conversions between the wire messages (`aorta.v1`, already validated by the decoder) and the
//! planner's types. Stamps are nanoseconds since the Unix epoch on the wire and seconds in the
//! exam; every function takes its stamp as an argument.

use aorta_proto::defaults::{SCAN_DAMPING_RATIO, SCAN_ROTATIONAL_STIFFNESS_NM_PER_RAD, SCAN_STIFFNESS_N_PER_M};
use aorta_proto::geometry::{norm, pose, to_pose};
use aorta_proto::v1;

use crate::classify::Classification;
use crate::exam::{
    AortaSample, Exam, ExamResult, MeasurementQuality, Outcome, Phase, RobotSample, SweepEnd, SweepEndStatus,
};
use crate::imaging::ScannerRequest;
use crate::reference::{PERIOD_S, ReferenceSample};
use crate::runner::{ImpedanceCommand, Measured, RobotInput, RobotMode, StartOptions};
use crate::store::ExamRecord;

/// Nanoseconds since the epoch → seconds.
pub fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// A header stamped `stamp_ns`.
pub fn header(seq: u64, frame: &str, stamp_ns: u64) -> Option<v1::Header> {
    Some(v1::Header { stamp_ns, seq, frame_id: frame.into() })
}

/// `robot/state` as the exam loop reads it. The pose twists move is the equilibrium, else (a
/// driver that does not report one) the TCP.
pub fn robot_input(state: &v1::RobotState) -> RobotInput {
    let h = state.header.clone().unwrap_or_default();
    let twist = state.ee_twist.as_ref();
    let mode = if state.mode == v1::RobotMode::Estop as i32 {
        RobotMode::EStop
    } else if state.mode == v1::RobotMode::Hold as i32 {
        RobotMode::Hold
    } else {
        RobotMode::Moving
    };
    let equilibrium = if state.equilibrium_pose.is_some() { &state.equilibrium_pose } else { &state.ee_pose };
    RobotInput {
        seq: h.seq,
        sample: RobotSample {
            t_s: secs(h.stamp_ns),
            pose: pose(&state.ee_pose),
            speed_m_s: norm(twist.and_then(|t| t.linear.as_ref())),
            angular_speed_rad_s: norm(twist.and_then(|t| t.angular.as_ref())),
            contact_force_n: norm(state.contact_wrench.as_ref().and_then(|w| w.force.as_ref())),
        },
        mode,
        fault_codes: state.faults.iter().map(|f| f.code.clone()).collect(),
        equilibrium: pose(equilibrium),
    }
}

/// `perception/aorta` as the exam reads it.
pub fn aorta_sample(m: &v1::AortaMeasurement) -> AortaSample {
    let offset = m.offset_mm.as_ref().map_or([0.0; 2], |p| [p.x, p.y]);
    AortaSample {
        t_s: secs(m.header.as_ref().map_or(0, |h| h.stamp_ns)),
        detected: m.detected,
        offset_mm: offset,
        mec_diameter_mm: m.mec_diameter_mm,
        minor_diameter_mm: m.minor_diameter_mm,
        major_diameter_mm: m.ellipse_major_mm,
        confidence: m.confidence,
    }
}

/// `perception/aorta` as the exam loop reads it: the sample, and the frame's scanner settings
/// and aorta depth for the imaging policy.
pub fn measured(m: &v1::AortaMeasurement) -> Measured {
    let depth = m.center_mm.as_ref().filter(|_| m.detected).map_or(0.0, |c| c.y);
    Measured { sample: aorta_sample(m), settings_seq: m.settings_seq, aorta_depth_mm: depth }
}

/// `us/settings` for a request of the imaging policy.
pub fn scanner_settings(r: &ScannerRequest, stamp_ns: u64) -> v1::ScannerSettings {
    v1::ScannerSettings {
        header: header(r.seq, "probe", stamp_ns),
        seq: r.seq,
        depth_mm: r.depth_mm,
        gain_db: r.gain_db,
        focal_depth_mm: r.focal_depth_mm,
        frequency_mhz: r.frequency_mhz,
        source: "planner".into(),
    }
}

/// The options of `exam/command` start.
pub fn start_options(o: Option<&v1::ExamOptions>) -> StartOptions {
    o.map_or_else(StartOptions::default, |o| StartOptions {
        sweep: o.sweep,
        sweep_length_mm: o.sweep_length_mm,
        sweep_step_mm: o.sweep_step_mm,
    })
}

/// The wire state of a phase.
fn exam_state(phase: Phase) -> v1::ExamState {
    match phase {
        Phase::Searching => v1::ExamState::Searching,
        Phase::Refining => v1::ExamState::Refining,
        Phase::Measuring => v1::ExamState::Measuring,
        Phase::Sweeping => v1::ExamState::Sweeping,
        Phase::Paused => v1::ExamState::Paused,
        Phase::Done => v1::ExamState::Done,
        Phase::Aborted => v1::ExamState::Aborted,
        Phase::NotFound => v1::ExamState::Failed,
    }
}

fn classification(c: Option<Classification>) -> v1::AortaClassification {
    match c {
        None => v1::AortaClassification::Unspecified,
        Some(Classification::Normal) => v1::AortaClassification::Normal,
        Some(Classification::Ectatic) => v1::AortaClassification::Ectatic,
        Some(Classification::AneurysmSmall) => v1::AortaClassification::AneurysmSmall,
        Some(Classification::AneurysmMedium) => v1::AortaClassification::AneurysmMedium,
        Some(Classification::AneurysmLarge) => v1::AortaClassification::AneurysmLarge,
    }
}

/// A sweep end on the wire.
fn sweep_end(e: Option<&SweepEnd>) -> Option<v1::SweepEnd> {
    e.map(|e| v1::SweepEnd {
        status: match e.status {
            SweepEndStatus::Found => v1::SweepEndStatus::Found,
            SweepEndStatus::LimitReached => v1::SweepEndStatus::LimitReached,
            SweepEndStatus::DetectionLost => v1::SweepEndStatus::DetectionLost,
        } as i32,
        position_mm: e.offset_mm,
        reason: e.reason.clone(),
    })
}

/// How a diameter was measured, as on the wire.
fn measurement_quality(q: &MeasurementQuality) -> v1::MeasurementQuality {
    v1::MeasurementQuality {
        frames_used: q.frames_used as u32,
        frames_rejected: q.rejected.total() as u32,
        rejected_not_detected: q.rejected.not_detected as u32,
        rejected_low_confidence: q.rejected.low_confidence as u32,
        rejected_size_jump: q.rejected.size_jump as u32,
        rejected_shape_jump: q.rejected.shape_jump as u32,
        rejected_position_jump: q.rejected.position_jump as u32,
        minor_diameter_iqr_mm: q.minor_diameter_iqr_mm,
        window_s: q.window_s,
        consistent: q.consistent,
    }
}

/// The `exam/report` message of a finished exam.
pub fn report(id: &str, pseudonym: &str, r: &ExamResult, started_ns: u64, finished_ns: u64) -> v1::ExamReport {
    let outcome = match r.outcome {
        Outcome::Measured => v1::ExamOutcome::Measured,
        Outcome::NotFound => v1::ExamOutcome::NotFound,
        Outcome::NotConsistent => v1::ExamOutcome::Failed,
        Outcome::Aborted => v1::ExamOutcome::Aborted,
    };
    v1::ExamReport {
        header: header(1, "base", finished_ns),
        exam_id: id.into(),
        patient_pseudonym: pseudonym.into(),
        outcome: outcome as i32,
        reason: r.failure.clone().unwrap_or_default(),
        mec_diameter_mm: r.mec_diameter_mm.unwrap_or(0.0),
        minor_diameter_mm: r.minor_diameter_mm.unwrap_or(0.0),
        classification: classification(r.classification) as i32,
        recommendation: r.classification.map(|c| c.recommendation().to_owned()).unwrap_or_default(),
        final_pose: r.measurement_pose.as_ref().and_then(to_pose),
        max_force_n: r.max_force_n,
        iterations: (r.level1_iterations + r.level2_iterations) as u32,
        started_ns,
        finished_ns: finished_ns.max(started_ns),
        sweep: r
            .sweep
            .iter()
            .map(|s| v1::SweepSample {
                position_mm: s.offset_mm,
                mec_diameter_mm: s.mec_diameter_mm,
                minor_diameter_mm: s.minor_diameter_mm,
            })
            .collect(),
        max_diameter_mm: r.max_diameter_mm.unwrap_or(0.0),
        max_diameter_position_mm: r.max_diameter_offset_mm.unwrap_or(0.0),
        measurement: r.measurement_quality.as_ref().map(measurement_quality),
        max_diameter_measurement: r.max_diameter_quality.as_ref().map(measurement_quality),
        sweep_caudal_end: sweep_end(r.sweep_caudal_end.as_ref()),
        sweep_cranial_end: sweep_end(r.sweep_cranial_end.as_ref()),
        max_diameter_above_bifurcation_mm: r.max_diameter_above_bifurcation_mm.unwrap_or(0.0),
    }
}

/// The `exam/report` of an exam a planner that died left running (found at the next start), so
/// that whoever watches reports learns how it ended.
pub fn interrupted_report(e: &ExamRecord, stamp_ns: u64) -> v1::ExamReport {
    let started_ns = u64::try_from(e.started_ns).unwrap_or(0);
    v1::ExamReport {
        header: header(1, "base", stamp_ns),
        exam_id: e.id.clone(),
        patient_pseudonym: e.pseudonym.clone(),
        outcome: v1::ExamOutcome::Aborted as i32,
        reason: "interrupted: the planner stopped during the exam (found running at its restart)".into(),
        started_ns,
        finished_ns: e.finished_ns.and_then(|t| u64::try_from(t).ok()).unwrap_or(started_ns).max(started_ns),
        ..Default::default()
    }
}

/// `robot/cmd/impedance` for a command of the exam loop, with the scanning impedance.
pub fn impedance_target(c: &ImpedanceCommand, stamp_ns: u64) -> v1::ImpedanceTarget {
    let [kx, ky, kz] = SCAN_STIFFNESS_N_PER_M;
    let kr = SCAN_ROTATIONAL_STIFFNESS_NM_PER_RAD;
    v1::ImpedanceTarget {
        header: header(c.seq, "base", stamp_ns),
        equilibrium_pose: to_pose(&c.pose),
        translational_stiffness_n_per_m: Some(v1::Vector3 { x: kx, y: ky, z: kz }),
        rotational_stiffness_nm_per_rad: Some(v1::Vector3 { x: kr, y: kr, z: kr }),
        damping_ratio: SCAN_DAMPING_RATIO,
        force_cap_n: c.force_cap_n,
    }
}

/// `planner/reference`: the samples of [`crate::reference::straight_line`], sample 0 at `stamp_ns`.
pub fn reference(samples: &[ReferenceSample], stamp_ns: u64, seq: u64) -> v1::ReferenceTrajectory {
    let v3 = |v: &nalgebra::Vector3<f64>| Some(v1::Vector3 { x: v.x, y: v.y, z: v.z });
    v1::ReferenceTrajectory {
        header: header(seq, "base", stamp_ns),
        sample_period_s: PERIOD_S,
        samples: samples
            .iter()
            .map(|s| v1::TrajectorySample {
                pose: to_pose(&s.pose),
                twist: Some(v1::Twist { linear: v3(&s.linear), angular: v3(&s.angular) }),
            })
            .collect(),
    }
}

/// `planner/status` of the running exam (`exam = None`: idle).
pub fn status(running: Option<(&str, &Exam)>, message: String, seq: u64, stamp_ns: u64) -> v1::ExamStatus {
    let Some((id, exam)) = running else {
        return v1::ExamStatus {
            header: header(seq, "", stamp_ns),
            state: v1::ExamState::Idle as i32,
            message: "idle".into(),
            ..Default::default()
        };
    };
    v1::ExamStatus {
        header: header(seq, "", stamp_ns),
        exam_id: id.into(),
        state: exam_state(exam.phase()) as i32,
        level: exam.level(),
        layer: exam.layer(),
        iteration: exam.iteration() as u32,
        cost: exam.cost().max(0.0),
        elapsed_s: exam.elapsed_s(secs(stamp_ns)),
        message,
    }
}

/// An `exam/command` reply.
pub fn reply(accepted: bool, exam_id: &str, message: impl Into<String>, stamp_ns: u64) -> v1::ExamReply {
    v1::ExamReply { header: header(1, "", stamp_ns), accepted, exam_id: exam_id.into(), message: message.into() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aorta_proto::validate::Validate;
    use nalgebra::Isometry3;

    #[test]
    fn messages_built_here_validate() {
        let mut exam = Exam::new(crate::settings::ExamSettings::default(), Isometry3::identity(), 1.0).unwrap();
        exam.abort(2.0, "test");
        let msg = report("EX-1", "P017", exam.result().unwrap(), 1_000, 2_000);
        msg.validate().unwrap();
        assert_eq!(msg.outcome, v1::ExamOutcome::Aborted as i32);
        let to = Isometry3::translation(0.01, 0.0, 0.0);
        let line = crate::reference::straight_line(&Isometry3::identity(), &to);
        reference(&line, 5, 1).validate().unwrap();
        let c = ImpedanceCommand { seq: 3, pose: to, force_cap_n: 12.0 };
        impedance_target(&c, 5).validate().unwrap();
        status(Some(("EX-1", &exam)), "x".into(), 1, 3_000_000_000).validate().unwrap();
        status(None, String::new(), 1, 5).validate().unwrap();
    }

    #[test]
    fn robot_states_read_as_the_loop_needs_them() {
        let mut state = v1::RobotState {
            header: header(7, "base", 2_000_000_000),
            ee_pose: to_pose(&Isometry3::translation(0.55, 0.0, 0.25)),
            contact_wrench: Some(v1::Wrench { force: Some(v1::Vector3 { x: 0.0, y: 3.0, z: 4.0 }), torque: None }),
            mode: v1::RobotMode::Hold as i32,
            faults: vec![v1::RobotFault { code: "watchdog".into(), message: String::new() }],
            ..Default::default()
        };
        let r = robot_input(&state);
        assert_eq!((r.seq, r.mode, r.sample.contact_force_n, r.sample.t_s), (7, RobotMode::Hold, 5.0, 2.0));
        assert_eq!(r.fault_codes, ["watchdog"]);
        assert_eq!(r.equilibrium, r.sample.pose, "no equilibrium reported: the TCP");
        state.equilibrium_pose = to_pose(&Isometry3::translation(0.5, 0.0, 0.25));
        state.mode = v1::RobotMode::Estop as i32;
        let r = robot_input(&state);
        assert_eq!(r.mode, RobotMode::EStop);
        assert_eq!(r.equilibrium.translation.vector.x, 0.5);
    }
}
