//! The planner's reference for the MPC (`planner/reference`, DESIGN §2): a straight line from
//! the pose the robot's twists move (its impedance equilibrium) to the exam's target. Pure: the
//! service stamps it with the wall clock ([`crate::wire::reference`]), the in-process simulation
//! with simulated time.

use nalgebra::{Isometry3, Vector3};

/// Speed along the line, m/s.
const SPEED_M_S: f64 = 0.02;
/// Time per radian of turn, s (0.1 rad/s).
const TURN_S_PER_RAD: f64 = 1.0 / 0.1;
/// Sample period, s.
pub const PERIOD_S: f64 = 0.1;
/// Samples per reference (1 s).
const SAMPLES: usize = 11;

/// One sample of the reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReferenceSample {
    /// Pose, base frame.
    pub pose: Isometry3<f64>,
    /// Linear velocity, m/s.
    pub linear: Vector3<f64>,
    /// Angular velocity, rad/s.
    pub angular: Vector3<f64>,
}

/// Straight-line samples every [`PERIOD_S`] from `from` (sample 0) to `to` at ≤ 2 cm/s, turning
/// at the rate that arrives with the translation (at least 1 s per 0.1 rad of turn), at rest from
/// the sample that reaches `to`.
pub fn straight_line(from: &Isometry3<f64>, to: &Isometry3<f64>) -> Vec<ReferenceSample> {
    let d = to.translation.vector - from.translation.vector;
    let turn = (to.rotation * from.rotation.inverse()).scaled_axis();
    let total_s = (d.norm() / SPEED_M_S).max(turn.norm() * TURN_S_PER_RAD).max(PERIOD_S);
    let (v, w) = (d / total_s, turn / total_s);
    (0..SAMPLES)
        .map(|k| {
            let s = (k as f64 * PERIOD_S / total_s).min(1.0);
            let pose = from.lerp_slerp(to, s);
            let (linear, angular) = if s < 1.0 { (v, w) } else { (Vector3::zeros(), Vector3::zeros()) };
            ReferenceSample { pose, linear, angular }
        })
        .collect()
}

/// Whether `at` is on `target` (0.2 mm, 0.2°).
pub fn arrived(at: &Isometry3<f64>, target: &Isometry3<f64>) -> bool {
    (at.translation.vector - target.translation.vector).norm() < 2e-4
        && (target.rotation * at.rotation.inverse()).angle() < 0.2f64.to_radians()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reference_runs_from_the_equilibrium_to_the_target_and_rests_there() {
        // 1 cm along x and 0.05 rad about y: 0.5 s at 2 cm/s, stretched to 0.5 s for the turn too.
        let to = Isometry3::new(Vector3::new(0.01, 0.0, 0.0), Vector3::new(0.0, 0.05, 0.0));
        let r = straight_line(&Isometry3::identity(), &to);
        assert_eq!(r.len(), 11);
        let p = |k: usize| r[k].pose;
        let (v, w) = (|k: usize| r[k].linear, |k: usize| r[k].angular);
        assert!(arrived(&p(0), &Isometry3::identity()) && p(0).translation.vector.norm() == 0.0, "sample 0: the robot");
        assert!((v(0).x - 0.02).abs() < 1e-12 && (w(0).y - 0.1).abs() < 1e-12, "{:?} {:?}", v(0), w(0));
        assert!((p(5).translation.vector - to.translation.vector).norm() < 1e-12);
        assert!(v(5).x == 0.0 && w(5).y == 0.0 && v(10).x == 0.0, "at rest on the target");
        // A turn alone takes ≥ 1 s per 0.1 rad.
        let turn = straight_line(&Isometry3::identity(), &Isometry3::rotation(Vector3::new(0.0, 0.05, 0.0)));
        assert!((turn[0].angular.y - 0.1).abs() < 1e-12);
        // Arrival is within 0.2 mm and 0.2°.
        assert!(arrived(&Isometry3::translation(1e-4, 0.0, 0.0), &Isometry3::identity()));
        assert!(!arrived(&Isometry3::translation(1e-3, 0.0, 0.0), &Isometry3::identity()));
        assert!(!arrived(&Isometry3::rotation(Vector3::new(0.0, 0.01, 0.0)), &Isometry3::identity()));
    }
}
