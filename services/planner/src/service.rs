//! The `aorta planner` process: the exam of [`crate::exam`] on zenoh.
//!
//! * `exam/command` (queryable): start / abort / resume, answered with the exam id or a clear
//!   refusal (an exam is already running, the e-stop is latched, no robot state, bad pseudonym).
//! * Inputs: `robot/state`, `perception/aorta`, `estop` and `us/frame` (the best frame for the
//!   record; subscribed only while refining and measuring). A robot or perception outage pauses
//!   the exam — and so does a robot holding on its twist watchdog while the MPC moves the probe
//!   (the MPC's twists stopped); it resumes when they are back, and is aborted (probe retracted)
//!   if they stay away longer than `pause_timeout_s`. Any other robot hold aborts the exam,
//!   naming the fault.
//! * Outputs with `motion = "mpc"` (the default, DESIGN §2): `planner/reference` (10 Hz), a
//!   straight line at ≤ 2 cm/s from the robot's impedance equilibrium to the exam's target, which
//!   the MPC turns into twists — kept up after the exam until the probe has retracted; and
//!   `robot/cmd/impedance` only when the force cap changes, at the robot's current equilibrium
//!   (the cap and stiffness change, the pose does not jump past the MPC's speed supervision).
//!   With `motion = "impedance"` (a cell without the MPC): each new target as an impedance
//!   target, and no reference.
//! * Also `planner/status` (5 Hz) and `exam/report` (once per exam).
//! * Every exam is in the SQLite file `database` from its start; exams left `running` by a
//!   planner that died are marked `interrupted` when the next one starts, which also publishes
//!   their `exam/report` (outcome aborted, reason "interrupted: …").
//! * The cell's liveliness tokens: an outage's pause and abort reasons name the service and say
//!   whether it is down (token gone) or alive but silent (frozen, overloaded, its link cut).

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use aorta_perception::segment::Measurement;
use aorta_proto::{Topic, v1};
use aorta_runtime::{ConfigError, Node, PendingQuery, RuntimeError, ServiceConfig, Shutdown};
use nalgebra::Isometry3;
use tokio::sync::watch;

use crate::classify::Classification;
use crate::exam::{AortaSample, Exam, ExamResult, Outcome, Phase, RobotSample, Transition};
use crate::reference::{arrived, reference_to};
use crate::settings::ExamSettings;
use crate::store::ExamStore;

/// Liveliness name of this service (`alive/planner`).
pub const NAME: &str = "planner";

/// Who moves the probe between the exam's targets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Motion {
    /// The MPC, from `planner/reference` (its twists move the robot's equilibrium).
    Mpc,
    /// The robot's impedance controller, from each target directly.
    Impedance,
}

/// Settings of the `[service]` table.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// The exam database (SQLite, WAL); its folder is created.
    pub database: String,
    /// Who moves the probe: `mpc` or `impedance`.
    pub motion: Motion,
    /// After an exam, the reference to its last target (the retraction) is kept up this long at
    /// most while the probe has not arrived, s (`motion = "mpc"`).
    pub final_reference_s: f64,
    /// `planner/status` rate, Hz.
    pub status_rate_hz: f64,
    /// `planner/reference` rate, Hz.
    pub reference_rate_hz: f64,
    /// Robot state older than this pauses the exam, s.
    pub robot_timeout_s: f64,
    /// No aorta measurement for this long while frames are wanted pauses the exam, s.
    pub perception_timeout_s: f64,
    /// A pause longer than this aborts the exam, s.
    pub pause_timeout_s: f64,
    /// The exam.
    pub exam: ExamSettings,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            database: ".aorta/exams.sqlite".into(),
            motion: Motion::Mpc,
            final_reference_s: 10.0,
            status_rate_hz: 5.0,
            reference_rate_hz: 10.0,
            robot_timeout_s: 0.5,
            perception_timeout_s: 1.5,
            pause_timeout_s: 60.0,
            exam: ExamSettings::default(),
        }
    }
}

impl Settings {
    /// Checks every setting; errors name the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.database.trim().is_empty() {
            return Err("service.database must name a file".into());
        }
        for (key, v, lo, hi) in [
            ("service.status_rate_hz", self.status_rate_hz, 0.1, 100.0),
            ("service.reference_rate_hz", self.reference_rate_hz, 0.1, 200.0),
            ("service.robot_timeout_s", self.robot_timeout_s, 0.02, 10.0),
            ("service.perception_timeout_s", self.perception_timeout_s, 0.1, 30.0),
            ("service.pause_timeout_s", self.pause_timeout_s, 1.0, 3600.0),
            ("service.final_reference_s", self.final_reference_s, 0.0, 600.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(format!("{key} = {v} must be within [{lo}, {hi}]"));
            }
        }
        self.exam.validate().map_err(|e| format!("service.exam: {e}"))
    }
}

/// Seconds since the epoch of a wire stamp.
fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

fn now_s() -> f64 {
    secs(aorta_runtime::now_ns())
}

