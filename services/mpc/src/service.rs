//! The `aorta mpc` process: the dual-layer controller of [`crate::controller`] on live messages
//! and the speed-and-separation monitor.
//!
//! * Inputs: `robot/state` (the equilibrium the twist moves and the TCP the capsule sits at),
//!   `humans/capsules`, `planner/reference`.
//! * Every T₂ (15 ms): `mpc/safety` (closest capsule and points, S_p, v_max, EE speed, clamps)
//!   and `robot/cmd/twist` — layer 2's modulated first input, or **zero velocity** when there is
//!   no fresh reference, no fresh human data, no fresh robot state, or v_max is 0; nothing under
//!   a latched e-stop. `mpc/diag` (10 Hz) says which, with both layers' solve times.
//! * Layer 1 runs on its own thread on each new set of inputs, as fast as it solves (timeout
//!   0.5 s); layer 2 uses its latest plan while it is fresh.
//! * `command_twist = false` runs the monitor only (a cell whose planner drives the robot's
//!   impedance targets directly).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use aorta_proto::{Topic, v1};
use aorta_runtime::{ConfigError, Node, RuntimeError, ServiceConfig, Shutdown};

use crate::controller::{
    ControlInputs, ControlSettings, InputAges, Layer1, Layer2, Plan, ReferenceSample, Standstill, TimedReference,
    capsule_at_tcp, closest_obstacle, gate,
};
use crate::geometry::Capsule;
use crate::monitor::{TrackedCapsule, assess};
use crate::solver::Solution;
use crate::ssm::SeparationSettings;

/// Liveliness name of this service (`alive/mpc`).
pub const NAME: &str = "mpc";

/// Settings of the `[service]` table.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Command `robot/cmd/twist` (false: the speed-and-separation monitor only).
    pub command_twist: bool,
    /// `mpc/diag` rate, Hz.
    pub diag_rate_hz: f64,
    /// Human data older than this are stale (speed limit zero, zero velocity), s.
    pub human_timeout_s: f64,
    /// Robot state older than this is not used, s.
    pub robot_timeout_s: f64,
    /// The robot's capsule in the TCP frame (probe and holder along −z), m.
    pub robot_capsule: Capsule,
    /// ISO/TS 15066 protective separation distance parameters.
    pub separation: SeparationSettings,
    /// The dual-layer controller.
    pub control: ControlSettings,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            command_twist: true,
            diag_rate_hz: 10.0,
            human_timeout_s: 0.2,
            robot_timeout_s: 0.1,
            robot_capsule: Capsule { a: [0.0; 3], b: [0.0, 0.0, -0.15], radius: 0.04 },
            separation: SeparationSettings::default(),
            control: ControlSettings::default(),
        }
    }
}

impl Settings {
    /// Checks every setting; errors name the key.
    pub fn validate(&self) -> Result<(), String> {
        for (key, v, lo, hi) in [
            ("service.diag_rate_hz", self.diag_rate_hz, 0.1, 100.0),
            ("service.human_timeout_s", self.human_timeout_s, 0.01, 10.0),
            ("service.robot_timeout_s", self.robot_timeout_s, 0.01, 10.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(format!("{key} = {v} must be within [{lo}, {hi}]"));
            }
        }
        self.robot_capsule.validate("service.robot_capsule")?;
        self.separation.validate().map_err(|e| format!("service.{e}"))?;
        self.control.validate().map_err(|e| format!("service.{e}"))
    }
}

fn arr3(v: &Option<v1::Vector3>) -> [f64; 3] {
    v.as_ref().map_or([0.0; 3], |v| [v.x, v.y, v.z])
}

/// The tracked capsules of a `humans/capsules` message (validated by the decoder).
pub fn tracked(m: &v1::HumanState) -> Vec<TrackedCapsule> {
    m.capsules
        .iter()
        .map(|c| {
            let pose = c.pose.as_ref();
            let q = pose.and_then(|p| p.orientation.as_ref()).map_or([1.0, 0.0, 0.0, 0.0], |q| [q.w, q.x, q.y, q.z]);
            TrackedCapsule {
                id: c.id,
                capsule: Capsule { a: arr3(&c.a), b: arr3(&c.b), radius: c.radius },
                position: pose.map_or([0.0; 3], |p| arr3(&p.position)),
                orientation: q,
                velocity: c.velocity.as_ref().map_or([0.0; 3], |t| arr3(&t.linear)),
            }
        })
        .collect()
}

