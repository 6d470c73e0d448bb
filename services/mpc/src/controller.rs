//! The dual-layer controller of the `aorta mpc` service on live inputs (DESIGN §8): layer 1
//! (MBAL, T₁ = 0.05 s, ph₁ = 10) plans against the planner's reference trajectory; layer 2 (SQP,
//! T₂ = 15 ms, ph₂ = 10) tracks layer 1's latest plan — its predicted velocity, and the position
//! integrated from it from the current pose — and its first input, modulated with the current
//! state (eq. 18), is the twist command, clamped to the speed-and-separation limit v_max as a
//! counted last resort. Pure: inputs and a clock in, commands out; the service runs layer 1 on
//! its own thread, as fast as it solves but once per new set of inputs (every T₂; the same
//! inputs would give the same plan), and layer 2 every T₂.
//!
//! Decisions DESIGN §8 leaves open for the live controller:
//! * The pose the twist moves is the robot's impedance **equilibrium** (`RobotState.
//!   equilibrium_pose`; the TCP when a driver does not report it): the planner's reference is in
//!   equilibrium terms. The robot's capsule is placed at the **TCP** — what a person can touch —
//!   by expressing the TCP-frame capsule in the equilibrium frame (exact now, and along the
//!   horizon as long as the pressing offset stays the same).
//! * The reference's sample poses give the positions (linear in between); its twists the
//!   velocities of each interval; after the last sample it is at rest at the last position. The
//!   cost has no orientation term (DESIGN §8), so orientation follows the reference's angular
//!   velocity; the planner re-plans from the current equilibrium at 10 Hz, which closes the loop.
//! * Layer 2 tracks the planner's reference directly until layer 1 has a plan, and when the plan
//!   is older than layer 1's timeout plus one T₁ step (a stalled layer 1 never freezes layer 2).
//! * T₁ is shortened below `r_o / (2 (v_max + ‖v_o‖))` with a 20 % margin for rotation when the
//!   closest capsule is small or fast (DESIGN §8's discrete-time non-penetration bound).
//! * Human capsules are taken with their current orientation; the prediction moves them with
//!   their linear velocity only.

use crate::alm::{Mbal, MbalSettings};
use crate::geometry::{Capsule, capsule_contact, norm, rotate};
use crate::monitor::TrackedCapsule;
use crate::problem::{MpcProblem, MpcState, NU, Obstacle, Reference, Weights, first_output};
use crate::solver::{Clock, Solution, Solver, SolverSettings, shifted};
use crate::sqp::Sqp;

/// Default of [`ControlSettings::plan_join_s`]: one layer-1 step T₁, the plan's own time
/// resolution (services/mpc/README.md measures 0–0.1 s).
pub const DEFAULT_PLAN_JOIN_S: f64 = 0.05;

/// Settings of the controller (config `[service.control]`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlSettings {
    /// Layer 1 horizon, steps.
    pub ph1: usize,
    /// Layer 1 sample time T₁, s (shortened near small or fast capsules).
    pub t1_s: f64,
    /// Layer 1 timeout, s.
    pub l1_timeout_s: f64,
    /// Layer 2 horizon, steps.
    pub ph2: usize,
    /// Layer 2 period and sample time T₂, s.
    pub t2_s: f64,
    /// Layer 2 timeout, s.
    pub l2_timeout_s: f64,
    /// Angular input bound, rad/s (the probe tilts about its axes during refinement).
    pub w_max: f64,
    /// How many of the closest human capsules both layers avoid at once (k, the thesis' future
    /// work of §5.6; 1 is the thesis' closest-only switching).
    pub obstacles: usize,
    /// Cost weights.
    pub weights: Weights,
    /// A planner reference older than this is stale (zero velocity), s.
    pub reference_timeout_s: f64,
    /// Layer 2's reference joins each new layer-1 plan from the twist it applied, linearly over
    /// this long, s ([`plan_reference`]; 0: follow every plan at once).
    pub plan_join_s: f64,
}

impl Default for ControlSettings {
    fn default() -> Self {
        Self {
            ph1: 10,
            t1_s: 0.05,
            l1_timeout_s: 0.5,
            ph2: 10,
            t2_s: 0.015,
            l2_timeout_s: 0.010,
            w_max: 0.2,
            obstacles: 3,
            weights: Weights::default(),
            reference_timeout_s: 0.5,
            plan_join_s: DEFAULT_PLAN_JOIN_S,
        }
    }
}

