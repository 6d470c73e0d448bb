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
//! * `us/settings`: the imaging depth, focus, gain and frequency of [`crate::imaging`] — the
//!   start settings with each exam, a re-centring depth once the aorta is found; measurements
//!   count only once their frames acknowledge the request (`settings_seq`).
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

use aorta_proto::{Topic, v1};
use aorta_runtime::{ConfigError, Node, PendingQuery, RuntimeError, ServiceConfig, Shutdown, TypedPublisher};
use tokio::sync::watch;

use crate::imaging::ImagingSettings;
use crate::reference::straight_line;
pub use crate::runner::Motion;
use crate::runner::{Due, Finished, Runner, RunnerSettings, Step};
use crate::settings::ExamSettings;
use crate::store::ExamStore;
use crate::wire;

/// Liveliness name of this service (`alive/planner`).
pub const NAME: &str = "planner";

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
    /// The scanner settings the exams command (`[service.imaging]`).
    pub imaging: ImagingSettings,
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
            imaging: ImagingSettings::default(),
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
        self.imaging.validate().map_err(|e| format!("service.{e}"))?;
        self.exam.validate().map_err(|e| format!("service.exam: {e}"))
    }

    /// What the exam loop runs with.
    pub fn runner(&self) -> RunnerSettings {
        RunnerSettings {
            motion: self.motion,
            final_reference_s: self.final_reference_s,
            perception_timeout_s: self.perception_timeout_s,
            pause_timeout_s: self.pause_timeout_s,
            imaging: self.imaging.clone(),
            exam: self.exam.clone(),
        }
    }
}

fn now_s() -> f64 {
    wire::secs(aorta_runtime::now_ns())
}

/// Draws the best frame with its measurement as PNG for the exam record. The binary that runs
/// the service chooses it (the perception overlay), so the planner does not depend on perception.
pub type FramePicture = fn(&v1::UltrasoundFrame, &v1::AortaMeasurement) -> Option<Vec<u8>>;

/// What the service keeps with each running exam.
struct Record {
    id: String,
    pseudonym: String,
    started_ns: u64,
    /// The last frame measured while measuring, with its measurement (encoded once, at the end).
    best: Option<(v1::UltrasoundFrame, v1::AortaMeasurement)>,
}

/// What the service holds between ticks.
struct Planner {
    settings: Settings,
    store: ExamStore,
    runner: Runner<Record>,
    robot: watch::Receiver<Option<v1::RobotState>>,
    estop: watch::Receiver<Option<v1::EStop>>,
    frame: watch::Receiver<Option<v1::UltrasoundFrame>>,
    store_errors: u64,
    /// The cell's services whose liveliness token is seen now.
    alive: watch::Receiver<BTreeSet<String>>,
    picture: FramePicture,
}

fn reply(accepted: bool, exam_id: &str, message: impl Into<String>) -> v1::ExamReply {
    wire::reply(accepted, exam_id, message, aorta_runtime::now_ns())
}

impl Planner {
    fn fresh_robot(&self, now: f64) -> Option<v1::RobotState> {
        let timeout_s = self.settings.robot_timeout_s;
        self.robot
            .borrow()
            .clone()
            .filter(|s| s.header.as_ref().is_some_and(|h| now - wire::secs(h.stamp_ns) <= timeout_s))
    }

    fn estop_latched(&self) -> bool {
        self.estop.borrow().as_ref().is_some_and(|e| e.engaged)
    }

    fn start(&mut self, s: &v1::StartExam, now: f64) -> v1::ExamReply {
        if let Some(r) = self.runner.tag() {
            return reply(false, &r.id, format!("exam {} is already running", r.id));
        }
        let robot = self.fresh_robot(now).map(|r| wire::robot_input(&r));
        let options = wire::start_options(s.options.as_ref());
        let exam = match self.runner.prepare(&options, robot.as_ref(), self.estop_latched(), now) {
            Ok(e) => e,
            Err(why) => return reply(false, "", why),
        };
        let started_ns = aorta_runtime::now_ns();
        let id = format!("EX-{started_ns:x}");
        let config = serde_json::to_string(exam.settings()).unwrap_or_default();
        if let Err(e) = self.store.begin(&id, &s.patient_pseudonym, started_ns as i64, &config) {
            self.store_errors += 1;
            return reply(false, "", format!("cannot record the exam, not starting it: {e}"));
        }
        let sweep = exam.settings().sweep.enabled;
        tracing::info!(exam = %id, pseudonym = %s.patient_pseudonym, sweep, "exam started");
        let record = Record { id: id.clone(), pseudonym: s.patient_pseudonym.clone(), started_ns, best: None };
        self.runner.begin(record, exam, now);
        reply(true, &id, "exam started")
    }

