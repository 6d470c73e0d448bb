//! The thesis' virtual-obstacle experiment (§5.5.1) in simulated time: a 1 kHz robot that
//! follows the commanded EE velocity exactly, obstacle updates and layer-2 cycles every 15 ms,
//! layer 1 re-solving as fast as it solves — its answer becomes available after its *measured*
//! solve time (capped by its 0.5 s timeout), so the horizons' real cost shows in the results.
//!
//! Modes: `ds` (the desired velocity modulated, no MPC), `l1` (layer 1's plan commands the
//! robot), `l2` (layer 2 against the task directly), `dual` (layer 2 tracks layer 1's latest
//! solution, DESIGN §8). Every MPC command is the model's first output `v_e,1` evaluated with
//! the *current* state (eq. 18), with a last-resort clamp to v_max that is counted.

use crate::alm::{Mbal, MbalSettings};
use crate::controller::{ObstacleSample, Plan, clamp_to_limit, nearest_obstacles, place_obstacles, plan_reference};
use crate::geometry::{capsule_contact, norm, qexp, qmul, qnormalise};
use crate::problem::{MpcProblem, NU, Weights, first_output};
use crate::scenario::VirtualObstacle;
use crate::solver::{Clock, Solver, SolverSettings, shifted};
use crate::sqp::Sqp;

/// Which controller commands the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// DS modulation of the desired velocity only.
    Ds,
    /// Layer 1 (MBAL) alone.
    L1,
    /// Layer 2 (SQP) alone, against the task.
    L2,
    /// Layer 2 tracking layer 1.
    Dual,
}

fn default_obstacles() -> usize {
    3
}

fn default_plan_join() -> f64 {
    crate::controller::DEFAULT_PLAN_JOIN_S
}

/// Experiment settings (thesis values by default).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExperimentSettings {
    /// Controller.
    pub mode: Mode,
    /// Layer 1 horizon.
    pub ph1: usize,
    /// Layer 2 horizon.
    pub ph2: usize,
    /// Layer 1 sample time T₁, s.
    pub t1_s: f64,
    /// Layer 2 period and sample time T₂, s (also the obstacle update period).
    pub t2_s: f64,
    /// Layer 1 timeout, s.
    pub l1_timeout_s: f64,
    /// Layer 2 timeout, s.
    pub l2_timeout_s: f64,
    /// Speed limit, m/s.
    pub v_max: f64,
    /// Angular input bound, rad/s.
    pub w_max: f64,
    /// How many of the nearest obstacles both layers and the modulation take at once (k; 1:
    /// the thesis' closest-only switching).
    #[serde(default = "default_obstacles")]
    pub obstacles: usize,
    /// Cost weights.
    pub weights: Weights,
    /// Layer 1's answers become available no sooner than this after its inputs, s (0: after
    /// its measured solve time). The thesis' measured ALM times (Table 6: 0.228 s at ph 10,
    /// 0.446 s at ph 50) reproduce its conditions with our solvers.
    pub l1_latency_s: f64,
    /// Layer 2 joins each new layer-1 plan over this long, s (dual mode; 0: at once).
    #[serde(default = "default_plan_join")]
    pub plan_join_s: f64,
}

impl Default for ExperimentSettings {
    fn default() -> Self {
        Self {
            mode: Mode::Dual,
            ph1: 10,
            ph2: 10,
            t1_s: 0.05,
            t2_s: 0.015,
            l1_timeout_s: 0.5,
            l2_timeout_s: 0.010,
            v_max: 0.25,
            w_max: crate::problem::DEFAULT_W_MAX,
            obstacles: default_obstacles(),
            weights: Weights::default(),
            l1_latency_s: 0.0,
            plan_join_s: default_plan_join(),
        }
    }
}

