//! Layer 2 following a pose target among human capsules: the MPC step between the planner's
//! targets and the robot's twist command (DESIGN §2: planner/reference → mpc → robot/cmd/twist).
//! `aorta simulate-exam --with-mpc` runs it every T₂ in simulated time; the `aorta mpc` service
//! is to run the same step on live messages.
//!
//! The reference towards the target is a straight line at `v_ref` (and a rotation about one axis
//! at `w_ref`) that stops on the target, sampled every T₂ over the horizon; the command is the
//! model's first output with the current state (eq. 18: the modulated velocity plus u_ω × (p − p1)),
//! clamped to v_max as a last resort (counted). With no human around, the obstacle is a point
//! 1 km away and the modulation is the identity.

use crate::experiment::{ObstacleSample, clamp_to_limit, first_output};
use crate::geometry::{Capsule, capsule_contact, norm};
use crate::problem::{MpcProblem, MpcState, NU, Reference, Weights};
use crate::solver::{Clock, SolveStatus, SolverSettings};
use crate::sqp::Sqp;

/// How the follower runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FollowSettings {
    /// Horizon, steps.
    pub ph: usize,
    /// Sample time and period T₂, s.
    pub t_s: f64,
    /// Reference speed towards the target, m/s.
    pub v_ref_m_s: f64,
    /// Reference angular speed towards the target orientation, rad/s (≤ `w_max`).
    pub w_ref_rad_s: f64,
    /// Speed limit (from speed and separation monitoring), m/s.
    pub v_max: f64,
    /// Angular input bound, rad/s.
    pub w_max: f64,
    /// Cost weights.
    pub weights: Weights,
    /// Solve timeout, s.
    pub timeout_s: f64,
    /// The robot's capsule in the TCP frame (the probe and its holder: the TCP frame's z axis
    /// points into the body, so they lie along −z).
    pub robot_capsule: Capsule,
}

impl Default for FollowSettings {
    fn default() -> Self {
        Self {
            ph: 10,
            t_s: 0.015,
            v_ref_m_s: 0.04,
            w_ref_rad_s: 0.15,
            v_max: 0.25,
            w_max: 0.2,
            weights: Weights::default(),
            timeout_s: 0.010,
            robot_capsule: Capsule { a: [0.0, 0.0, 0.0], b: [0.0, 0.0, -0.15], radius: 0.04 },
        }
    }
}

/// One step's command and what it took.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FollowStep {
    /// Commanded linear velocity, m/s (world).
    pub linear: [f64; 3],
    /// Commanded angular velocity, rad/s (world).
    pub angular: [f64; 3],
    /// How the solve ended.
    pub status: SolveStatus,
    /// Solve time as the clock measured it, s.
    pub solve_time_s: f64,
    /// The last-resort clamp to v_max acted.
    pub clamped: bool,
    /// Distance to the closest human capsule, m (infinite when none).
    pub distance_m: f64,
}

/// Statistics since the follower was made.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct FollowStats {
    /// Solves.
    pub solves: u64,
    /// Solves that hit the timeout.
    pub timeouts: u64,
    /// Last-resort clamps.
    pub clamps: u64,
    /// Mean solve time, s.
    pub mean_solve_s: f64,
    /// Longest solve, s.
    pub max_solve_s: f64,
    /// Fastest commanded speed, m/s.
    pub max_speed_m_s: f64,
    /// Closest human, m (infinite when none).
    pub min_distance_m: f64,
}

/// The follower: the SQP workspace (allocated once) and its warm start.
pub struct Follower {
    settings: FollowSettings,
    sqp: Sqp,
    warm: Option<Vec<f64>>,
    stats: FollowStats,
    total_solve_s: f64,
}