/// The `mpc/safety` message for one robot state among the humans (`None` data: stale).
pub fn safety_status(
    s: &Settings,
    robot: &v1::RobotState,
    humans: Option<&v1::HumanState>,
    seq: u64,
    stamp_ns: u64,
) -> v1::SafetyStatus {
    let pose = robot.ee_pose.as_ref();
    let p = pose.map_or([0.0; 3], |p| arr3(&p.position));
    let q = pose.and_then(|p| p.orientation.as_ref()).map_or([1.0, 0.0, 0.0, 0.0], |q| [q.w, q.x, q.y, q.z]);
    let speed = crate::geometry::norm(robot.ee_twist.as_ref().map_or([0.0; 3], |t| arr3(&t.linear)));
    let capsules = humans.map(tracked).unwrap_or_default();
    let r = assess(&s.robot_capsule, p, q, speed, &capsules, humans.is_none(), &s.separation);
    let v3 = |a: [f64; 3]| Some(v1::Vector3 { x: a[0], y: a[1], z: a[2] });
    v1::SafetyStatus {
        header: Some(v1::Header { stamp_ns, seq, frame_id: "base".into() }),
        human_present: r.human_present,
        closest_capsule_id: r.closest_id,
        min_distance_m: if r.human_present { r.min_distance_m } else { 0.0 },
        closest_point_robot: v3(r.closest_point_robot),
        closest_point_human: v3(r.closest_point_human),
        protective_separation_m: r.protective_separation_m,
        speed_limit_m_s: r.speed_limit_m_s,
        ee_speed_m_s: speed.min(aorta_proto::validate::MAX_LINEAR_SPEED_M_S),
        clamp_count: 0,
    }
}

fn pose_of(p: Option<&v1::Pose>) -> ([f64; 3], [f64; 4]) {
    let q = p.and_then(|p| p.orientation.as_ref()).map_or([1.0, 0.0, 0.0, 0.0], |q| [q.w, q.x, q.y, q.z]);
    (p.map_or([0.0; 3], |p| arr3(&p.position)), q)
}

/// A `planner/reference` message as the controller's reference (validated by the decoder).
pub fn timed_reference(m: &v1::ReferenceTrajectory) -> TimedReference {
    TimedReference {
        start_s: m.header.as_ref().map_or(0.0, |h| h.stamp_ns as f64 * 1e-9),
        period_s: m.sample_period_s,
        samples: m
            .samples
            .iter()
            .map(|s| {
                let t = s.twist.as_ref();
                ReferenceSample {
                    p: pose_of(s.pose.as_ref()).0,
                    v: t.map_or([0.0; 3], |t| arr3(&t.linear)),
                    w: t.map_or([0.0; 3], |t| arr3(&t.angular)),
                }
            })
            .collect(),
    }
}

/// The controller's inputs from the latest messages: the pose twists move is the robot's
/// equilibrium (its TCP when the driver does not report one); the capsule sits at the TCP.
pub fn control_inputs(
    s: &Settings,
    now_s: f64,
    robot: &v1::RobotState,
    humans: &[TrackedCapsule],
    reference: &v1::ReferenceTrajectory,
    v_max: f64,
) -> ControlInputs {
    let (p_tcp, q_tcp) = pose_of(robot.ee_pose.as_ref());
    let (p, q) = pose_of(robot.equilibrium_pose.as_ref().or(robot.ee_pose.as_ref()));
    let robot_capsule = capsule_at_tcp(&s.robot_capsule, p, q, p_tcp, q_tcp);
    ControlInputs {
        now_s,
        p,
        q,
        robot_capsule,
        obstacle: closest_obstacle(&robot_capsule, p, q, humans),
        v_max,
        reference: timed_reference(reference),
    }
}

fn age_s(h: Option<&v1::Header>, now_ns: u64) -> Option<f64> {
    h.map(|h| now_ns.saturating_sub(h.stamp_ns) as f64 * 1e-9)
}

fn layer(layer: u32, sol: Option<&Solution>, solve_time_s: f64, timeouts: u64) -> v1::LayerDiagnostics {
    v1::LayerDiagnostics {
        layer,
        solve_time_s: solve_time_s.clamp(0.0, 60.0),
        iterations: sol.map_or(0, |s| s.iterations as u32),
        cost: sol.map_or(0.0, |s| s.cost.clamp(0.0, 1e12)),
        max_violation: sol.map_or(0.0, |s| s.max_violation.clamp(0.0, 1e3)),
        timeouts,
        status: sol.map_or("idle", |s| s.status.as_str()).into(),
    }
}