/// One 15 ms sample of the run.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TraceRow {
    /// Time, s.
    pub t_s: f64,
    /// EE position, m.
    pub p: [f64; 3],
    /// EE velocity, m/s.
    pub v: [f64; 3],
    /// Desired position, m.
    pub p_desired: [f64; 3],
    /// The nearest obstacle's centre, m (far away when there is none).
    pub p_obstacle: [f64; 3],
    /// Signed robot–obstacle distance, m.
    pub distance_m: f64,
    /// Instantaneous tracking cost `w_v‖v − v_d‖² + w_p‖p − p_d‖²`.
    pub cost: f64,
}

/// `metrics.json` of `aorta mpc experiment`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Metrics {
    /// RMS of the instantaneous tracking cost.
    pub c_rms: f64,
    /// RMS of ‖v − v_d‖, m/s.
    pub e_rms_v: f64,
    /// RMS of ‖p − p_d‖, m.
    pub e_rms_p: f64,
    /// Mean layer-1 solve time, s (0 when layer 1 does not run).
    pub dt_l1_mean_s: f64,
    /// Mean layer-2 solve time, s.
    pub dt_l2_mean_s: f64,
    /// p99 of the layer-2 solve time, s.
    pub dt_l2_p99_s: f64,
    /// Smallest signed distance, m.
    pub min_distance_m: f64,
    /// Largest EE speed, m/s.
    pub max_speed_mps: f64,
    /// Control periods with ‖v‖ above v_max (+1e-6).
    pub speed_violations: usize,
    /// Control periods with the capsules overlapping.
    pub collisions: usize,
    /// Layer-2 solves that hit their timeout.
    pub l2_timeouts: usize,
    /// Last-resort clamps to v_max.
    pub clamps: usize,
    /// Reversals of the avoidance: consecutive periods whose deviations from the task velocity
    /// (each above [`REVERSAL_MIN_M_S`]) point more than 90° apart — the robot pushed one way,
    /// then back.
    pub reversals: usize,
    /// RMS change of the command from one period to the next, m/s (chatter).
    pub command_change_rms_mps: f64,
}

/// Deviations from the task velocity below this do not count as an avoidance direction, m/s.
pub const REVERSAL_MIN_M_S: f64 = 0.005;

/// [`Metrics::reversals`] and [`Metrics::command_change_rms_mps`] of commands `v` against the
/// task velocity `task`.
fn reversals(v: &[[f64; 3]], task: [f64; 3]) -> (usize, f64) {
    let dev: Vec<[f64; 3]> = v.iter().map(|x| [0, 1, 2].map(|k| x[k] - task[k])).collect();
    let mut count = 0;
    let mut last: Option<[f64; 3]> = None;
    for d in &dev {
        if norm(*d) < REVERSAL_MIN_M_S {
            continue;
        }
        if let Some(l) = last
            && l[0] * d[0] + l[1] * d[1] + l[2] * d[2] < 0.0
        {
            count += 1;
        }
        last = Some(*d);
    }
    let changes: Vec<f64> = v.windows(2).map(|w| norm([0, 1, 2].map(|k| w[1][k] - w[0][k]))).collect();
    (count, rms(&changes))
}