/// `q` as a rotation vector (axis × angle, the shortest way).
fn rotation_vector(q: [f64; 4]) -> [f64; 3] {
    let q = if q[0] < 0.0 { q.map(|v| -v) } else { q };
    let s = norm([q[1], q[2], q[3]]);
    if s < 1e-12 {
        return [0.0; 3];
    }
    let angle = 2.0 * s.atan2(q[0]);
    [q[1] / s * angle, q[2] / s * angle, q[3] / s * angle]
}

fn qconj(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Distance covered after `t` at `speed` towards a goal `total` away.
fn progress(total: f64, speed: f64, t: f64) -> f64 {
    (speed * t).min(total)
}

impl Follower {
    /// A follower with `settings`.
    pub fn new(settings: FollowSettings) -> Follower {
        let sqp = Sqp::new(SolverSettings { timeout_s: Some(settings.timeout_s), ..SolverSettings::default() });
        Follower {
            settings,
            sqp,
            warm: None,
            stats: FollowStats { min_distance_m: f64::INFINITY, ..FollowStats::default() },
            total_solve_s: 0.0,
        }
    }

    /// Statistics so far.
    pub fn stats(&self) -> FollowStats {
        self.stats
    }

    /// The reference from `(p, q)` towards `(p_goal, q_goal)` over the horizon.
    pub fn reference(&self, p: [f64; 3], q: [f64; 4], p_goal: [f64; 3], q_goal: [f64; 4]) -> Reference {
        let s = &self.settings;
        let d = [0, 1, 2].map(|k| p_goal[k] - p[k]);
        let dist = norm(d);
        let dir = if dist > 1e-9 { d.map(|v| v / dist) } else { [0.0; 3] };
        let e = rotation_vector(crate::geometry::qmul(q_goal, qconj(q)));
        let angle = norm(e);
        let axis = if angle > 1e-9 { e.map(|v| v / angle) } else { [0.0; 3] };
        let mut r = Reference { v: Vec::with_capacity(s.ph), p: Vec::with_capacity(s.ph), w: Vec::with_capacity(s.ph) };
        for i in 1..=s.ph {
            let (t0, t1) = ((i - 1) as f64 * s.t_s, i as f64 * s.t_s);
            let (a, b) = (progress(dist, s.v_ref_m_s, t0), progress(dist, s.v_ref_m_s, t1));
            r.p.push([0, 1, 2].map(|k| p[k] + dir[k] * b));
            r.v.push(dir.map(|v| v * (b - a) / s.t_s));
            let (a, b) = (progress(angle, s.w_ref_rad_s, t0), progress(angle, s.w_ref_rad_s, t1));
            r.w.push(axis.map(|v| v * (b - a) / s.t_s));
        }
        r
    }

    /// One step from the current pose `(p, q)` (the point the twist moves: for an impedance-
    /// controlled arm, its equilibrium) towards the goal, with `humans` around.
    pub fn step(
        &mut self,
        p: [f64; 3],
        q: [f64; 4],
        p_goal: [f64; 3],
        q_goal: [f64; 4],
        humans: &[ObstacleSample],
        clock: &dyn Clock,
    ) -> FollowStep {
        let s = self.settings;
        let far = ObstacleSample {
            capsule: Capsule { a: [0.0; 3], b: [0.0; 3], radius: 0.05 },
            position: [1e3; 3],
            velocity: [0.0; 3],
        };
        let (closest, distance_m) = humans
            .iter()
            .map(|o| {
                let c = capsule_contact(&s.robot_capsule, p, q, &o.capsule, o.position, [1.0, 0.0, 0.0, 0.0]);
                (*o, c.distance)
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((far, f64::INFINITY));
        let problem = MpcProblem {
            sample_time_s: s.t_s,
            horizon: s.ph,
            v_max: s.v_max,
            w_max: s.w_max,
            weights: s.weights,
            state: MpcState {
                p_ee: p,
                q_ee: q,
                v_ee: [0.0; 3],
                w_ee: [0.0; 3],
                p_obs: closest.position,
                q_obs: [1.0, 0.0, 0.0, 0.0],
                v_obs: closest.velocity,
                w_obs: [0.0; 3],
            },
            robot_capsule: s.robot_capsule,
            obstacle_capsule: closest.capsule,
            reference: self.reference(p, q, p_goal, q_goal),
            constrain_all_steps: false,
        };
        let t0 = clock.elapsed_s();
        let since = || clock.elapsed_s() - t0;
        let sol = self.sqp.solve(&problem, self.warm.as_deref(), &since);
        let solve_time_s = since();
        let n = sol.u.len() / NU;
        self.warm =
            Some((0..n).flat_map(|i| sol.u[NU * (i + 1).min(n - 1)..NU * (i + 1).min(n - 1) + NU].to_vec()).collect());
        let (linear, clamped) = clamp_to_limit(first_output(&problem, &sol.u), s.v_max);
        let angular = [sol.u[3], sol.u[4], sol.u[5]];
        let st = &mut self.stats;
        st.solves += 1;
        st.timeouts +=
            u64::from(matches!(sol.status, SolveStatus::TimeoutBestFeasible | SolveStatus::TimeoutInfeasible));
        st.clamps += u64::from(clamped);
        self.total_solve_s += solve_time_s;
        st.mean_solve_s = self.total_solve_s / st.solves as f64;
        st.max_solve_s = st.max_solve_s.max(solve_time_s);
        st.max_speed_m_s = st.max_speed_m_s.max(norm(linear));
        st.min_distance_m = st.min_distance_m.min(distance_m);
        FollowStep { linear, angular, status: sol.status, solve_time_s, clamped, distance_m }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::NoClock;

    #[test]
    fn follows_to_the_target_at_the_reference_speed_and_stops_there() {
        let mut f = Follower::new(FollowSettings::default());
        let (mut p, mut q) = ([0.5, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0]);
        let goal = [0.52, 0.01, 0.29];
        let half = (0.05f64 / 2.0).sin_cos();
        let q_goal = [half.1, 0.0, half.0, 0.0]; // 0.05 rad about y
        let mut max_speed: f64 = 0.0;
        for _ in 0..200 {
            let s = f.step(p, q, goal, q_goal, &[], &NoClock);
            assert!(s.distance_m.is_infinite() && !s.clamped);
            max_speed = max_speed.max(norm(s.linear));
            p = [0, 1, 2].map(|k| p[k] + s.linear[k] * 0.015);
            q = crate::geometry::qnormalise(crate::geometry::qmul(crate::geometry::qexp(s.angular, 0.015), q));
        }
        let err = norm([0, 1, 2].map(|k| p[k] - goal[k]));
        assert!(err < 1e-3, "arrived within 1 mm: {err}");
        assert!(max_speed <= 0.04 * 1.05, "at the reference speed: {max_speed}");
        assert!(norm(rotation_vector(crate::geometry::qmul(q_goal, qconj(q)))) < 0.01, "turned to the goal");
        assert_eq!(f.stats().solves, 200);
    }

    #[test]
    fn a_person_in_the_way_slows_and_deflects_the_motion() {
        let mut free = Follower::new(FollowSettings::default());
        let mut guarded = Follower::new(FollowSettings::default());
        let (p, q) = ([0.5, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0]);
        let goal = [0.6, 0.0, 0.3];
        // A hand 6 cm ahead along the path, coming closer.
        let hand = ObstacleSample {
            capsule: Capsule { a: [0.0; 3], b: [0.0; 3], radius: 0.04 },
            position: [0.58, 0.0, 0.3],
            velocity: [-0.1, 0.0, 0.0],
        };
        let a = free.step(p, q, goal, q, &[], &NoClock);
        let b = guarded.step(p, q, goal, q, &[hand], &NoClock);
        assert!(b.distance_m < 0.05, "{}", b.distance_m);
        assert!(b.linear[0] < a.linear[0] - 1e-3, "slower towards the hand: {:?} vs {:?}", b.linear, a.linear);
    }
}