/// What layer 1's thread shares with the control loop.
#[derive(Default)]
struct Shared {
    /// The latest inputs and their generation.
    inputs: Mutex<Option<(u64, ControlInputs)>>,
    /// Layer 1's latest plan.
    plan: Mutex<Option<Arc<Plan>>>,
    /// Layer 1's timeouts so far.
    l1_timeouts: Mutex<u64>,
    stop: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Layer 1: plans on each new generation of inputs until `stop`.
fn layer1_thread(settings: ControlSettings, shared: Arc<Shared>) {
    let mut l1 = Layer1::new(settings);
    let start = Instant::now();
    let clock = move || start.elapsed().as_secs_f64();
    let mut done = 0u64;
    while !shared.stop.load(Ordering::Relaxed) {
        let job = lock(&shared.inputs).as_ref().filter(|(g, _)| *g != done).map(|(g, i)| (*g, i.clone()));
        let Some((generation, inputs)) = job else {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        done = generation;
        let plan = l1.plan(&inputs, &clock);
        *lock(&shared.plan) = Some(Arc::new(plan));
        *lock(&shared.l1_timeouts) = l1.timeouts;
    }
}

fn twist(seq: u64, stamp_ns: u64, linear: [f64; 3], angular: [f64; 3]) -> v1::TwistCommand {
    let v3 = |a: [f64; 3]| Some(v1::Vector3 { x: a[0], y: a[1], z: a[2] });
    v1::TwistCommand {
        header: Some(v1::Header { stamp_ns, seq, frame_id: "base".into() }),
        twist: Some(v1::Twist { linear: v3(linear), angular: v3(angular) }),
        source: NAME.into(),
    }
}

/// Runs the service until `shutdown`.
pub async fn run(config: ServiceConfig<Settings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    let s = config.service.clone();
    s.validate().map_err(|e| RuntimeError::Config(ConfigError::Invalid(e)))?;
    let node = Node::start(NAME, &config, shutdown.clone()).await?;
    let (_robot_sub, robot) = node.subscribe_latest::<v1::RobotState>(Topic::RobotState).await?;
    let (_humans_sub, humans) = node.subscribe_latest::<v1::HumanState>(Topic::HumanCapsules).await?;
    let (_reference_sub, reference) =
        node.subscribe_latest::<v1::ReferenceTrajectory>(Topic::ReferenceTrajectory).await?;
    let safety = node.publisher::<v1::SafetyStatus>(Topic::SafetyStatus).await?;
    let diag = node.publisher::<v1::MpcDiagnostics>(Topic::MpcDiagnostics).await?;
    let twists = node.publisher::<v1::TwistCommand>(Topic::TwistCommand).await?;
    let shared = Arc::new(Shared::default());
    let layer1 = {
        let shared = shared.clone();
        let control = s.control;
        std::thread::Builder::new()
            .name("mpc-layer1".into())
            .spawn(move || layer1_thread(control, shared))
            .map_err(|e| RuntimeError::Config(ConfigError::Invalid(format!("cannot start layer 1: {e}"))))?
    };
    tracing::info!(command_twist = s.command_twist, t2_s = s.control.t2_s, "mpc ready");
    let mut l2 = Layer2::new(s.control);
    let start = Instant::now();
    let clock = move || start.elapsed().as_secs_f64();
    let mut tick = tokio::time::interval(Duration::from_secs_f64(s.control.t2_s));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let diag_every = (1.0 / (s.diag_rate_hz * s.control.t2_s)).round().max(1.0) as u64;
    let (mut seq, mut generation, mut twists_published, mut zero_commands, mut failures) =
        (0u64, 0u64, 0u64, 0u64, 0u64);
    let mut last: Option<(Solution, f64)> = None;
    let mut reason: Option<Standstill> = None;
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            _ = tick.tick() => {}
        }
        seq += 1;
        let now_ns = aorta_runtime::now_ns();
        let now_s = now_ns as f64 * 1e-9;
        let state = robot.borrow().clone();
        let people = humans.borrow().clone();
        let planned = reference.borrow().clone();
        let ages = InputAges {
            robot_s: state.as_ref().and_then(|r| age_s(r.header.as_ref(), now_ns)),
            humans_s: people.as_ref().and_then(|h| age_s(h.header.as_ref(), now_ns)),
            reference_s: planned.as_ref().and_then(|r| age_s(r.header.as_ref(), now_ns)),
        };
        let humans_fresh = ages.humans_s.is_some_and(|a| a <= s.human_timeout_s);
        let robot_fresh = ages.robot_s.is_some_and(|a| a <= s.robot_timeout_s);
        let monitored = state
            .as_ref()
            .filter(|_| robot_fresh)
            .map(|r| safety_status(&s, r, people.as_ref().filter(|_| humans_fresh), seq, now_ns));
        let v_max = monitored.as_ref().map_or(0.0, |m| m.speed_limit_m_s);
        let estop = state.as_ref().is_some_and(|r| r.mode == v1::RobotMode::Estop as i32);
        let verdict = gate(ages, estop, v_max, s.robot_timeout_s, s.human_timeout_s, &s.control);
        let command = match (&verdict, &state, &planned) {
            (Ok(()), Some(r), Some(p)) => {
                let tracked_humans = people.as_ref().map(tracked).unwrap_or_default();
                let inputs = control_inputs(&s, now_s, r, &tracked_humans, p, v_max);
                generation += 1;
                *lock(&shared.inputs) = Some((generation, inputs.clone()));
                let plan = lock(&shared.plan).clone();
                let mut solve = || l2.command(&inputs, plan.as_deref(), &clock);
                // ~1 ms of solver: tell a multi-threaded runtime to move its other tasks away.
                let c = match tokio::runtime::Handle::current().runtime_flavor() {
                    tokio::runtime::RuntimeFlavor::MultiThread => tokio::task::block_in_place(solve),
                    _ => solve(),
                };
                let out = (c.linear, c.angular);
                last = Some((c.solution, c.solve_time_s));
                Some(out)
            }
            _ => {
                l2.reset();
                *lock(&shared.inputs) = None;
                None
            }
        };
        let why = verdict.err();
        if why.as_ref().map(std::mem::discriminant) != reason.as_ref().map(std::mem::discriminant) {
            match &why {
                Some(r) => tracing::info!(reason = %r, "zero velocity"),
                None => tracing::info!("commanding the robot"),
            }
        }
        reason = why;
        if s.command_twist {
            let out = match (command, &reason) {
                (Some((linear, angular)), _) => Some(twist(seq, now_ns, linear, angular)),
                (None, Some(r)) if r.sends_zero() => {
                    zero_commands += 1;
                    Some(twist(seq, now_ns, [0.0; 3], [0.0; 3]))
                }
                _ => None,
            };
            if let Some(t) = out {
                match twists.put(&t).await {
                    Ok(()) => twists_published += 1,
                    Err(e) => {
                        failures += 1;
                        tracing::warn!(failures, "twist publish failed: {e}");
                    }
                }
            }
        }
        if let Some(mut m) = monitored {
            m.clamp_count = l2.clamps;
            if let Err(e) = safety.put(&m).await {
                failures += 1;
                tracing::warn!(failures, "safety publish failed: {e}");
            }
        }
        if seq.is_multiple_of(diag_every) {
            let plan = lock(&shared.plan).clone();
            let l1_timeouts = *lock(&shared.l1_timeouts);
            let msg = v1::MpcDiagnostics {
                header: Some(v1::Header { stamp_ns: now_ns, seq, frame_id: String::new() }),
                layers: vec![
                    layer(
                        1,
                        plan.as_ref().map(|p| &p.solution),
                        plan.as_ref().map_or(0.0, |p| p.solve_time_s),
                        l1_timeouts,
                    ),
                    layer(2, last.as_ref().map(|l| &l.0), last.as_ref().map_or(0.0, |l| l.1), l2.timeouts),
                ],
                clamp_count: l2.clamps,
                commanding: reason.is_none() && s.command_twist,
                reason: match (&reason, s.command_twist) {
                    (_, false) => "monitor only (command_twist = false)".into(),
                    (Some(r), true) => r.to_string(),
                    (None, true) => String::new(),
                },
                zero_commands,
                twists_published,
            };
            if let Err(e) = diag.put(&msg).await {
                failures += 1;
                tracing::warn!(failures, "diag publish failed: {e}");
            }
        }
    }
    shared.stop.store(true, Ordering::Relaxed);
    if layer1.join().is_err() {
        tracing::error!("layer 1 thread panicked");
    }
    node.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use aorta_proto::validate::Validate;