    fn command(&mut self, c: &v1::ExamCommand, now: f64) -> v1::ExamReply {
        use v1::exam_command::Command;
        let who = if c.requested_by.is_empty() { "unknown" } else { c.requested_by.as_str() };
        let running = self.runner.tag().map(|r| r.id.clone());
        match (&c.command, running) {
            (Some(Command::Start(s)), _) => self.start(s, now),
            (Some(Command::Abort(a)), Some(id)) if a.exam_id.is_empty() || a.exam_id == id => {
                let why =
                    if a.reason.is_empty() { format!("requested by {who}") } else { format!("{} ({who})", a.reason) };
                self.runner.abort(now, &why);
                reply(true, &id, "aborting: releasing the force and retracting")
            }
            (Some(Command::Abort(a)), Some(id)) => {
                reply(false, &id, format!("exam {} is not running (running: {id})", a.exam_id))
            }
            (Some(Command::Abort(a)), None) => reply(false, &a.exam_id, "no exam is running"),
            (Some(Command::Resume(q)), Some(id)) => {
                let paused = self.runner.exam().is_some_and(|e| e.paused());
                if !(paused && (q.exam_id.is_empty() || q.exam_id == id)) {
                    return reply(false, &id, format!("exam {id} is not paused"));
                }
                let robot_fresh = self.fresh_robot(now).is_some();
                match self.runner.resume(now, robot_fresh) {
                    Ok(()) => reply(true, &id, "resumed"),
                    Err(why) => reply(false, &id, why),
                }
            }
            (Some(Command::Resume(q)), None) => reply(false, &q.exam_id, "no exam is running"),
            (None, _) => reply(false, "", "empty command"),
        }
    }

    /// Feeds the latest inputs into the exam loop ([`Runner::sense`], then [`Runner::tick`]).
    fn step(&mut self, now: f64, measurements: Vec<v1::AortaMeasurement>, due: Due) -> Step<Record> {
        let robot = self.fresh_robot(now).map(|r| wire::robot_input(&r));
        let alive = self.alive.borrow().clone();
        self.runner.sense(now, robot.as_ref(), self.estop_latched(), &alive);
        let samples: Vec<_> = measurements.iter().map(wire::measured).collect();
        let mut step = self.runner.tick(now, &samples, &alive, due);
        if let Some(m) = step.best.and_then(|i| measurements.get(i))
            && let Some(frame) = self.frame.borrow().as_ref()
        {
            // Only while measuring (≈ 1 s of frames): the frame is copied, not encoded.
            let record = match step.finished.as_mut() {
                Some(f) => Some(&mut f.tag),
                None => self.runner.tag_mut(),
            };
            if let Some(record) = record {
                record.best = Some((frame.clone(), m.clone()));
            }
        }
        step
    }

    /// Records the exam's events and result.
    fn record(&mut self, step: &Step<Record>) {
        let id = step.finished.as_ref().map(|f| &f.tag.id).or(self.runner.tag().map(|r| &r.id));
        let Some(id) = id else { return };
        for e in &step.events {
            tracing::info!(exam = %id, phase = ?e.phase, level = e.level, layer = e.layer, "{}", e.message);
            if let Err(err) = self.store.transition(id, (e.t_s * 1e9) as i64, e) {
                self.store_errors += 1;
                tracing::error!(errors = self.store_errors, "exam record: {err}");
            }
        }
    }
}