fn header(seq: u64, frame: &str) -> Option<v1::Header> {
    Some(v1::Header { stamp_ns: aorta_runtime::now_ns(), seq, frame_id: frame.into() })
}

/// The wire state of a phase.
pub fn exam_state(phase: Phase) -> v1::ExamState {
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

/// The `exam/report` message of a finished exam.
pub fn report(id: &str, pseudonym: &str, r: &ExamResult, started_ns: u64, finished_ns: u64) -> v1::ExamReport {
    let outcome = match r.outcome {
        Outcome::Measured => v1::ExamOutcome::Measured,
        Outcome::NotFound => v1::ExamOutcome::NotFound,
        Outcome::Aborted => v1::ExamOutcome::Aborted,
    };
    let max_at = r.max_diameter_offset_mm.unwrap_or(0.0);
    v1::ExamReport {
        header: header(1, "base"),
        exam_id: id.into(),
        patient_pseudonym: pseudonym.into(),
        outcome: outcome as i32,
        reason: r.failure.clone().unwrap_or_default(),
        mec_diameter_mm: r.mec_diameter_mm.unwrap_or(0.0),
        ellipse_minor_mm: r.minor_diameter_mm.unwrap_or(0.0),
        classification: classification(r.classification) as i32,
        recommendation: r.classification.map(|c| c.recommendation().to_owned()).unwrap_or_default(),
        final_pose: r.measurement_pose.as_ref().and_then(aorta_robot::wire::to_pose),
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
                ellipse_minor_mm: s.diameter_minor_mm,
            })
            .collect(),
        max_diameter_mm: r.max_diameter_mm.unwrap_or(0.0),
        max_diameter_position_mm: max_at,
    }
}

/// The `exam/report` of an exam a planner that died left running (found at the next start), so
/// that whoever watches reports learns how it ended.
fn interrupted_report(e: &crate::store::ExamRecord) -> v1::ExamReport {
    let started_ns = u64::try_from(e.started_ns).unwrap_or(0);
    v1::ExamReport {
        header: header(1, "base"),
        exam_id: e.id.clone(),
        patient_pseudonym: e.pseudonym.clone(),
        outcome: v1::ExamOutcome::Aborted as i32,
        reason: "interrupted: the planner stopped during the exam (found running at its restart)".into(),
        started_ns,
        finished_ns: e.finished_ns.and_then(|t| u64::try_from(t).ok()).unwrap_or(started_ns).max(started_ns),
        ..Default::default()
    }
}

/// The input whose outage paused an exam.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Outage {
    Robot,
    Perception,
    /// The robot holds on its twist watchdog: the MPC's twists stopped (`motion = "mpc"`).
    Twists,
}

impl Outage {
    /// The service behind the input.
    fn service(self) -> &'static str {
        match self {
            Outage::Robot => "robot",
            Outage::Perception => "perception",
            Outage::Twists => "mpc",
        }
    }

    /// What happened, naming the service: down (its liveliness token is gone) or alive but silent.
    fn explain(self, alive: bool) -> String {
        let service = self.service();
        match (self, alive) {
            (Outage::Robot, false) => "the robot service is down (its liveliness token is gone)".into(),
            (Outage::Robot, true) => "robot state stale: the robot service is alive but silent".into(),
            (Outage::Perception, false) => "the perception service is down (its liveliness token is gone)".into(),
            (Outage::Perception, true) => "no aorta measurements: the perception service is alive but silent".into(),
            (Outage::Twists, false) => {
                format!("the {service} service is down: the robot holds without fresh twists")
            }
            (Outage::Twists, true) => format!("the robot holds: no fresh twist from the {service} service"),
        }
    }
}

/// One running exam and what the service tracks around it.
struct Running {
    id: String,
    pseudonym: String,
    exam: Exam,
    started_ns: u64,
    commanded_seq: u64,
    /// Force cap last sent to the robot (`motion = "mpc"`), N.
    commanded_cap_n: Option<f64>,
    last_robot_seq: u64,
    /// When frames were last wanted-and-missing checks began, s.
    frames_wanted_since: Option<f64>,
    last_measurement_s: f64,
    /// When an outage paused the exam, which input it was and why (for the abort's reason).
    paused_since: Option<(f64, Outage, String)>,
    /// The last frame measured while measuring, with its measurement (encoded once, at the end).
    best: Option<(v1::UltrasoundFrame, v1::AortaMeasurement)>,
}

/// What the service holds between ticks.
struct Planner {
    settings: Settings,
    store: ExamStore,
    running: Option<Running>,
    robot: tokio::sync::watch::Receiver<Option<v1::RobotState>>,
    estop: tokio::sync::watch::Receiver<Option<v1::EStop>>,
    frame: tokio::sync::watch::Receiver<Option<v1::UltrasoundFrame>>,
    last_measurement: Option<v1::AortaMeasurement>,
    store_errors: u64,
    /// After an exam: its last target and until when its reference is kept up, s.
    parking: Option<(Isometry3<f64>, f64)>,
    /// The cell's services whose liveliness token is seen now.
    alive: watch::Receiver<BTreeSet<String>>,
}