    #[test]
    fn safety_messages_validate_and_stale_humans_stop_the_robot() {
        let s = Settings::default();
        s.validate().unwrap();
        let robot = v1::RobotState {
            header: Some(v1::Header { stamp_ns: 1, seq: 1, frame_id: "base".into() }),
            ee_pose: Some(v1::Pose {
                position: Some(v1::Vector3 { x: 0.5, y: 0.0, z: 0.3 }),
                orientation: Some(v1::Quaternion { w: 1.0, x: 0.0, y: 0.0, z: 0.0 }),
            }),
            ..Default::default()
        };
        let scenario = sphere_ahead();
        let msg = safety_status(&s, &robot, Some(&scenario), 1, 2);
        msg.validate().unwrap();
        assert!(msg.human_present && msg.closest_capsule_id == 3);
        assert!((msg.min_distance_m - (0.3 - 0.04 - 0.05)).abs() < 1e-9, "{}", msg.min_distance_m);
        assert_eq!(msg.speed_limit_m_s, s.separation.v_cap_mps, "21 cm away: the cap");
        let stale = safety_status(&s, &robot, None, 2, 3);
        stale.validate().unwrap();
        assert!(!stale.human_present && stale.speed_limit_m_s == 0.0);
        let bad = Settings { diag_rate_hz: 0.0, ..Settings::default() };
        assert!(bad.validate().unwrap_err().contains("service.diag_rate_hz"));
        let mut bad = Settings::default();
        bad.control.t2_s = f64::NAN;
        assert!(bad.validate().unwrap_err().contains("service.control.t2_s"));
    }