/// Runs the service until `shutdown`; `picture` draws the best frame of each exam's record.
pub async fn run(
    config: ServiceConfig<Settings>,
    shutdown: Shutdown,
    picture: FramePicture,
) -> Result<(), RuntimeError> {
    let settings = config.service.clone();
    settings.validate().map_err(|e| RuntimeError::Config(ConfigError::Invalid(e)))?;
    let (store, mut interrupted) = open_store(&settings.database)?;
    let node = Node::start(NAME, &config, shutdown.clone()).await?;
    let (_robot_sub, robot) = node.subscribe_latest::<v1::RobotState>(Topic::RobotState).await?;
    let (_estop_sub, estop) = node.subscribe_latest::<v1::EStop>(Topic::EStop).await?;
    let (frame_tx, frame) = watch::channel(None);
    let mut frames = FrameSubscription { tx: Arc::new(frame_tx), sub: None, failing: false };
    let (_meas_sub, mut measurements) =
        node.subscribe_queue::<v1::AortaMeasurement>(Topic::AortaMeasurement, 256).await?;
    let mut commands = node.queryable::<v1::ExamCommand, v1::ExamReply>(Topic::ExamCommand, 16).await?;
    let out = Outputs {
        impedance: node.publisher(Topic::ImpedanceTarget).await?,
        reference: node.publisher(Topic::ReferenceTrajectory).await?,
        status: node.publisher(Topic::ExamStatus).await?,
        reports: node.publisher(Topic::ExamReport).await?,
        scanner: node.publisher(Topic::ScannerSettings).await?,
    };
    let (_alive_watch, alive) = node.watch_alive().await?;
    tracing::info!(database = %settings.database, interrupted = interrupted.len(), "planner ready");

    let runner = Runner::new(settings.runner());
    let status_every = (100.0 / settings.status_rate_hz).round().max(1.0) as u64;
    let reference_every = (100.0 / settings.reference_rate_hz).round().max(1.0) as u64;
    let mut planner = Planner { settings, store, runner, robot, estop, frame, store_errors: 0, alive, picture };
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let (mut ticks, mut failures) = (0u64, 0u64);
    loop {
        let stopping = tokio::select! {
            _ = shutdown.wait() => true,
            Some(q) = commands.recv() => {
                answer(&mut planner, q).await;
                false
            }
            _ = tick.tick() => false,
        };
        if stopping {
            planner.runner.abort(now_s(), "the planner is shutting down");
        }
        ticks += 1;
        // Reports of exams a dead planner left running, once this session's declarations have
        // reached the router (a put in the first moments of a session can precede them).
        if ticks == 100 {
            for report in interrupted.drain(..) {
                if let Err(e) = out.reports.put(&report).await {
                    tracing::warn!(exam = %report.exam_id, "report of the interrupted exam: {e}");
                }
            }
        }
        let mut batch = Vec::new();
        while let Ok(m) = measurements.try_recv() {
            batch.push(m);
        }
        let step = planner.step(now_s(), batch, Due { reference: ticks.is_multiple_of(reference_every) });
        planner.record(&step);
        frames.follow(&node, planner.runner.wants_best_frame()).await;
        if let Err(e) = publish(&mut planner, &out, step, ticks, ticks.is_multiple_of(status_every)).await {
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

/// Opens the exam database (creating its folder) and marks the exams a planner that died left
/// running as interrupted; returns their reports.
fn open_store(database: &str) -> Result<(ExamStore, Vec<v1::ExamReport>), RuntimeError> {
    let path = PathBuf::from(database);
    let invalid = |e: String| RuntimeError::Config(ConfigError::Invalid(format!("service.database = {database}: {e}")));
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| invalid(e.to_string()))?;
    }
    let store = ExamStore::open(&path).map_err(|e| invalid(e.to_string()))?;
    let now_ns = aorta_runtime::now_ns();
    let interrupted = store.recover(now_ns as i64).map_err(|e| invalid(e.to_string()))?;
    for id in &interrupted {
        tracing::warn!(exam = %id, "exam found running at start: marked interrupted");
    }
    let reports =
        interrupted.iter().filter_map(|id| store.get(id).ok()).map(|e| wire::interrupted_report(&e, now_ns)).collect();
    Ok((store, reports))
}

/// Raw frames (30/s of ≈ 256 KiB) only while the best frame can be taken: subscribing all the
/// time loads the robot's link to the router with traffic nobody uses.
struct FrameSubscription {
    tx: Arc<watch::Sender<Option<v1::UltrasoundFrame>>>,
    sub: Option<aorta_runtime::Subscription>,
    failing: bool,
}

impl FrameSubscription {
    async fn follow(&mut self, node: &Node, wanted: bool) {
        if wanted == self.sub.is_some() {
            return;
        }
        if !wanted {
            self.sub = None;
            self.tx.send_replace(None);
            return;
        }
        let tx = self.tx.clone();
        let sub = node.subscribe(Topic::UltrasoundFrame, move |m: v1::UltrasoundFrame| {
            tx.send_replace(Some(m));
        });
        match sub.await {
            Ok(s) => {
                self.sub = Some(s);
                self.failing = false;
            }
            Err(e) => {
                // Retried every tick: say so once per outage, not 100 times a second.
                if !self.failing {
                    tracing::warn!("us/frame subscription failed (retrying every tick): {e}");
                }
                self.failing = true;
            }
        }
    }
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

struct Outputs {
    impedance: TypedPublisher<v1::ImpedanceTarget>,
    reference: TypedPublisher<v1::ReferenceTrajectory>,
    status: TypedPublisher<v1::ExamStatus>,
    reports: TypedPublisher<v1::ExamReport>,
    scanner: TypedPublisher<v1::ScannerSettings>,
}

/// Sends what the exam loop asked for, the status, and the report of an exam that ended.
async fn publish(
    planner: &mut Planner,
    out: &Outputs,
    step: Step<Record>,
    seq: u64,
    status_due: bool,
) -> Result<(), RuntimeError> {
    let now_ns = aorta_runtime::now_ns();
    if let Some(c) = &step.impedance {
        out.impedance.put(&wire::impedance_target(c, now_ns)).await?;
    }
    if let Some(r) = &step.reference {
        out.reference.put(&wire::reference(&straight_line(&r.from, &r.to), now_ns, seq)).await?;
    }
    if let Some(r) = &step.scanner {
        tracing::info!(
            seq = r.seq,
            depth_mm = r.depth_mm,
            focal_depth_mm = r.focal_depth_mm,
            "scanner settings requested"
        );
        out.scanner.put(&wire::scanner_settings(r, now_ns)).await?;
    }
    let last = step.events.last().map(|e| e.message.clone());
    if status_due || last.is_some() {
        let running = match &step.finished {
            Some(f) => Some((f.tag.id.as_str(), &f.exam)),
            None => planner.runner.tag().map(|r| r.id.as_str()).zip(planner.runner.exam()),
        };
        out.status.put(&wire::status(running, last.unwrap_or_default(), seq, now_ns)).await?;
    }
    let Some(Finished { tag, result, .. }) = step.finished else { return Ok(()) };
    let png = tag.best.as_ref().and_then(|(f, m)| (planner.picture)(f, m));
    if let Err(e) = planner.store.finish(&tag.id, now_ns as i64, &result, png.as_deref()) {
        planner.store_errors += 1;
        tracing::error!(errors = planner.store_errors, "exam record: {e}");
    }
    let msg = wire::report(&tag.id, &tag.pseudonym, &result, tag.started_ns, now_ns);
    tracing::info!(exam = %tag.id, outcome = ?result.outcome, minor_mm = ?result.minor_diameter_mm, "exam finished");
    out.reports.put(&msg).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exam::Phase;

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
        let settings = Settings { pause_timeout_s: 5.0, ..Settings::default() };
        let planner = Planner {
            runner: Runner::new(settings.runner()),
            settings,
            store: ExamStore::in_memory().unwrap(),
            robot: robot_rx,
            estop: estop_rx,
            frame: frame_rx,
            store_errors: 0,
            alive: alive_rx,
            picture: |_, _| None,
        };
        Rig { planner, robot, estop, _frame: frame, alive }
    }

    /// A robot state stamped `t_s`, pressing 3 N on the skin.
    fn state(t_s: f64, seq: u64, mode: v1::RobotMode) -> v1::RobotState {
        v1::RobotState {
            header: wire::header(seq, "base", (t_s * 1e9) as u64),
            ee_pose: aorta_proto::geometry::to_pose(&nalgebra::Isometry3::translation(0.55, 0.0, 0.25)),
            contact_wrench: Some(v1::Wrench { force: Some(v1::Vector3 { x: 0.0, y: 0.0, z: 3.0 }), torque: None }),
            mode: mode as i32,
            ..Default::default()
        }
    }

    fn start_cmd(pseudonym: &str) -> v1::ExamCommand {
        v1::ExamCommand {
            header: wire::header(1, "", 1),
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
            header: wire::header(1, "", 1),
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
        r.planner.step(t0 + 0.01, Vec::new(), Due::default());
        assert!(r.planner.runner.exam().is_some_and(|x| !x.approaching()), "3 N: in contact");

        // The robot falls silent (frozen: its token is still seen): paused, naming it; back:
        // resumed; gone (its token too) for longer than the timeout: aborted, naming it.
        let events = r.planner.step(t0 + 1.0, Vec::new(), Due::default()).events;
        assert!(r.planner.runner.exam().unwrap().paused());
        assert!(events.iter().any(|e| e.message.contains("the robot service is alive but silent")), "{events:?}");
        r.robot.send_replace(Some(state(t0 + 1.5, 2, v1::RobotMode::Impedance)));
        let events = r.planner.step(t0 + 1.5, Vec::new(), Due::default()).events;
        assert!(events.iter().any(|e| e.message == "resumed"), "{events:?}");
        r.alive.send_modify(|a| {
            a.remove("robot");
        });
        let events = r.planner.step(t0 + 3.0, Vec::new(), Due::default()).events;
        assert!(r.planner.runner.exam().unwrap().paused());
        assert!(events.iter().any(|e| e.message.contains("the robot service is down")), "{events:?}");
        let events = r.planner.step(t0 + 9.0, Vec::new(), Due::default()).events;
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
        assert!(r.planner.runner.exam().is_none(), "the aborted exam ended");
        let t = now_s();
        r.robot.send_replace(Some(state(t, 10, v1::RobotMode::Twist)));
        assert!(r.planner.command(&start_cmd("P4"), t).accepted);
        r.planner.step(t, Vec::new(), Due::default());
        let hold = |seq, code: &str| {
            let mut m = state(t, seq, v1::RobotMode::Hold);
            m.faults = vec![v1::RobotFault { code: code.into(), message: String::new() }];
            m
        };
        r.alive.send_modify(|a| {
            a.remove("mpc");
        });
        r.robot.send_replace(Some(hold(11, "watchdog")));
        let events = r.planner.step(t + 0.01, Vec::new(), Due::default()).events;
        assert!(r.planner.runner.exam().unwrap().paused(), "{events:?}");
        assert!(events.iter().any(|e| e.message.contains("the mpc service is down")), "{events:?}");
        r.robot.send_replace(Some(state(t + 0.02, 12, v1::RobotMode::Twist)));
        let events = r.planner.step(t + 0.02, Vec::new(), Due::default()).events;
        assert!(events.iter().any(|e| e.message == "resumed"), "{events:?}");
        r.robot.send_replace(Some(hold(13, "force_cap")));
        let events = r.planner.step(t + 0.03, Vec::new(), Due::default()).events;
        assert!(events.iter().any(|e| e.phase == Phase::Aborted && e.message.contains("force_cap")), "{events:?}");

        // An e-stop during an exam aborts it.
        assert!(r.planner.runner.exam().is_none(), "the aborted exam ended");
        r.robot.send_replace(Some(state(now_s(), 3, v1::RobotMode::Impedance)));
        let t = now_s();
        assert!(r.planner.command(&start_cmd("P3"), t).accepted);
        r.robot.send_replace(Some(state(t, 4, v1::RobotMode::Estop)));
        let events = r.planner.step(t, Vec::new(), Due::default()).events;
        assert!(events.iter().any(|e| e.phase == Phase::Aborted && e.message.contains("e-stop")), "{events:?}");
        // Every exam is in the store from its start.
        assert_eq!(r.planner.store.list().unwrap().len(), 3);
    }

    #[test]
    fn settings_are_checked() {
        Settings::default().validate().unwrap();
        let bad = Settings { robot_timeout_s: 0.0, ..Settings::default() };
        assert!(bad.validate().unwrap_err().contains("service.robot_timeout_s"));
        let mut bad = Settings::default();
        bad.exam.grid.layers = 0;
        assert!(bad.validate().unwrap_err().contains("grid.layers"));
    }
}