fn reply(accepted: bool, exam_id: &str, message: impl Into<String>) -> v1::ExamReply {
    v1::ExamReply { header: header(1, ""), accepted, exam_id: exam_id.into(), message: message.into() }
}

impl Planner {
    /// Whether the exam is where its best frame is taken (refining and measuring at the final
    /// pose), so the service subscribes to raw frames.
    fn wants_raw_frames(&self) -> bool {
        self.running.as_ref().is_some_and(|r| matches!(r.exam.phase(), Phase::Refining | Phase::Measuring))
    }

    fn fresh_robot(&self, now: f64) -> Option<v1::RobotState> {
        self.robot
            .borrow()
            .clone()
            .filter(|s| s.header.as_ref().is_some_and(|h| now - secs(h.stamp_ns) <= self.settings.robot_timeout_s))
    }

    fn estop_engaged(&self, robot: Option<&v1::RobotState>) -> bool {
        let latched = self.estop.borrow().as_ref().is_some_and(|e| e.engaged);
        latched || robot.is_some_and(|r| r.mode == v1::RobotMode::Estop as i32)
    }

    fn start(&mut self, s: &v1::StartExam, now: f64) -> v1::ExamReply {
        if let Some(r) = &self.running {
            return reply(false, &r.id, format!("exam {} is already running", r.id));
        }
        let robot = self.fresh_robot(now);
        let Some(robot) = robot else {
            return reply(false, "", "no fresh robot state: is the robot service running?");
        };
        if self.estop_engaged(Some(&robot)) {
            return reply(false, "", "e-stop engaged: reset it before starting an exam");
        }
        if !robot.faults.is_empty() {
            return reply(false, "", format!("the robot reports {} fault(s): clear them first", robot.faults.len()));
        }
        let mut settings = self.settings.exam.clone();
        if let Some(o) = &s.options {
            settings.sweep.enabled |= o.sweep;
            if o.sweep_length_mm > 0.0 {
                settings.sweep.length_mm = o.sweep_length_mm;
            }
            if o.sweep_step_mm > 0.0 {
                settings.sweep.step_mm = o.sweep_step_mm;
            }
        }
        let pose = aorta_robot::wire::pose(&robot.ee_pose);
        let exam = match Exam::new(settings.clone(), pose, now) {
            Ok(e) => e,
            Err(e) => return reply(false, "", e.to_string()),
        };
        let started_ns = aorta_runtime::now_ns();
        let id = format!("EX-{started_ns:x}");
        let config = serde_json::to_string(&settings).unwrap_or_default();
        if let Err(e) = self.store.begin(&id, &s.patient_pseudonym, started_ns as i64, &config) {
            self.store_errors += 1;
            return reply(false, "", format!("cannot record the exam, not starting it: {e}"));
        }
        tracing::info!(exam = %id, pseudonym = %s.patient_pseudonym, sweep = settings.sweep.enabled, "exam started");
        self.running = Some(Running {
            id: id.clone(),
            pseudonym: s.patient_pseudonym.clone(),
            exam,
            started_ns,
            commanded_seq: 0,
            commanded_cap_n: None,
            last_robot_seq: 0,
            frames_wanted_since: None,
            last_measurement_s: now,
            paused_since: None,
            best: None,
        });
        reply(true, &id, "exam started")
    }

    fn command(&mut self, c: &v1::ExamCommand, now: f64) -> v1::ExamReply {
        use v1::exam_command::Command;
        let who = if c.requested_by.is_empty() { "unknown" } else { c.requested_by.as_str() };
        match &c.command {
            Some(Command::Start(s)) => self.start(s, now),
            Some(Command::Abort(a)) => match self.running.as_mut() {
                Some(r) if a.exam_id.is_empty() || a.exam_id == r.id => {
                    let why = if a.reason.is_empty() {
                        format!("requested by {who}")
                    } else {
                        format!("{} ({who})", a.reason)
                    };
                    r.exam.abort(now, &why);
                    reply(true, &r.id, "aborting: releasing the force and retracting")
                }
                Some(r) => reply(false, &r.id, format!("exam {} is not running (running: {})", a.exam_id, r.id)),
                None => reply(false, &a.exam_id, "no exam is running"),
            },
            Some(Command::Resume(q)) => {
                let robot_ok = self.fresh_robot(now).is_some();
                match self.running.as_mut() {
                    Some(r) if (q.exam_id.is_empty() || q.exam_id == r.id) && r.exam.paused() => {
                        if !robot_ok {
                            return reply(false, &r.id, "the robot state is still stale");
                        }
                        r.exam.resume(now);
                        r.paused_since = None;
                        r.frames_wanted_since = None;
                        reply(true, &r.id, "resumed")
                    }
                    Some(r) => reply(false, &r.id, format!("exam {} is not paused", r.id)),
                    None => reply(false, &q.exam_id, "no exam is running"),
                }
            }
            None => reply(false, "", "empty command"),
        }
    }