impl ControlSettings {
    /// Checks every setting; errors name the key.
    pub fn validate(&self) -> Result<(), String> {
        for (key, v, lo, hi) in [
            ("control.ph1", self.ph1 as f64, 1.0, 200.0),
            ("control.ph2", self.ph2 as f64, 1.0, 200.0),
            ("control.t1_s", self.t1_s, 1e-3, 1.0),
            ("control.l1_timeout_s", self.l1_timeout_s, 1e-3, 5.0),
            ("control.t2_s", self.t2_s, 1e-3, 0.1),
            ("control.l2_timeout_s", self.l2_timeout_s, 1e-4, 0.1),
            ("control.w_max", self.w_max, 1e-3, 2.0),
            ("control.obstacles", self.obstacles as f64, 1.0, crate::problem::MAX_OBSTACLES as f64),
            ("control.reference_timeout_s", self.reference_timeout_s, 0.01, 10.0),
            ("control.plan_join_s", self.plan_join_s, 0.0, 1.0),
            ("control.weights.w_v", self.weights.w_v, 0.0, 1e6),
            ("control.weights.w_p", self.weights.w_p, 0.0, 1e6),
            ("control.weights.w_w", self.weights.w_w, 1e-6, 1e6),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(format!("{key} = {v} must be within [{lo}, {hi}]"));
            }
        }
        if self.l2_timeout_s > self.t2_s {
            return Err(format!(
                "control.l2_timeout_s = {} must not exceed control.t2_s = {} (layer 2 runs every T₂)",
                self.l2_timeout_s, self.t2_s
            ));
        }
        if self.weights.w_v + self.weights.w_p <= 0.0 {
            return Err("control.weights: w_v + w_p must be > 0".into());
        }
        Ok(())
    }
}

/// One sample of the reference: position, and the velocities from it to the next sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReferenceSample {
    /// Position, m.
    pub p: [f64; 3],
    /// Linear velocity, m/s.
    pub v: [f64; 3],
    /// Angular velocity, rad/s.
    pub w: [f64; 3],
}

/// The planner's reference trajectory: sample k at `start_s + k·period_s`.
#[derive(Clone, Debug, PartialEq)]
pub struct TimedReference {
    /// Time of sample 0, s.
    pub start_s: f64,
    /// Sample period, s (> 0).
    pub period_s: f64,
    /// Samples (at least one).
    pub samples: Vec<ReferenceSample>,
}

impl TimedReference {
    /// The reference at `t_s`: positions linear between samples, the velocities of the interval
    /// `t_s` is in; before sample 0 its values, after the last at rest at its position.
    pub fn at(&self, t_s: f64) -> ReferenceSample {
        let Some(last) = self.samples.last() else {
            return ReferenceSample::default();
        };
        let x = ((t_s - self.start_s) / self.period_s).max(0.0);
        let k = x.floor() as usize;
        if k + 1 >= self.samples.len() {
            return ReferenceSample { p: last.p, v: [0.0; 3], w: [0.0; 3] };
        }
        let (a, b) = (&self.samples[k], &self.samples[k + 1]);
        let f = x - k as f64;
        ReferenceSample { p: [0, 1, 2].map(|i| a.p[i] + f * (b.p[i] - a.p[i])), v: a.v, w: a.w }
    }

    /// `ph` rows of the reference for steps 1…ph of `t_step_s` from `now_s`.
    fn rows(&self, now_s: f64, t_step_s: f64, ph: usize) -> Reference {
        let mut r = Reference { v: Vec::with_capacity(ph), p: Vec::with_capacity(ph), w: Vec::with_capacity(ph) };
        for i in 1..=ph {
            // Velocities of step i apply over (t_{i−1}, t_i]; the position is the one at t_i.
            let s = self.at(now_s + i as f64 * t_step_s);
            let during = self.at(now_s + (i as f64 - 0.5) * t_step_s);
            r.p.push(s.p);
            r.v.push(during.v);
            r.w.push(during.w);
        }
        r
    }
}

/// Why the controller commands zero velocity (or, under e-stop, nothing).
#[derive(Clone, Debug, PartialEq)]
pub enum Standstill {
    /// No robot state received yet.
    NoRobotState,
    /// The robot state is older than the robot timeout.
    RobotStateStale {
        /// Its age, s.
        age_s: f64,
    },
    /// The robot's e-stop is latched: nothing is sent (the robot would refuse it).
    EStop,
    /// No human tracks received yet: without knowing where people are the robot may not move.
    NoHumanData,
    /// The human tracks are older than the human timeout.
    HumanDataStale {
        /// Their age, s.
        age_s: f64,
    },
    /// No reference from the planner (no exam moving the probe).
    NoReference,
    /// The planner's reference is older than the reference timeout.
    ReferenceStale {
        /// Its age, s.
        age_s: f64,
    },
    /// Speed and separation monitoring allows no motion (a person is too close).
    SpeedLimitZero,
}

impl Standstill {
    /// Whether a zero twist is sent (every reason but the e-stop).
    pub fn sends_zero(&self) -> bool {
        !matches!(self, Standstill::EStop)
    }
}

impl std::fmt::Display for Standstill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Standstill::NoRobotState => write!(f, "no robot state"),
            Standstill::RobotStateStale { age_s } => write!(f, "robot state stale ({age_s:.2} s old)"),
            Standstill::EStop => write!(f, "robot e-stop latched"),
            Standstill::NoHumanData => write!(f, "no human tracks (humans/capsules)"),
            Standstill::HumanDataStale { age_s } => write!(f, "human tracks stale ({age_s:.2} s old)"),
            Standstill::NoReference => write!(f, "no planner reference"),
            Standstill::ReferenceStale { age_s } => write!(f, "planner reference stale ({age_s:.2} s old)"),
            Standstill::SpeedLimitZero => write!(f, "speed and separation limit is 0 (person too close)"),
        }
    }
}