    #[test]
    fn inputs_move_the_equilibrium_and_place_the_capsule_at_the_tcp() {
        let s = Settings::default();
        let pose = |z| {
            Some(v1::Pose {
                position: Some(v1::Vector3 { x: 0.5, y: 0.0, z }),
                orientation: Some(v1::Quaternion { w: 1.0, x: 0.0, y: 0.0, z: 0.0 }),
            })
        };
        // Pressing: the equilibrium 2 cm below the TCP.
        let mut robot = v1::RobotState { ee_pose: pose(0.30), equilibrium_pose: pose(0.28), ..Default::default() };
        let reference = v1::ReferenceTrajectory {
            header: Some(v1::Header { stamp_ns: 2_000_000_000, seq: 1, frame_id: "base".into() }),
            sample_period_s: 0.1,
            samples: vec![
                v1::TrajectorySample {
                    pose: pose(0.28),
                    twist: Some(v1::Twist {
                        linear: Some(v1::Vector3 { x: 0.0, y: 0.0, z: -0.02 }),
                        angular: Some(v1::Vector3 { x: 0.0, y: 0.1, z: 0.0 }),
                    }),
                },
                v1::TrajectorySample { pose: pose(0.278), twist: None },
            ],
        };
        let humans = tracked(&sphere_ahead());
        let i = control_inputs(&s, 2.05, &robot, &humans, &reference, 0.2);
        assert_eq!(i.p, [0.5, 0.0, 0.28], "the twist moves the equilibrium");
        assert!((i.robot_capsule.a[2] - 0.02).abs() < 1e-12 && (i.robot_capsule.b[2] + 0.13).abs() < 1e-12);
        let r = i.reference.at(2.05);
        assert!((r.p[2] - 0.279).abs() < 1e-12 && r.v == [0.0, 0.0, -0.02] && r.w == [0.0, 0.1, 0.0], "{r:?}");
        assert!(i.obstacle.is_some_and(|o| o.position == [0.8, 0.0, 0.3]) && i.v_max == 0.2);
        // A driver without an equilibrium (the C shim): the TCP.
        robot.equilibrium_pose = None;
        let i = control_inputs(&s, 2.05, &robot, &[], &reference, 0.2);
        assert_eq!(i.p, [0.5, 0.0, 0.30]);
        assert_eq!(i.robot_capsule, s.robot_capsule);
        assert!(i.obstacle.is_none());
    }

    /// A sphere of 5 cm radius 0.3 m ahead of the probe along x.
    fn sphere_ahead() -> v1::HumanState {
        let v = |x, y, z| Some(v1::Vector3 { x, y, z });
        v1::HumanState {
            header: Some(v1::Header { stamp_ns: 1, seq: 1, frame_id: "world".into() }),
            capsules: vec![v1::Capsule {
                id: 3,
                pose: Some(v1::Pose {
                    position: v(0.8, 0.0, 0.3),
                    orientation: Some(v1::Quaternion { w: 1.0, x: 0.0, y: 0.0, z: 0.0 }),
                }),
                a: v(0.0, 0.0, 0.0),
                b: v(0.0, 0.0, 0.0),
                radius: 0.05,
                velocity: Some(v1::Twist { linear: v(-0.25, 0.0, 0.0), angular: v(0.0, 0.0, 0.0) }),
            }],
        }
    }
}