    /// Feeds the latest inputs into the exam and handles outages; returns the events.
    fn step(&mut self, now: f64, measurements: Vec<v1::AortaMeasurement>) -> Vec<Transition> {
        let robot = self.fresh_robot(now);
        let estop = self.estop_engaged(robot.as_ref());
        let alive = self.alive.clone();
        let why = move |o: Outage| o.explain(alive.borrow().contains(o.service()));
        let s = &self.settings;
        let Some(r) = self.running.as_mut() else {
            if let Some(m) = measurements.into_iter().last() {
                self.last_measurement = Some(m);
            }
            return Vec::new();
        };
        if estop {
            r.exam.abort(now, "e-stop engaged");
        }
        if let Some(state) = &robot
            && let Some(h) = &state.header
            && h.seq != r.last_robot_seq
        {
            r.last_robot_seq = h.seq;
            if state.mode == v1::RobotMode::Hold as i32 && !r.exam.phase().finished() {
                let codes: Vec<&str> = state.faults.iter().map(|f| f.code.as_str()).collect();
                // A watchdog hold clears with the next twist: with the MPC moving the probe it is
                // an outage of the MPC (paused, resumed when its twists are back), not a fault.
                let watchdog_only = !codes.is_empty() && codes.iter().all(|c| *c == "watchdog");
                if s.motion == Motion::Mpc && watchdog_only {
                    if !r.exam.paused() {
                        let why = why(Outage::Twists);
                        r.exam.pause(now, &why);
                        r.paused_since = Some((now, Outage::Twists, why));
                    }
                } else {
                    r.exam.abort(now, &format!("the robot holds after a fault ({})", codes.join(", ")));
                }
            }
            let f = state.contact_wrench.as_ref().and_then(|w| w.force.as_ref());
            let force = f.map_or(0.0, |f| (f.x * f.x + f.y * f.y + f.z * f.z).sqrt());
            let v = state.ee_twist.as_ref().and_then(|t| t.linear.as_ref());
            let speed = v.map_or(0.0, |v| (v.x * v.x + v.y * v.y + v.z * v.z).sqrt());
            let w = state.ee_twist.as_ref().and_then(|t| t.angular.as_ref());
            let angular = w.map_or(0.0, |w| (w.x * w.x + w.y * w.y + w.z * w.z).sqrt());
            let pose = aorta_robot::wire::pose(&state.ee_pose);
            let sample = RobotSample {
                t_s: secs(h.stamp_ns),
                pose,
                speed_m_s: speed,
                angular_speed_rad_s: angular,
                contact_force_n: force,
            };
            r.exam.on_robot(&sample);
        }
        let measuring = r.exam.phase() == Phase::Measuring;
        for m in measurements {
            r.last_measurement_s = now;
            let stamp = m.header.as_ref().map_or(0, |h| h.stamp_ns);
            let p = |p: &Option<v1::Point2>| p.as_ref().map_or([0.0; 2], |p| [p.x, p.y]);
            let sample = AortaSample {
                t_s: secs(stamp),
                detected: m.detected,
                offset_mm: p(&m.offset_mm),
                mec_diameter_mm: m.mec_diameter_mm,
                minor_diameter_mm: m.ellipse_minor_mm,
            };
            r.exam.on_frame(&sample, now);
            if measuring && m.detected {
                // Only while measuring (≈ 1 s of frames): the frame is copied, not encoded.
                if let Some(f) = self.frame.borrow().as_ref() {
                    r.best = Some((f.clone(), m.clone()));
                }
            }
            self.last_measurement = Some(m);
        }
        // Outages: pause, resume when back, abort when away too long.
        let finished = r.exam.phase().finished();
        if r.exam.wants_frames() {
            let since = *r.frames_wanted_since.get_or_insert(now);
            let silent = now - r.last_measurement_s.max(since) > s.perception_timeout_s;
            if silent && !r.exam.paused() && !finished {
                let why = why(Outage::Perception);
                r.exam.pause(now, &why);
                r.paused_since = Some((now, Outage::Perception, why));
            }
        } else {
            r.frames_wanted_since = None;
        }
        if robot.is_none() && !r.exam.paused() && !finished {
            let why = why(Outage::Robot);
            r.exam.pause(now, &why);
            r.paused_since = Some((now, Outage::Robot, why));
        }
        if let Some((since, outage, reason)) = r.paused_since.clone() {
            let perception_back = now - r.last_measurement_s < s.perception_timeout_s;
            let twists_back = robot.as_ref().is_some_and(|x| x.mode != v1::RobotMode::Hold as i32);
            let back = match outage {
                Outage::Robot => true,
                Outage::Perception => perception_back,
                Outage::Twists => twists_back,
            };
            if robot.is_some() && back {
                r.exam.resume(now);
                r.paused_since = None;
                r.frames_wanted_since = None;
            } else if now - since > s.pause_timeout_s {
                r.exam.abort(now, &format!("{reason}, and it did not come back within {:.0} s", s.pause_timeout_s));
                r.paused_since = None;
            }
        }
        r.exam.poll(now);
        r.exam.take_events()
    }
}