/// Ages of the inputs at one instant (`None`: never received), s.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct InputAges {
    /// Robot state.
    pub robot_s: Option<f64>,
    /// Human tracks.
    pub humans_s: Option<f64>,
    /// Planner reference.
    pub reference_s: Option<f64>,
}

/// Decides whether the controller may move the robot; the first failing check is the reason.
pub fn gate(
    ages: InputAges,
    estop: bool,
    v_max: f64,
    robot_timeout_s: f64,
    human_timeout_s: f64,
    s: &ControlSettings,
) -> Result<(), Standstill> {
    let stale = |age: Option<f64>, limit: f64| age.map(|a| (a, a > limit));
    match stale(ages.robot_s, robot_timeout_s) {
        None => return Err(Standstill::NoRobotState),
        Some((age_s, true)) => return Err(Standstill::RobotStateStale { age_s }),
        _ => {}
    }
    if estop {
        return Err(Standstill::EStop);
    }
    match stale(ages.humans_s, human_timeout_s) {
        None => return Err(Standstill::NoHumanData),
        Some((age_s, true)) => return Err(Standstill::HumanDataStale { age_s }),
        _ => {}
    }
    match stale(ages.reference_s, s.reference_timeout_s) {
        None => return Err(Standstill::NoReference),
        Some((age_s, true)) => return Err(Standstill::ReferenceStale { age_s }),
        _ => {}
    }
    if v_max.is_nan() || v_max <= 0.0 {
        return Err(Standstill::SpeedLimitZero);
    }
    Ok(())
}

/// What both layers need at one instant.
#[derive(Clone, Debug, PartialEq)]
pub struct ControlInputs {
    /// Time, s.
    pub now_s: f64,
    /// Position of the pose twists move (the impedance equilibrium), m.
    pub p: [f64; 3],
    /// Its orientation `(w, x, y, z)`.
    pub q: [f64; 4],
    /// The robot's capsule in that pose's frame (placed at the TCP).
    pub robot_capsule: Capsule,
    /// The closest human capsules, world-axis-aligned, nearest first (empty: nobody tracked).
    pub obstacles: Vec<ObstacleSample>,
    /// Speed limit from speed and separation monitoring, m/s (> 0).
    pub v_max: f64,
    /// The planner's reference.
    pub reference: TimedReference,
}

/// One obstacle capsule at an instant: its frame (axis-aligned) at `position`, moving at `velocity`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObstacleSample {
    /// The capsule in its frame.
    pub capsule: Capsule,
    /// Frame origin, m.
    pub position: [f64; 3],
    /// Velocity, m/s.
    pub velocity: [f64; 3],
}

/// Excess speed within this is the solvers' feasibility tolerance (interior-point round-off),
/// trimmed but not counted as a last-resort clamp, m/s.
pub const CLAMP_TOLERANCE_M_S: f64 = 1e-7;

/// The last-resort clamp of a command to `v_max`: the command scaled down to the limit, and
/// whether that was a counted clamp (an excess beyond [`CLAMP_TOLERANCE_M_S`]).
pub fn clamp_to_limit(v: [f64; 3], v_max: f64) -> ([f64; 3], bool) {
    let speed = norm(v);
    if speed <= v_max {
        return (v, false);
    }
    (v.map(|c| c * v_max / speed), speed > v_max + CLAMP_TOLERANCE_M_S)
}

/// The robot capsule given in the TCP frame expressed in the frame of the pose `(p, q)` twists
/// move, for a TCP at `(p_tcp, q_tcp)`: `Rᵀ(p_tcp + R_tcp·a − p)`.
pub fn capsule_at_tcp(capsule: &Capsule, p: [f64; 3], q: [f64; 4], p_tcp: [f64; 3], q_tcp: [f64; 4]) -> Capsule {
    let inv = [q[0], -q[1], -q[2], -q[3]];
    let local = |x: [f64; 3]| {
        let w = rotate(q_tcp, x);
        rotate(inv, [0, 1, 2].map(|k| p_tcp[k] + w[k] - p[k]))
    };
    Capsule { a: local(capsule.a), b: local(capsule.b), radius: capsule.radius }
}

/// A tracked capsule as a world-axis-aligned obstacle (its axis rotated into the world).
pub fn obstacle_of(t: &TrackedCapsule) -> ObstacleSample {
    let c = &t.capsule;
    ObstacleSample {
        capsule: Capsule { a: rotate(t.orientation, c.a), b: rotate(t.orientation, c.b), radius: c.radius },
        position: t.position,
        velocity: t.velocity,
    }
}

