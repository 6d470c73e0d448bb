//! The planner's reference for the MPC (`planner/reference`, DESIGN §2): a straight line from
//! the pose the robot's twists move (its impedance equilibrium) to the exam's target. Pure: the
//! service stamps it with the wall clock, the in-process simulation with simulated time.

use aorta_proto::v1;
use nalgebra::Isometry3;

fn v3(x: f64, y: f64, z: f64) -> Option<v1::Vector3> {
    Some(v1::Vector3 { x, y, z })
}

/// Reference for the MPC: straight-line samples every 0.1 s from `from` (sample 0) to `to` at
/// ≤ 2 cm/s, turning at the rate that arrives with the translation (at least 1 s for a turn), at
/// rest from the sample that reaches `to`; sample 0 is at `stamp_ns`.
pub fn reference_to(from: &Isometry3<f64>, to: &Isometry3<f64>, stamp_ns: u64, seq: u64) -> v1::ReferenceTrajectory {
    const SPEED_M_S: f64 = 0.02;
    const TURN_S_PER_RAD: f64 = 1.0 / 0.1;
    const PERIOD_S: f64 = 0.1;
    const SAMPLES: usize = 11;
    let d = to.translation.vector - from.translation.vector;
    let turn = (to.rotation * from.rotation.inverse()).scaled_axis();
    let total_s = (d.norm() / SPEED_M_S).max(turn.norm() * TURN_S_PER_RAD).max(PERIOD_S);
    let (v, w) = (d / total_s, turn / total_s);
    let samples = (0..SAMPLES)
        .map(|k| {
            let s = (k as f64 * PERIOD_S / total_s).min(1.0);
            let pose = from.lerp_slerp(to, s);
            let moving = s < 1.0;
            let (v, w) = if moving { (v, w) } else { (nalgebra::Vector3::zeros(), nalgebra::Vector3::zeros()) };
            v1::TrajectorySample {
                pose: aorta_robot::wire::to_pose(&pose),
                twist: Some(v1::Twist { linear: v3(v.x, v.y, v.z), angular: v3(w.x, w.y, w.z) }),
            }
        })
        .collect();
    v1::ReferenceTrajectory {
        header: Some(v1::Header { stamp_ns, seq, frame_id: "base".into() }),
        sample_period_s: PERIOD_S,
        samples,
    }
}

/// Whether `at` is on `target` (0.2 mm, 0.2°).
pub fn arrived(at: &Isometry3<f64>, target: &Isometry3<f64>) -> bool {
    (at.translation.vector - target.translation.vector).norm() < 2e-4
        && (target.rotation * at.rotation.inverse()).angle() < 0.2f64.to_radians()
}

#[cfg(test)]
mod tests {
    use super::*;
    use aorta_proto::validate::Validate;

    #[test]
    fn the_reference_runs_from_the_equilibrium_to_the_target_and_rests_there() {
        // 1 cm along x and 0.05 rad about y: 0.5 s at 2 cm/s, stretched to 0.5 s for the turn too.
        let to = Isometry3::new(nalgebra::Vector3::new(0.01, 0.0, 0.0), nalgebra::Vector3::new(0.0, 0.05, 0.0));
        let r = reference_to(&Isometry3::identity(), &to, 5, 1);
        r.validate().unwrap();
        assert_eq!(r.samples.len(), 11);
        let p = |k: usize| aorta_robot::wire::pose(&r.samples[k].pose);
        let v = |k: usize| r.samples[k].twist.as_ref().and_then(|t| t.linear).unwrap();
        let w = |k: usize| r.samples[k].twist.as_ref().and_then(|t| t.angular).unwrap();
        assert!(arrived(&p(0), &Isometry3::identity()) && p(0).translation.vector.norm() == 0.0, "sample 0: the robot");
        assert!((v(0).x - 0.02).abs() < 1e-12 && (w(0).y - 0.1).abs() < 1e-12, "{:?} {:?}", v(0), w(0));
        assert!((p(5).translation.vector - to.translation.vector).norm() < 1e-12);
        assert!(v(5).x == 0.0 && w(5).y == 0.0 && v(10).x == 0.0, "at rest on the target");
        // A turn alone takes ≥ 1 s per 0.1 rad.
        let turn =
            reference_to(&Isometry3::identity(), &Isometry3::rotation(nalgebra::Vector3::new(0.0, 0.05, 0.0)), 5, 2);
        let w0 = turn.samples[0].twist.as_ref().and_then(|t| t.angular).unwrap();
        assert!((w0.y - 0.1).abs() < 1e-12);
        // Arrival is within 0.2 mm and 0.2°.
        assert!(arrived(&Isometry3::translation(1e-4, 0.0, 0.0), &Isometry3::identity()));
        assert!(!arrived(&Isometry3::translation(1e-3, 0.0, 0.0), &Isometry3::identity()));
        assert!(!arrived(&Isometry3::rotation(nalgebra::Vector3::new(0.0, 0.01, 0.0)), &Isometry3::identity()));
    }
}