/// The frame with the perception overlay, as PNG.
fn best_frame_png(f: &v1::UltrasoundFrame, m: &v1::AortaMeasurement) -> Option<Vec<u8>> {
    let (w, h) = (f.width as usize, f.height as usize);
    if f.pixels.len() != w * h {
        return None;
    }
    let p = |p: &Option<v1::Point2>| p.as_ref().map_or([0.0; 2], |p| [p.x, p.y]);
    let meas = Measurement {
        detected: m.detected,
        center_px: p(&m.center_px),
        center_mm: p(&m.center_mm),
        offset_mm: p(&m.offset_mm),
        diameter_mm: m.mec_diameter_mm,
        ellipse_major_mm: m.ellipse_major_mm,
        diameter_minor_mm: m.ellipse_minor_mm,
        ellipse_angle_rad: m.ellipse_angle_rad,
        confidence: m.confidence,
        area_px: 0.0,
    };
    let canvas = aorta_perception::overlay::preview(&f.pixels, w, h, f.mm_per_px, &meas);
    canvas.png().ok()
}

/// Runs the service until `shutdown`.
pub async fn run(config: ServiceConfig<Settings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    let settings = config.service.clone();
    settings.validate().map_err(|e| RuntimeError::Config(ConfigError::Invalid(e)))?;
    let path = PathBuf::from(&settings.database);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| {
            RuntimeError::Config(ConfigError::Invalid(format!("service.database = {}: {e}", path.display())))
        })?;
    }
    let store = ExamStore::open(&path).map_err(|e| {
        RuntimeError::Config(ConfigError::Invalid(format!("service.database = {}: {e}", path.display())))
    })?;
    let interrupted = store
        .recover(aorta_runtime::now_ns() as i64)
        .map_err(|e| RuntimeError::Config(ConfigError::Invalid(format!("service.database: {e}"))))?;
    for id in &interrupted {
        tracing::warn!(exam = %id, "exam found running at start: marked interrupted");
    }
    let mut interrupted: Vec<v1::ExamReport> =
        interrupted.iter().filter_map(|id| store.get(id).ok()).map(|e| interrupted_report(&e)).collect();
    let node = Node::start(NAME, &config, shutdown.clone()).await?;
    let (_robot_sub, robot) = node.subscribe_latest::<v1::RobotState>(Topic::RobotState).await?;
    let (_estop_sub, estop) = node.subscribe_latest::<v1::EStop>(Topic::EStop).await?;
    let (frame_tx, frame) = watch::channel(None);
    let frame_tx = Arc::new(frame_tx);
    let mut frame_sub = None;
    let mut frame_sub_failing = false;
    let (_meas_sub, mut measurements) =
        node.subscribe_queue::<v1::AortaMeasurement>(Topic::AortaMeasurement, 256).await?;
    let mut commands = node.queryable::<v1::ExamCommand, v1::ExamReply>(Topic::ExamCommand, 16).await?;
    let impedance = node.publisher::<v1::ImpedanceTarget>(Topic::ImpedanceTarget).await?;
    let reference = node.publisher::<v1::ReferenceTrajectory>(Topic::ReferenceTrajectory).await?;
    let status = node.publisher::<v1::ExamStatus>(Topic::ExamStatus).await?;
    let reports = node.publisher::<v1::ExamReport>(Topic::ExamReport).await?;
    let (_alive_watch, alive) = node.watch_alive().await?;
    tracing::info!(database = %path.display(), interrupted = interrupted.len(), "planner ready");

    let mut planner = Planner {
        settings,
        store,
        running: None,
        robot,
        estop,
        frame,
        last_measurement: None,
        store_errors: 0,
        parking: None,
        alive,
    };
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let status_every = (100.0 / planner.settings.status_rate_hz).round().max(1.0) as u64;
    let reference_every = (100.0 / planner.settings.reference_rate_hz).round().max(1.0) as u64;
    let mut ticks = 0u64;
    let mut seq = 0u64;
    let mut failures = 0u64;
    loop {
        let stopping = tokio::select! {
            _ = shutdown.wait() => true,
            Some(q) = commands.recv() => {
                answer(&mut planner, q).await;
                false
            }
            _ = tick.tick() => false,
        };
        if stopping && let Some(r) = planner.running.as_mut() {
            r.exam.abort(now_s(), "the planner is shutting down");
        }
        ticks += 1;
        // Reports of exams a dead planner left running, once this session's declarations have
        // reached the router (a put in the first moments of a session can precede them).
        if ticks == 100 {
            for report in interrupted.drain(..) {
                if let Err(e) = reports.put(&report).await {
                    tracing::warn!(exam = %report.exam_id, "report of the interrupted exam: {e}");
                }
            }
        }
        let mut batch = Vec::new();
        while let Ok(m) = measurements.try_recv() {
            batch.push(m);
        }
        let now = now_s();
        let events = planner.step(now, batch);
        // Raw frames (30/s of ≈ 256 KiB) only while the best frame can be taken: subscribing all
        // the time loads the robot's link to the router with traffic nobody uses.
        if planner.wants_raw_frames() != frame_sub.is_some() {
            frame_sub = if frame_sub.is_some() {
                frame_tx.send_replace(None);
                None
            } else {
                let tx = frame_tx.clone();
                node.subscribe(Topic::UltrasoundFrame, move |m: v1::UltrasoundFrame| {
                    tx.send_replace(Some(m));
                })
                .await
                .inspect_err(|e| {
                    // Retried every tick: say so once per outage, not 100 times a second.
                    if !frame_sub_failing {
                        tracing::warn!("us/frame subscription failed (retrying every tick): {e}");
                    }
                })
                .ok()
            };
            frame_sub_failing = planner.wants_raw_frames() && frame_sub.is_none();
        }
        seq += 1;
        let mut out = Outputs { impedance: &impedance, reference: &reference, status: &status, reports: &reports, seq };
        if let Err(e) = publish(
            &mut planner,
            &mut out,
            &events,
            ticks.is_multiple_of(status_every),
            ticks.is_multiple_of(reference_every),
        )
        .await
        {
            failures += 1;
            tracing::warn!(failures, "publish failed: {e}");
        }
        if stopping {
            break;
        }
    }
    node.close().await;
    Ok(())
}