/// The `k` obstacles closest to the robot capsule at `(p, q)`, nearest first.
pub fn nearest_obstacles(
    robot: &Capsule,
    p: [f64; 3],
    q: [f64; 4],
    candidates: impl IntoIterator<Item = ObstacleSample>,
    k: usize,
) -> Vec<ObstacleSample> {
    let mut by_distance: Vec<(ObstacleSample, f64)> = candidates
        .into_iter()
        .map(|o| (o, capsule_contact(robot, p, q, &o.capsule, o.position, [1.0, 0.0, 0.0, 0.0]).distance))
        .collect();
    by_distance.sort_by(|a, b| a.1.total_cmp(&b.1));
    by_distance.into_iter().take(k).map(|(o, _)| o).collect()
}

/// `problem` with `obstacles` (nearest first; empty: a point 1 km away): the first is the
/// state's obstacle, the others [`MpcProblem::obstacles`], each world-axis-aligned.
pub fn place_obstacles(problem: &mut MpcProblem, obstacles: &[ObstacleSample]) {
    let first = obstacles.first().copied().unwrap_or_else(far_away);
    problem.obstacle_capsule = first.capsule;
    problem.state.p_obs = first.position;
    problem.state.q_obs = [1.0, 0.0, 0.0, 0.0];
    problem.state.v_obs = first.velocity;
    problem.state.w_obs = [0.0; 3];
    problem.obstacles.clear();
    problem.obstacles.extend(obstacles.iter().skip(1).take(crate::problem::MAX_OBSTACLES - 1).map(|o| Obstacle {
        capsule: o.capsule,
        p: o.position,
        q: [1.0, 0.0, 0.0, 0.0],
        v: o.velocity,
        w: [0.0; 3],
    }));
}

/// With nobody tracked the obstacle is a point 1 km away (the modulation is the identity).
fn far_away() -> ObstacleSample {
    ObstacleSample {
        capsule: Capsule { a: [0.0; 3], b: [0.0; 3], radius: 0.05 },
        position: [1e3; 3],
        velocity: [0.0; 3],
    }
}

fn problem(inputs: &ControlInputs, ph: usize, t_s: f64, s: &ControlSettings, reference: Reference) -> MpcProblem {
    let o = far_away();
    let mut problem = MpcProblem {
        sample_time_s: t_s,
        horizon: ph,
        v_max: inputs.v_max,
        w_max: Some(s.w_max),
        weights: s.weights,
        state: MpcState {
            p_ee: inputs.p,
            q_ee: inputs.q,
            v_ee: [0.0; 3],
            w_ee: [0.0; 3],
            p_obs: o.position,
            q_obs: [1.0, 0.0, 0.0, 0.0],
            v_obs: o.velocity,
            w_obs: [0.0; 3],
        },
        robot_capsule: inputs.robot_capsule,
        obstacle_capsule: o.capsule,
        obstacles: Vec::new(),
        reference,
        constrain_all_steps: false,
    };
    place_obstacles(&mut problem, &inputs.obstacles[..inputs.obstacles.len().min(s.obstacles)]);
    problem
}

/// Layer 1's answer: the solution and when it was planned from.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// The solution.
    pub solution: Solution,
    /// Time of the state it starts from, s.
    pub start_s: f64,
    /// Its sample time T₁ (possibly shortened), s.
    pub t1_s: f64,
    /// Its solve time, s.
    pub solve_time_s: f64,
}

/// Layer 1: MBAL against the planner's reference, warm-started from its previous plan.
pub struct Layer1 {
    settings: ControlSettings,
    mbal: Mbal,
    last: Option<(Vec<f64>, f64, f64)>,
    /// Solves that hit the timeout.
    pub timeouts: u64,
}

impl Layer1 {
    /// Layer 1 with its workspace.
    pub fn new(settings: ControlSettings) -> Self {
        let mbal = Mbal::new(
            SolverSettings { timeout_s: Some(settings.l1_timeout_s), ..SolverSettings::default() },
            MbalSettings::default(),
        );
        Self { settings, mbal, last: None, timeouts: 0 }
    }

    /// T₁ for the current obstacles: the configured one, shortened so that one step cannot
    /// enter any of them (DESIGN §8, with a 20 % margin for rotation).
    pub fn sample_time(&self, inputs: &ControlInputs) -> f64 {
        let s = &self.settings;
        inputs.obstacles.iter().take(s.obstacles).fold(s.t1_s, |t1, o| {
            let bound = o.capsule.radius / (2.0 * (inputs.v_max + norm(o.velocity)));
            t1.min(0.8 * bound).max(1e-3)
        })
    }