/// A finished run.
#[derive(Clone, Debug)]
pub struct Run {
    /// Metrics.
    pub metrics: Metrics,
    /// Samples every T₂.
    pub trace: Vec<TraceRow>,
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// Where the obstacles are over time (the MPC takes the closest capsule, DESIGN §8).
pub trait Obstacles {
    /// Every capsule at `t_s`.
    fn at(&self, t_s: f64) -> Vec<ObstacleSample>;
}

impl Obstacles for crate::scenario::TwoHandedReach {
    fn at(&self, t_s: f64) -> Vec<ObstacleSample> {
        self.capsules_at(t_s)
            .into_iter()
            .map(|(capsule, position, velocity)| ObstacleSample { capsule, position, velocity })
            .collect()
    }
}

impl Obstacles for VirtualObstacle {
    fn at(&self, t_s: f64) -> Vec<ObstacleSample> {
        vec![ObstacleSample {
            capsule: self.obstacle_capsule(),
            position: self.obstacle_position(t_s),
            velocity: self.obstacle_velocity,
        }]
    }
}

/// The problem with the obstacles (nearest first) and the EE orientation of now.
fn placed(mut problem: MpcProblem, obstacles: &[ObstacleSample], q: [f64; 4], w_max: f64) -> MpcProblem {
    place_obstacles(&mut problem, obstacles);
    problem.state.q_ee = q;
    problem.w_max = Some(w_max);
    problem
}

/// Runs the task of `scenario` among `obstacles` for `duration_s`; `clock` (any monotonic
/// seconds) measures the solvers' real solve times.
pub fn run(
    scenario: &VirtualObstacle,
    obstacles: &dyn Obstacles,
    settings: &ExperimentSettings,
    clock: &dyn Clock,
) -> Run {
    let s = *settings;
    let dt_robot = 1e-3;
    let control_ticks = (s.t2_s / dt_robot).round().max(1.0) as usize;
    let total_ticks = (scenario.duration_s / dt_robot).round() as usize;
    let mut sqp = Sqp::new(SolverSettings { timeout_s: Some(s.l2_timeout_s), ..SolverSettings::default() });
    let mut mbal = Mbal::new(
        SolverSettings { timeout_s: Some(s.l1_timeout_s), ..SolverSettings::default() },
        MbalSettings::default(),
    );
    let mut p = scenario.ee_start;
    let mut q = [1.0, 0.0, 0.0, 0.0];
    let mut v_cmd = scenario.ee_velocity;
    let mut w_cmd = [0.0; 3];
    let mut trace = Vec::new();
    let (mut dt1, mut dt2) = (Vec::new(), Vec::new());
    let (mut l2_timeouts, mut clamps, mut violations, mut collisions) = (0, 0, 0, 0);
    let mut l2_warm: Option<Vec<f64>> = None;
    // Layer 1: the plan in use (solution, its start time) and the solve in flight (ready time).
    let mut l1_plan: Option<Plan> = None;
    let mut l1_pending: Option<(Plan, f64)> = None;
    // The k obstacles nearest the robot capsule, and the smallest surface distance of all.
    let nearest = |t: f64, p: [f64; 3], q: [f64; 4]| -> (Vec<ObstacleSample>, f64) {
        let all = obstacles.at(t);
        let distance = all
            .iter()
            .map(|o| {
                capsule_contact(&scenario.robot_capsule, p, q, &o.capsule, o.position, [1.0, 0.0, 0.0, 0.0]).distance
            })
            .fold(f64::INFINITY, f64::min);
        (nearest_obstacles(&scenario.robot_capsule, p, q, all, s.obstacles), distance)
    };
    let mut current = nearest(0.0, p, q).0;
    for tick in 0..=total_ticks {
        let t = tick as f64 * dt_robot;
        if matches!(s.mode, Mode::L1 | Mode::Dual) {
            if let Some((plan, ready)) = l1_pending.take() {
                if t >= ready {
                    l1_plan = Some(plan);
                } else {
                    l1_pending = Some((plan, ready));
                }
            }
            if l1_pending.is_none() {
                let problem = placed(scenario.problem(t, p, s.ph1, s.t1_s, s.v_max, s.weights), &current, q, s.w_max);
                let warm =
                    l1_plan.as_ref().map(|pl| shifted(&pl.solution.u, ((t - pl.start_s) / s.t1_s).floor() as usize));
                let (sol, took) = mbal.solve_timed(&problem, warm.as_deref(), clock);
                let took = took.min(s.l1_timeout_s);
                dt1.push(took);
                let plan = Plan { solution: sol, start_s: t, t1_s: s.t1_s, solve_time_s: took };
                l1_pending = Some((plan, t + took.max(s.l1_latency_s)));
            }
        }
        if tick % control_ticks == 0 {
            let (now, distance) = nearest(t, p, q);
            current = now;
            let here = placed(scenario.problem(t, p, 1, s.t2_s, s.v_max, s.weights), &current, q, s.w_max);
            let u: Vec<f64> = match s.mode {
                Mode::Ds => {
                    vec![scenario.ee_velocity[0], scenario.ee_velocity[1], scenario.ee_velocity[2], 0.0, 0.0, 0.0]
                }
                Mode::L1 => match &l1_plan {
                    Some(plan) => {
                        let i = (((t - plan.start_s) / s.t1_s).floor() as usize).min(s.ph1 - 1);
                        plan.solution.u[NU * i..NU * i + NU].to_vec()
                    }
                    None => vec![0.0; NU],
                },
                Mode::L2 | Mode::Dual => {
                    let mut problem =
                        placed(scenario.problem(t, p, s.ph2, s.t2_s, s.v_max, s.weights), &current, q, s.w_max);
                    if let (Mode::Dual, Some(plan)) = (s.mode, &l1_plan) {
                        problem.reference =
                            plan_reference(plan, t, p, s.t2_s, s.ph2, Some((v_cmd, w_cmd)), s.plan_join_s);
                    }
                    let (sol, took) = sqp.solve_timed(&problem, l2_warm.as_deref(), clock);
                    dt2.push(took);
                    if sol.status.is_timeout() {
                        l2_timeouts += 1;
                    }
                    l2_warm = Some(shifted(&sol.u, 1));
                    sol.u[..NU].to_vec()
                }
            };
            let mut command = first_output(&here, &u);
            w_cmd = [u[3], u[4], u[5]];
            if !matches!(s.mode, Mode::Ds) {
                let (limited, counted) = clamp_to_limit(command, s.v_max);
                command = limited;
                clamps += usize::from(counted);
            }
            v_cmd = command;
            let pd = scenario.desired_position(t);
            let ev = [0, 1, 2].map(|k| v_cmd[k] - scenario.ee_velocity[k]);
            let ep = [0, 1, 2].map(|k| p[k] - pd[k]);
            let cost = s.weights.w_v * norm(ev).powi(2) + s.weights.w_p * norm(ep).powi(2);
            violations += usize::from(norm(v_cmd) > s.v_max + 1e-6);
            collisions += usize::from(distance < 0.0);
            trace.push(TraceRow {
                t_s: t,
                p,
                v: v_cmd,
                p_desired: pd,
                p_obstacle: current.first().map_or([1e3; 3], |o| o.position),
                distance_m: distance,
                cost,
            });
        }
        // The 1 kHz robot follows the commanded twist.
        for k in 0..3 {
            p[k] += v_cmd[k] * dt_robot;
        }
        q = qnormalise(qmul(qexp(w_cmd, dt_robot), q));
    }
    let mut sorted = dt2.clone();
    sorted.sort_by(f64::total_cmp);
    let p99 = aorta_runtime::percentile(&sorted, 0.99).unwrap_or(0.0);
    let ev: Vec<f64> = trace.iter().map(|r| norm([0, 1, 2].map(|k| r.v[k] - scenario.ee_velocity[k]))).collect();
    let ep: Vec<f64> = trace.iter().map(|r| norm([0, 1, 2].map(|k| r.p[k] - r.p_desired[k]))).collect();
    let costs: Vec<f64> = trace.iter().map(|r| r.cost).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let commands: Vec<[f64; 3]> = trace.iter().map(|r| r.v).collect();
    let (reversals, command_change_rms_mps) = reversals(&commands, scenario.ee_velocity);
    let metrics = Metrics {
        c_rms: rms(&costs),
        e_rms_v: rms(&ev),
        e_rms_p: rms(&ep),
        dt_l1_mean_s: mean(&dt1),
        dt_l2_mean_s: mean(&dt2),
        dt_l2_p99_s: p99,
        min_distance_m: trace.iter().map(|r| r.distance_m).fold(f64::INFINITY, f64::min),
        max_speed_mps: trace.iter().map(|r| norm(r.v)).fold(0.0, f64::max),
        speed_violations: violations,
        collisions,
        l2_timeouts,
        clamps,
        reversals,
        command_change_rms_mps,
    };
    Run { metrics, trace }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quick(mode: Mode, ph: usize) -> Metrics {
        let scenario = VirtualObstacle { duration_s: 4.0, ..VirtualObstacle::default() };
        let settings = ExperimentSettings { mode, ph1: ph, ph2: ph, ..ExperimentSettings::default() };
        let start = std::time::Instant::now();
        let clock = move || start.elapsed().as_secs_f64();
        run(&scenario, &scenario, &settings, &clock).metrics
    }

    #[test]
    fn ds_alone_exceeds_the_limit_and_the_mpc_modes_respect_it() {
        let ds = quick(Mode::Ds, 5);
        assert!(ds.max_speed_mps > 0.25, "DS alone: max speed {}", ds.max_speed_mps);
        for mode in [Mode::L2, Mode::Dual] {
            let m = quick(mode, 5);
            assert_eq!(m.speed_violations, 0, "{mode:?}: {m:?}");
            assert!(m.max_speed_mps <= 0.25 + 1e-9);
        }
        // The dual layer at the thesis' horizons keeps the capsules apart.
        let dual = quick(Mode::Dual, 10);
        assert_eq!(dual.collisions, 0, "{dual:?}");
        assert!(dual.min_distance_m > 0.0);
    }

    #[test]
    fn reversals_count_direction_flips_of_the_avoidance_only() {
        let task = [0.04, 0.0, 0.0];
        let side = |y: f64| [0.04, y, 0.0];
        // Out to +y, back through the task velocity (ignored), to −y, and +y again: two flips.
        let v = [side(0.02), side(0.001), side(-0.03), side(-0.01), side(0.02)];
        assert_eq!(reversals(&v, task).0, 2);
        assert_eq!(reversals(&[task; 5], task), (0, 0.0));
    }

    #[test]
    fn both_hands_are_avoided_with_k_3() {
        let hands = crate::scenario::TwoHandedReach::default();
        let scenario = VirtualObstacle { duration_s: hands.duration_s() + 0.5, ..VirtualObstacle::default() };
        let settings = ExperimentSettings { mode: Mode::Ds, ..ExperimentSettings::default() };
        let m = run(&scenario, &hands, &settings, &|| 0.0).metrics;
        assert_eq!(m.collisions, 0, "{m:?}");
        let closest_only = run(&scenario, &hands, &ExperimentSettings { obstacles: 1, ..settings }, &|| 0.0).metrics;
        // Closest-only switching between the hands chatters; composing them does not.
        assert!(m.command_change_rms_mps < 0.5 * closest_only.command_change_rms_mps, "{m:?} vs {closest_only:?}");
    }

    #[test]
    fn joining_plans_keeps_the_dual_layer_with_k_3_as_smooth_as_closest_only() {
        let hands = crate::scenario::TwoHandedReach::default();
        let scenario = VirtualObstacle { duration_s: hands.duration_s() + 0.5, ..VirtualObstacle::default() };
        // Layer 1's answers after a fixed 15 ms (a clock that does not move): deterministic.
        let settings = ExperimentSettings { mode: Mode::Dual, l1_latency_s: 0.015, ..ExperimentSettings::default() };
        let k3 = run(&scenario, &hands, &settings, &|| 0.0).metrics;
        let k1 = run(&scenario, &hands, &ExperimentSettings { obstacles: 1, ..settings }, &|| 0.0).metrics;
        let at_once = run(&scenario, &hands, &ExperimentSettings { plan_join_s: 0.0, ..settings }, &|| 0.0).metrics;
        assert_eq!(k3.collisions + k1.collisions + at_once.collisions, 0, "{k3:?} {k1:?} {at_once:?}");
        // Following every plan at once, k = 3 chatters 43 % more than k = 1 (its successive plans
        // differ more); joined, within a quarter of it (7 %) and without more reversals.
        assert!(k3.command_change_rms_mps < 0.75 * at_once.command_change_rms_mps, "{k3:?} vs {at_once:?}");
        assert!(k3.command_change_rms_mps < 1.25 * k1.command_change_rms_mps, "k = 3 {k3:?} vs k = 1 {k1:?}");
        assert!(k3.reversals <= k1.reversals, "k = 3 {k3:?} vs k = 1 {k1:?}");
    }
}