async fn answer(planner: &mut Planner, q: PendingQuery<v1::ExamCommand, v1::ExamReply>) {
    let rep = planner.command(&q.request, now_s());
    if !rep.accepted {
        tracing::info!(reason = %rep.message, "exam command refused");
    }
    if let Err(e) = q.reply(&rep).await {
        tracing::warn!("exam command reply failed: {e}");
    }
}

struct Outputs<'a> {
    impedance: &'a aorta_runtime::TypedPublisher<v1::ImpedanceTarget>,
    reference: &'a aorta_runtime::TypedPublisher<v1::ReferenceTrajectory>,
    status: &'a aorta_runtime::TypedPublisher<v1::ExamStatus>,
    reports: &'a aorta_runtime::TypedPublisher<v1::ExamReport>,
    seq: u64,
}

fn v3(x: f64, y: f64, z: f64) -> Option<v1::Vector3> {
    Some(v1::Vector3 { x, y, z })
}

/// The pose the robot's twists move: its equilibrium, else (a driver that does not report one)
/// its TCP.
fn equilibrium(r: &v1::RobotState) -> Isometry3<f64> {
    aorta_robot::wire::pose(if r.equilibrium_pose.is_some() { &r.equilibrium_pose } else { &r.ee_pose })
}

/// An impedance target at `pose` with the default stiffness and `force_cap_n`.
fn impedance_target(seq: u64, pose: &Isometry3<f64>, force_cap_n: f64) -> v1::ImpedanceTarget {
    let k = aorta_robot::control::Impedance::default();
    v1::ImpedanceTarget {
        header: header(seq, "base"),
        equilibrium_pose: aorta_robot::wire::to_pose(pose),
        translational_stiffness_n_per_m: v3(k.stiffness_n_per_m.x, k.stiffness_n_per_m.y, k.stiffness_n_per_m.z),
        rotational_stiffness_nm_per_rad: v3(
            k.rotational_stiffness_nm_per_rad,
            k.rotational_stiffness_nm_per_rad,
            k.rotational_stiffness_nm_per_rad,
        ),
        damping_ratio: k.damping_ratio,
        force_cap_n,
    }
}