    /// Plans from `inputs`; `clock` measures the solve (its timeout).
    pub fn plan(&mut self, inputs: &ControlInputs, clock: &dyn Clock) -> Plan {
        let s = self.settings;
        let t1 = self.sample_time(inputs);
        let reference = inputs.reference.rows(inputs.now_s, t1, s.ph1);
        let problem = problem(inputs, s.ph1, t1, &s, reference);
        let warm = self
            .last
            .as_ref()
            .filter(|(_, _, t)| (*t - t1).abs() < 1e-12)
            .map(|(u, t0, _)| shifted(u, ((inputs.now_s - t0) / t1).floor().max(0.0) as usize));
        let (solution, solve_time_s) = self.mbal.solve_timed(&problem, warm.as_deref(), clock);
        self.timeouts += u64::from(solution.status.is_timeout());
        self.last = Some((solution.u.clone(), inputs.now_s, t1));
        Plan { solution, start_s: inputs.now_s, t1_s: t1, solve_time_s }
    }
}

/// Layer 2's reference from a layer-1 plan: the plan's predicted velocity (and angular input)
/// at the middle of each layer-2 step, joined over `join_s` from the twist layer 2 applied last
/// period (`applied`, linear and angular; `None` after a reset), and the position integrated
/// from it from the current position `p`.
///
/// Two things keep layer 2's command from jumping with layer 1's plans (layer 2 tracks its
/// reference to within 1 cm/s):
/// * the plan holds each velocity over a T₁ step, so it is read piecewise linearly through the
///   middle of each T₁ step (held before the first and after the last), which keeps each step's
///   mean to within `T₁ |Δ²v| / 8`, instead of as a staircase;
/// * layer 1 replaces its plan as soon as it has solved again, and consecutive plans can differ
///   by 0.1 m/s (a hand's crest passed, three capsules re-weighted). Row j blends the applied
///   twist into the plan, `r_j = (1 − β_j)·applied + β_j·plan(τ_j)` with
///   `β_j = min(1, j·T₂/join_s)` — a bumpless transfer between plans, as in hierarchical MPC.
///   It only shapes the reference: layer 2 still avoids the current obstacles itself under its
///   own constraints.
pub fn plan_reference(
    plan: &Plan,
    now_s: f64,
    p: [f64; 3],
    t2_s: f64,
    ph2: usize,
    applied: Option<([f64; 3], [f64; 3])>,
    join_s: f64,
) -> Reference {
    let sol = &plan.solution;
    let n = sol.predicted_v.len().min(sol.u.len() / NU);
    let mut p = p;
    let mut r = Reference { v: Vec::with_capacity(ph2), p: Vec::with_capacity(ph2), w: Vec::with_capacity(ph2) };
    for j in 1..=ph2 {
        let tau = now_s + (j as f64 - 0.5) * t2_s;
        let (v, w) = if n == 0 {
            ([0.0; 3], [0.0; 3])
        } else {
            let x = ((tau - plan.start_s) / plan.t1_s - 0.5).clamp(0.0, (n - 1) as f64);
            let i = (x.floor() as usize).min(n - 1);
            let next = (i + 1).min(n - 1);
            let f = x - i as f64;
            let w_at = |k: usize| [0, 1, 2].map(|c| sol.u[NU * k + 3 + c]);
            let (w0, w1) = (w_at(i), w_at(next));
            let (v0, v1) = (sol.predicted_v[i], sol.predicted_v[next]);
            ([0, 1, 2].map(|c| v0[c] + f * (v1[c] - v0[c])), [0, 1, 2].map(|c| w0[c] + f * (w1[c] - w0[c])))
        };
        let beta = j as f64 * t2_s / join_s;
        let (v, w) = match applied {
            Some((va, wa)) if beta < 1.0 => {
                ([0, 1, 2].map(|c| va[c] + beta * (v[c] - va[c])), [0, 1, 2].map(|c| wa[c] + beta * (w[c] - wa[c])))
            }
            _ => (v, w),
        };
        for k in 0..3 {
            p[k] += v[k] * t2_s;
        }
        r.v.push(v);
        r.p.push(p);
        r.w.push(w);
    }
    r
}

/// Layer 2's command for one period.
#[derive(Clone, Debug, PartialEq)]
pub struct Command {
    /// Linear velocity, m/s (world).
    pub linear: [f64; 3],
    /// Angular velocity, rad/s (world).
    pub angular: [f64; 3],
    /// The last-resort clamp to v_max acted (beyond the solvers' tolerance).
    pub clamped: bool,
    /// Whether it tracked a layer-1 plan (else the planner's reference).
    pub tracked_plan: bool,
    /// The solution.
    pub solution: Solution,
    /// Solve time, s.
    pub solve_time_s: f64,
}

/// Layer 2: SQP against layer 1's plan, warm-started from its previous solution.
pub struct Layer2 {
    settings: ControlSettings,
    sqp: Sqp,
    warm: Option<Vec<f64>>,
    /// The twist sent last period (linear, angular), where the next plan reference starts.
    applied: Option<([f64; 3], [f64; 3])>,
    /// Solves that hit the timeout.
    pub timeouts: u64,
    /// Last-resort clamps.
    pub clamps: u64,
}