async fn publish(
    planner: &mut Planner,
    out: &mut Outputs<'_>,
    events: &[Transition],
    status_due: bool,
    reference_due: bool,
) -> Result<(), RuntimeError> {
    let now = now_s();
    let robot = planner.fresh_robot(now);
    let mpc = planner.settings.motion == Motion::Mpc;
    let Some(r) = planner.running.as_mut() else {
        // After an exam: the reference to its last target until the probe is there (without robot
        // state, the target is kept until the robot is heard again).
        if let Some((target, until)) = planner.parking
            && let Some(at) = robot.as_ref().map(equilibrium)
        {
            if now > until || arrived(&at, &target) {
                planner.parking = None;
            } else if reference_due {
                out.reference.put(&reference_to(&at, &target, aorta_runtime::now_ns(), out.seq)).await?;
            }
        }
        if status_due {
            let idle = v1::ExamStatus {
                header: header(out.seq, ""),
                exam_id: String::new(),
                state: v1::ExamState::Idle as i32,
                level: 0,
                layer: 0,
                iteration: 0,
                cost: 0.0,
                elapsed_s: 0.0,
                message: "idle".into(),
            };
            out.status.put(&idle).await?;
        }
        return Ok(());
    };
    for e in events {
        tracing::info!(exam = %r.id, phase = ?e.phase, level = e.level, layer = e.layer, "{}", e.message);
        if let Err(err) = planner.store.transition(&r.id, (e.t_s * 1e9) as i64, e) {
            planner.store_errors += 1;
            tracing::error!(errors = planner.store_errors, "exam record: {err}");
        }
    }
    let target = *r.exam.target();
    if !mpc && target.seq != r.commanded_seq {
        r.commanded_seq = target.seq;
        out.impedance.put(&impedance_target(target.seq, &target.pose, target.force_cap_n)).await?;
    }
    if mpc && let Some(state) = robot.as_ref() {
        let at = equilibrium(state);
        if r.commanded_cap_n != Some(target.force_cap_n) {
            r.commanded_cap_n = Some(target.force_cap_n);
            r.commanded_seq += 1;
            out.impedance.put(&impedance_target(r.commanded_seq, &at, target.force_cap_n)).await?;
        }
        if reference_due {
            out.reference.put(&reference_to(&at, &target.pose, aorta_runtime::now_ns(), out.seq)).await?;
        }
    }
    let last = events.last().map(|e| e.message.clone());
    if status_due || last.is_some() {
        let msg = v1::ExamStatus {
            header: header(out.seq, ""),
            exam_id: r.id.clone(),
            state: exam_state(r.exam.phase()) as i32,
            level: r.exam.level(),
            layer: r.exam.layer(),
            iteration: r.exam.iteration() as u32,
            cost: r.exam.cost().max(0.0),
            elapsed_s: r.exam.elapsed_s(now),
            message: last.unwrap_or_default(),
        };
        out.status.put(&msg).await?;
    }
    if let Some(result) = r.exam.result().cloned() {
        let finished_ns = aorta_runtime::now_ns();
        let png = r.best.as_ref().and_then(|(f, m)| best_frame_png(f, m));
        if let Err(e) = planner.store.finish(&r.id, finished_ns as i64, &result, png.as_deref()) {
            planner.store_errors += 1;
            tracing::error!(errors = planner.store_errors, "exam record: {e}");
        }
        let msg = report(&r.id, &r.pseudonym, &result, r.started_ns, finished_ns);
        tracing::info!(exam = %r.id, outcome = ?result.outcome, minor_mm = ?result.minor_diameter_mm, "exam finished");
        out.reports.put(&msg).await?;
        if mpc {
            planner.parking = Some((target.pose, now + planner.settings.final_reference_s));
        }
        planner.running = None;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use aorta_proto::validate::Validate;
    use tokio::sync::watch;

    struct Rig {
        planner: Planner,
        robot: watch::Sender<Option<v1::RobotState>>,
        estop: watch::Sender<Option<v1::EStop>>,
        _frame: watch::Sender<Option<v1::UltrasoundFrame>>,
        alive: watch::Sender<BTreeSet<String>>,
    }

    fn rig() -> Rig {
        let (robot, robot_rx) = watch::channel(None);
        let (estop, estop_rx) = watch::channel(None);
        let (frame, frame_rx) = watch::channel(None);
        let every = ["robot", "perception", "mpc", "planner"].map(String::from).into_iter().collect();
        let (alive, alive_rx) = watch::channel(every);
        let planner = Planner {
            settings: Settings { pause_timeout_s: 5.0, ..Settings::default() },
            store: ExamStore::in_memory().unwrap(),
            running: None,
            robot: robot_rx,
            estop: estop_rx,
            frame: frame_rx,
            last_measurement: None,
            store_errors: 0,
            parking: None,
            alive: alive_rx,
        };
        Rig { planner, robot, estop, _frame: frame, alive }
    }

    /// A robot state stamped `t_s`, pressing 3 N on the skin.
    fn state(t_s: f64, seq: u64, mode: v1::RobotMode) -> v1::RobotState {
        v1::RobotState {
            header: Some(v1::Header { stamp_ns: (t_s * 1e9) as u64, seq, frame_id: "base".into() }),
            ee_pose: aorta_robot::wire::to_pose(&Isometry3::translation(0.55, 0.0, 0.25)),
            contact_wrench: Some(v1::Wrench { force: Some(v1::Vector3 { x: 0.0, y: 0.0, z: 3.0 }), torque: None }),
            mode: mode as i32,
            ..Default::default()
        }
    }

    fn start_cmd(pseudonym: &str) -> v1::ExamCommand {
        v1::ExamCommand {
            header: header(1, ""),
            requested_by: "test".into(),
            command: Some(v1::exam_command::Command::Start(v1::StartExam {
                patient_pseudonym: pseudonym.into(),
                options: None,
            })),
        }
    }

    #[test]
    fn refusals_outages_and_the_e_stop() {
        let mut r = rig();
        let t0 = now_s();
        let refused = r.planner.command(&start_cmd("P1"), t0);
        assert!(!refused.accepted && refused.message.contains("no fresh robot state"), "{refused:?}");
        r.estop.send_replace(Some(v1::EStop {
            header: header(1, ""),
            engaged: true,
            source: "t".into(),
            reason: "x".into(),
        }));
        r.robot.send_replace(Some(state(t0, 1, v1::RobotMode::Impedance)));
        let refused = r.planner.command(&start_cmd("P1"), t0);
        assert!(!refused.accepted && refused.message.contains("e-stop"), "{refused:?}");
        r.estop.send_replace(None);
        let ok = r.planner.command(&start_cmd("P1"), t0);
        assert!(ok.accepted, "{ok:?}");
        let again = r.planner.command(&start_cmd("P2"), t0);
        assert!(!again.accepted && again.message.contains("already running"));
        r.planner.step(t0 + 0.01, Vec::new());
        assert!(r.planner.running.as_ref().is_some_and(|x| !x.exam.approaching()), "3 N: in contact");

        // The robot falls silent (frozen: its token is still seen): paused, naming it; back:
        // resumed; gone (its token too) for longer than the timeout: aborted, naming it.
        let events = r.planner.step(t0 + 1.0, Vec::new());
        assert!(r.planner.running.as_ref().unwrap().exam.paused());
        assert!(events.iter().any(|e| e.message.contains("the robot service is alive but silent")), "{events:?}");
        r.robot.send_replace(Some(state(t0 + 1.5, 2, v1::RobotMode::Impedance)));
        let events = r.planner.step(t0 + 1.5, Vec::new());
        assert!(events.iter().any(|e| e.message == "resumed"), "{events:?}");
        r.alive.send_modify(|a| {
            a.remove("robot");
        });
        let events = r.planner.step(t0 + 3.0, Vec::new());
        assert!(r.planner.running.as_ref().unwrap().exam.paused());
        assert!(events.iter().any(|e| e.message.contains("the robot service is down")), "{events:?}");
        let events = r.planner.step(t0 + 9.0, Vec::new());
        assert!(
            events.iter().any(|e| e.phase == Phase::Aborted
                && e.message.contains("the robot service is down")
                && e.message.contains("did not come back")),
            "{events:?}"
        );
        r.alive.send_modify(|a| {
            a.insert("robot".into());
        });

        // A watchdog hold (the MPC's twists stopped) pauses the exam until twists are back;
        // any other hold aborts it, naming the fault.
        r.planner.running = None;
        let t = now_s();
        r.robot.send_replace(Some(state(t, 10, v1::RobotMode::Twist)));
        assert!(r.planner.command(&start_cmd("P4"), t).accepted);
        r.planner.step(t, Vec::new());
        let hold = |seq, code: &str| {
            let mut m = state(t, seq, v1::RobotMode::Hold);
            m.faults = vec![v1::RobotFault { code: code.into(), message: String::new() }];
            m
        };
        r.alive.send_modify(|a| {
            a.remove("mpc");
        });
        r.robot.send_replace(Some(hold(11, "watchdog")));
        let events = r.planner.step(t + 0.01, Vec::new());
        assert!(r.planner.running.as_ref().unwrap().exam.paused(), "{events:?}");
        assert!(events.iter().any(|e| e.message.contains("the mpc service is down")), "{events:?}");
        r.robot.send_replace(Some(state(t + 0.02, 12, v1::RobotMode::Twist)));
        let events = r.planner.step(t + 0.02, Vec::new());
        assert!(events.iter().any(|e| e.message == "resumed"), "{events:?}");
        r.robot.send_replace(Some(hold(13, "force_cap")));
        let events = r.planner.step(t + 0.03, Vec::new());
        assert!(events.iter().any(|e| e.phase == Phase::Aborted && e.message.contains("force_cap")), "{events:?}");

        // An e-stop during an exam aborts it.
        r.planner.running = None;
        r.robot.send_replace(Some(state(now_s(), 3, v1::RobotMode::Impedance)));
        let t = now_s();
        assert!(r.planner.command(&start_cmd("P3"), t).accepted);
        r.robot.send_replace(Some(state(t, 4, v1::RobotMode::Estop)));
        let events = r.planner.step(t, Vec::new());
        assert!(events.iter().any(|e| e.phase == Phase::Aborted && e.message.contains("e-stop")), "{events:?}");
        // Every exam is in the store from its start.
        assert_eq!(r.planner.store.list().unwrap().len(), 3);
    }

    #[test]
    fn settings_are_checked_and_reports_validate() {
        Settings::default().validate().unwrap();
        let bad = Settings { robot_timeout_s: 0.0, ..Settings::default() };
        assert!(bad.validate().unwrap_err().contains("service.robot_timeout_s"));
        let mut bad = Settings::default();
        bad.exam.grid.layers = 0;
        assert!(bad.validate().unwrap_err().contains("grid.layers"));
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 1.0).unwrap();
        exam.abort(2.0, "test");
        let msg = report("EX-1", "P017", exam.result().unwrap(), 1_000, 2_000);
        msg.validate().unwrap();
        assert_eq!(msg.outcome, v1::ExamOutcome::Aborted as i32);
    }
}