impl Layer2 {
    /// Layer 2 with its workspace.
    pub fn new(settings: ControlSettings) -> Self {
        let sqp = Sqp::new(SolverSettings { timeout_s: Some(settings.l2_timeout_s), ..SolverSettings::default() });
        Self { settings, sqp, warm: None, applied: None, timeouts: 0, clamps: 0 }
    }

    /// Forgets the warm start and the last twist (after a standstill the previous motion is no
    /// guide).
    pub fn reset(&mut self) {
        self.warm = None;
        self.applied = None;
    }

    /// The twist for this period: layer 2 solved against `plan` (when fresh) or the planner's
    /// reference, its first input modulated with the current state (eq. 18), clamped to v_max.
    pub fn command(&mut self, inputs: &ControlInputs, plan: Option<&Plan>, clock: &dyn Clock) -> Command {
        let s = self.settings;
        let fresh = plan.filter(|pl| {
            let age = inputs.now_s - pl.start_s;
            (0.0..=s.l1_timeout_s + pl.t1_s).contains(&age)
        });
        let reference = match fresh {
            Some(pl) => plan_reference(pl, inputs.now_s, inputs.p, s.t2_s, s.ph2, self.applied, s.plan_join_s),
            None => inputs.reference.rows(inputs.now_s, s.t2_s, s.ph2),
        };
        let problem = problem(inputs, s.ph2, s.t2_s, &s, reference);
        let (solution, solve_time_s) = self.sqp.solve_timed(&problem, self.warm.as_deref(), clock);
        self.timeouts += u64::from(solution.status.is_timeout());
        self.warm = Some(shifted(&solution.u, 1));
        let (linear, clamped) = clamp_to_limit(first_output(&problem, &solution.u), inputs.v_max);
        let angular = [solution.u[3], solution.u[4], solution.u[5]];
        self.clamps += u64::from(clamped);
        self.applied = Some((linear, angular));
        Command { linear, angular, clamped, tracked_plan: fresh.is_some(), solution, solve_time_s }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{qexp, qmul, qnormalise};
    use crate::solver::NoClock;

    fn line(start_s: f64, from: [f64; 3], v: [f64; 3], samples: usize) -> TimedReference {
        let period_s = 0.1;
        TimedReference {
            start_s,
            period_s,
            samples: (0..samples)
                .map(|k| {
                    let moving = k + 1 < samples;
                    let t = k as f64 * period_s;
                    ReferenceSample {
                        p: [0, 1, 2].map(|i| from[i] + v[i] * t),
                        v: if moving { v } else { [0.0; 3] },
                        w: [0.0; 3],
                    }
                })
                .collect(),
        }
    }

    fn inputs(now_s: f64, p: [f64; 3], q: [f64; 4], reference: TimedReference) -> ControlInputs {
        ControlInputs {
            now_s,
            p,
            q,
            robot_capsule: Capsule { a: [0.0; 3], b: [0.0, 0.0, -0.15], radius: 0.04 },
            obstacles: Vec::new(),
            v_max: 0.25,
            reference,
        }
    }

    #[test]
    fn the_reference_interpolates_and_rests_after_its_end() {
        let r = line(10.0, [0.5, 0.0, 0.3], [0.02, 0.0, 0.0], 11);
        let mid = r.at(10.25);
        assert!((mid.p[0] - 0.505).abs() < 1e-12 && mid.v == [0.02, 0.0, 0.0]);
        assert_eq!(r.at(9.0).p, [0.5, 0.0, 0.3], "before sample 0: sample 0");
        let end = r.at(12.0);
        assert!((end.p[0] - 0.52).abs() < 1e-12 && end.v == [0.0; 3], "{end:?}");
    }

    #[test]
    fn gate_names_the_first_missing_input() {
        let s = ControlSettings::default();
        let ok = InputAges { robot_s: Some(0.01), humans_s: Some(0.01), reference_s: Some(0.05) };
        assert_eq!(gate(ok, false, 0.25, 0.1, 0.2, &s), Ok(()));
        let cases = [
            (InputAges { robot_s: None, ..ok }, false, 0.25, Standstill::NoRobotState),
            (InputAges { robot_s: Some(0.3), ..ok }, false, 0.25, Standstill::RobotStateStale { age_s: 0.3 }),
            (ok, true, 0.25, Standstill::EStop),
            (InputAges { humans_s: None, ..ok }, false, 0.25, Standstill::NoHumanData),
            (InputAges { humans_s: Some(0.5), ..ok }, false, 0.25, Standstill::HumanDataStale { age_s: 0.5 }),
            (InputAges { reference_s: None, ..ok }, false, 0.25, Standstill::NoReference),
            (InputAges { reference_s: Some(0.9), ..ok }, false, 0.25, Standstill::ReferenceStale { age_s: 0.9 }),
            (ok, false, 0.0, Standstill::SpeedLimitZero),
            (ok, false, f64::NAN, Standstill::SpeedLimitZero),
        ];
        for (ages, estop, v_max, want) in cases {
            assert_eq!(gate(ages, estop, v_max, 0.1, 0.2, &s), Err(want.clone()), "{ages:?}");
            assert_eq!(want.sends_zero(), want != Standstill::EStop);
            assert!(!want.to_string().is_empty());
        }
        assert!(ControlSettings { l2_timeout_s: 0.02, ..s }.validate().unwrap_err().contains("control.l2_timeout_s"));
        assert!(ControlSettings { ph1: 0, ..s }.validate().unwrap_err().contains("control.ph1"));
    }

    #[test]
    fn the_last_resort_clamp_counts_only_real_excess() {
        assert_eq!(clamp_to_limit([0.2, 0.0, 0.0], 0.25), ([0.2, 0.0, 0.0], false));
        let (v, counted) = clamp_to_limit([0.0, 0.3, 0.4], 0.25);
        assert!(counted && (norm(v) - 0.25).abs() < 1e-15 && (v[1] - 0.15).abs() < 1e-15);
        let (v, counted) = clamp_to_limit([0.25 + 5e-8, 0.0, 0.0], 0.25);
        assert!(!counted && norm(v) <= 0.25, "round-off is trimmed, not counted");
    }

    #[test]
    fn the_capsule_moves_to_the_tcp() {
        let c = Capsule { a: [0.0; 3], b: [0.0, 0.0, -0.15], radius: 0.04 };
        let half = (0.3f64 / 2.0).sin_cos();
        let q = [half.1, 0.0, half.0, 0.0];
        // The TCP 2 cm above the equilibrium (pressing), same orientation.
        let (p, p_tcp) = ([0.5, 0.0, 0.25], [0.5, 0.0, 0.27]);
        let moved = capsule_at_tcp(&c, p, q, p_tcp, q);
        let (a, b) = moved.world_axis(p, q);
        let (a0, b0) = c.world_axis(p_tcp, q);
        for k in 0..3 {
            assert!((a[k] - a0[k]).abs() < 1e-12 && (b[k] - b0[k]).abs() < 1e-12);
        }
    }

    /// Runs both layers in lockstep (layer 1 every T₁, layer 2 every T₂) on an ideal robot that
    /// follows the twist, with an optional hand; returns the final position and the top speed.
    fn drive(hand: Option<ObstacleSample>, v_max: f64) -> ([f64; 3], f64, Layer2) {
        let s = ControlSettings::default();
        let (mut l1, mut l2) = (Layer1::new(s), Layer2::new(s));
        let (mut p, mut q) = ([0.5, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0]);
        let reference = line(0.0, p, [0.02, 0.0, 0.0], 21);
        let mut plan = None;
        let mut top: f64 = 0.0;
        for k in 0..200 {
            let now_s = k as f64 * s.t2_s;
            let mut i = inputs(now_s, p, q, reference.clone());
            i.obstacles = hand.into_iter().collect();
            i.v_max = v_max;
            if k % 3 == 0 {
                plan = Some(l1.plan(&i, &NoClock));
            }
            let c = l2.command(&i, plan.as_ref(), &NoClock);
            assert!(c.tracked_plan);
            top = top.max(norm(c.linear));
            p = [0, 1, 2].map(|j| p[j] + c.linear[j] * s.t2_s);
            q = qnormalise(qmul(qexp(c.angular, s.t2_s), q));
        }
        (p, top, l2)
    }

    #[test]
    fn both_layers_track_the_reference_to_its_end() {
        let (p, top, l2) = drive(None, 0.25);
        assert!((p[0] - 0.54).abs() < 1e-3 && p[1].abs() < 1e-4 && (p[2] - 0.3).abs() < 1e-4, "{p:?}");
        assert!(top < 0.03, "about the reference speed: {top}");
        assert_eq!(l2.clamps, 0);
    }

    #[test]
    fn a_hand_on_the_path_stops_the_probe_short_of_it() {
        // A hand resting where the reference's end would overlap the probe's capsule by 2 cm.
        let hand = ObstacleSample {
            capsule: Capsule { a: [0.0; 3], b: [0.0; 3], radius: 0.04 },
            position: [0.60, 0.0, 0.3],
            velocity: [0.0; 3],
        };
        let (p, _, _) = drive(Some(hand), 0.25);
        let r = Capsule { a: [0.0; 3], b: [0.0, 0.0, -0.15], radius: 0.04 };
        let d = capsule_contact(&r, p, [1.0, 0.0, 0.0, 0.0], &hand.capsule, hand.position, [1.0, 0.0, 0.0, 0.0]);
        assert!(d.distance > 0.0 && p[0] < 0.53, "kept clear: {} at {p:?}", d.distance);
    }

    #[test]
    fn a_lower_speed_limit_is_never_exceeded() {
        let (p, top, l2) = drive(None, 0.01);
        assert!(top <= 0.01 + 1e-12, "{top}");
        assert!(p[0] < 0.54 - 0.005, "slower than the reference: {p:?}");
        assert_eq!(l2.clamps, 0, "the cones hold the limit; the clamp is a last resort");
    }

    /// A two-step plan (T₁ = 0.05 s from t = 0) whose velocity steps from `a` to `b`.
    fn stepping_plan(a: [f64; 3], b: [f64; 3]) -> Plan {
        let mut u = vec![0.0; 2 * NU];
        u[..3].copy_from_slice(&a);
        u[NU..NU + 3].copy_from_slice(&b);
        u[NU + 5] = 0.2;
        let solution = Solution {
            u,
            cost: 0.0,
            max_violation: 0.0,
            status: crate::solver::SolveStatus::Converged,
            iterations: 1,
            inner_iterations: 1,
            kkt: Default::default(),
            predicted_p: vec![[0.0; 3]; 2],
            predicted_v: vec![a, b],
        };
        Plan { solution, start_s: 0.0, t1_s: 0.05, solve_time_s: 0.0 }
    }

    #[test]
    fn the_plan_reference_ramps_between_steps_and_joins_from_the_applied_twist() {
        let (a, b) = ([0.02, 0.0, 0.0], [0.12, 0.0, 0.0]);
        let plan = stepping_plan(a, b);
        let (t2, ph2) = (0.015, 10);
        let r = plan_reference(&plan, 0.0, [0.3, 0.0, 0.2], t2, ph2, None, 0.06);
        // Held until the first step's middle (25 ms), linear to the second's (75 ms), held after.
        assert_eq!(r.v[0], a);
        assert!((r.v[ph2 - 1][0] - b[0]).abs() < 1e-15);
        for j in 1..ph2 {
            let rise = r.v[j][0] - r.v[j - 1][0];
            assert!((-1e-15..=0.1 * t2 / 0.05 + 1e-12).contains(&rise), "row {j}: {:?}", r.v);
        }
        let mid = ((4.5 * t2) / 0.05 - 0.5) * 0.1 + 0.02;
        assert!((r.v[4][0] - mid).abs() < 1e-12, "{} vs {mid}", r.v[4][0]);
        // Positions are the integral from the current position; ω follows the plan too.
        let integral: f64 = r.v.iter().map(|v| v[0] * t2).sum();
        assert!((r.p[ph2 - 1][0] - 0.3 - integral).abs() < 1e-12);
        assert!(r.w[ph2 - 1][2] > 0.19 && r.w[0][2] == 0.0);
        // From the applied twist: row j is (1 − β)·applied + β·plan with β = min(1, j·T₂/0.06):
        // the plan's from row 4 on; no join (0 s) is the plan itself.
        let applied = ([-0.05, 0.03, 0.0], [0.0, 0.0, -0.1]);
        assert_eq!(plan_reference(&plan, 0.0, [0.3, 0.0, 0.2], t2, ph2, Some(applied), 0.0), r);
        let joined = plan_reference(&plan, 0.0, [0.3, 0.0, 0.2], t2, ph2, Some(applied), 0.06);
        for j in 0..ph2 {
            let beta = ((j + 1) as f64 * t2 / 0.06).min(1.0);
            for k in 0..3 {
                let want = applied.0[k] + beta * (r.v[j][k] - applied.0[k]);
                assert!((joined.v[j][k] - want).abs() < 1e-15, "row {j}");
                let want_w = applied.1[k] + beta * (r.w[j][k] - applied.1[k]);
                assert!((joined.w[j][k] - want_w).abs() < 1e-15, "row {j}");
            }
        }
        assert!((joined.v[ph2 - 1][0] - r.v[ph2 - 1][0]).abs() < 1e-15);
    }

    #[test]
    fn layer_2_falls_back_to_the_planner_reference_without_a_fresh_plan() {
        let s = ControlSettings::default();
        let mut l2 = Layer2::new(s);
        let i = inputs(5.0, [0.5, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0], line(5.0, [0.5, 0.0, 0.3], [0.02, 0.0, 0.0], 11));
        let c = l2.command(&i, None, &NoClock);
        assert!(!c.tracked_plan && (c.linear[0] - 0.02).abs() < 2e-3, "{:?}", c.linear);
        let mut l1 = Layer1::new(s);
        let old = l1.plan(&ControlInputs { now_s: 3.0, ..i.clone() }, &NoClock);
        assert!(!l2.command(&i, Some(&old), &NoClock).tracked_plan, "a 2 s old plan is not tracked");
    }

    #[test]
    fn layer_1_shortens_its_step_near_fast_small_capsules() {
        let l1 = Layer1::new(ControlSettings::default());
        let mut i = inputs(0.0, [0.5, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0], line(0.0, [0.5, 0.0, 0.3], [0.0; 3], 2));
        assert_eq!(l1.sample_time(&i), 0.05);
        i.obstacles = vec![ObstacleSample {
            capsule: Capsule { a: [0.0; 3], b: [0.0; 3], radius: 0.04 },
            position: [0.7, 0.0, 0.3],
            velocity: [-1.0, 0.0, 0.0],
        }];
        let t1 = l1.sample_time(&i);
        assert!(t1 < 0.04 / (2.0 * 1.25) && t1 > 0.01, "{t1}");
    }
}
