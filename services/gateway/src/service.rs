//! The `aorta gateway` process: the REST API of [`crate::api`] on `listen`, over zenoh.
//!
//! * Commands: `POST /api/exams` and `/abort` become `exam/command` queries (the planner's
//!   answer is the reply); the e-stop buttons put `estop` messages (source: the user).
//! * History: every `exam/report` is kept in the gateway's SQLite file; recordings are read from
//!   the recorder's folder on this host.
//! * Health: the liveliness tokens of the cell, as they come and go (a dead service shows at
//!   once), and for robot, mpc and planner also the age of a stream they always publish (a
//!   frozen one shows `silent` within about a second, long before its token's lease ends); on
//!   the `health` live stream on every change and every second.
//! * Live streams: a topic is subscribed the first time a page asks for it and then fanned out
//!   to every page (one JSON or binary frame built per sample, only while a page listens).
//!   `planner/status`, `perception/aorta` and `us/preview` are followed from the start to keep
//!   each exam's best frame for its report.
//! * The dashboard: the built assets in `web_root`.
//! * On first start, when no operator exists, one is created with a random password, written
//!   to `first-operator.txt` next to the database (mode 0600) for `aorta up` to print once.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use aorta_proto::WireMessage;
use aorta_proto::{Topic, json as views, v1};
use aorta_runtime::{ConfigError, Node, RuntimeError, ServiceConfig, Shutdown, Subscription, TypedPublisher};
use serde_json::{Value, json};
use tokio::sync::{broadcast, watch};

use crate::api::{Backend, BoxFuture, CommandOutcome, Gateway, router};
use crate::auth::{AuthSettings, token};
use crate::live::{BestFrame, LiveFrame, LiveTopic, preview_frame, telemetry_frame};
use crate::pacs::{CineRecorder, PacsSettings};
use crate::sender::{ExportJob, Job};
use crate::users::{ExamHistory, Role, UserStore};

/// Liveliness name of this service (`alive/gateway`).
pub const NAME: &str = "gateway";

/// The services a cell runs, as health lists them.
pub const SERVICES: [&str; 7] = ["robot", "perception", "planner", "mpc", "tracker", "recorder", "gateway"];

/// Settings of the `[service]` table.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// HTTP address (loopback by default; put a TLS-terminating proxy in front for other hosts).
    pub listen: String,
    /// The gateway's database (users, audit log, exam history; SQLite, WAL).
    pub database: String,
    /// The recorder's folder of MCAP files on this host.
    pub recordings: String,
    /// How long the planner may take to answer a command, s.
    pub query_timeout_s: f64,
    /// The dashboard's built assets (`index.html`, `assets/`); empty: `services/gateway/web/dist`
    /// of the source checkout in the working directory, else of the one this binary was built
    /// from (what `aorta up` builds). See [`default_web_root`].
    pub web_root: String,
    /// Sessions and login rate limits.
    pub auth: AuthSettings,
    /// The PACS: DICOM objects of every exam, their outbox, the worklist, TLS.
    pub pacs: PacsSettings,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8080".into(),
            database: ".aorta/gateway.sqlite".into(),
            recordings: ".aorta/recordings".into(),
            query_timeout_s: 5.0,
            web_root: String::new(),
            auth: AuthSettings::default(),
            pacs: PacsSettings::default(),
        }
    }
}

impl Settings {
    /// Checks every setting; errors name the key.
    pub fn validate(&self) -> Result<(), String> {
        self.listen
            .parse::<std::net::SocketAddr>()
            .map_err(|e| format!("service.listen = {:?}: {e} (host:port)", self.listen))?;
        if self.database.trim().is_empty() {
            return Err("service.database must name a file".into());
        }
        if !(self.query_timeout_s.is_finite() && (0.1..=60.0).contains(&self.query_timeout_s)) {
            return Err(format!("service.query_timeout_s = {} must be within [0.1, 60]", self.query_timeout_s));
        }
        self.auth.validate().map_err(|e| format!("service.{e}"))?;
        self.pacs.validate().map_err(|e| format!("service.{e}"))
    }

    /// Where the dashboard's assets are.
    pub fn web_root(&self) -> PathBuf {
        if self.web_root.is_empty() { default_web_root() } else { PathBuf::from(&self.web_root) }
    }
}

/// The dashboard build of a source checkout (`services/gateway/web/dist`): the checkout in the
/// working directory when there is one (`aorta up` run from the repository, as the README
/// does), else the one this binary was built from. The working directory comes first because a
/// build reused from another checkout (a shared `CARGO_TARGET_DIR`) keeps that checkout's path,
/// which may be gone or hold another version of the dashboard.
pub fn default_web_root() -> PathBuf {
    let in_checkout = |root: &Path| root.join("services/gateway/web/build").is_file();
    let here = std::env::current_dir().ok().filter(|d| in_checkout(d));
    // services/gateway → the repository root.
    let built_from = || Path::new(env!("CARGO_MANIFEST_DIR")).ancestors().nth(2).unwrap_or(Path::new(".")).to_owned();
    let root = here.unwrap_or_else(built_from);
    root.join("services/gateway/web/dist")
}

/// Frames buffered per live topic before a slow page lags (and drops the oldest).
const LIVE_CAPACITY: usize = 64;

fn now_ns() -> u64 {
    aorta_runtime::now_ns()
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

type LiveSender = broadcast::Sender<Arc<LiveFrame>>;

/// The system over zenoh.
struct ZenohBackend {
    node: Node,
    estop: TypedPublisher<v1::EStop>,
    history: Mutex<ExamHistory>,
    recordings: PathBuf,
    alive: watch::Receiver<BTreeSet<String>>,
    heard: Heard,
    query_timeout: Duration,
    best: Arc<Mutex<BestFrame>>,
    /// The measuring phase's frames, for the exam's cine.
    cine: Arc<Mutex<CineRecorder>>,
    /// Whether `us/frame` is wanted now (the cine), for the task that follows it.
    measuring: watch::Sender<bool>,
    pacs: PacsSettings,
    /// The outbox, read side (the sender thread writes).
    outbox: Mutex<aorta_dicom::outbox::Outbox>,
    /// To the sender thread.
    jobs: Mutex<std::sync::mpsc::Sender<Job>>,
    /// The latest worklist answer.
    worklist: Mutex<Vec<Value>>,
    /// Per live topic: its fan-out and, once subscribed, the zenoh subscription.
    live: tokio::sync::Mutex<HashMap<LiveTopic, (LiveSender, Option<Subscription>)>>,
}

/// Sends `frame()` to the pages listening on `tx`; builds nothing when none is.
fn fan_out(tx: &LiveSender, frame: impl FnOnce() -> LiveFrame) {
    if tx.receiver_count() > 0 {
        let _ = tx.send(Arc::new(frame()));
    }
}

/// Services judged by a stream as well as by their liveliness token: a frozen process (stopped,
/// swapping, its CPU starved) keeps its token until its session's lease runs out (10 s), but
/// its stream stops at once. `(service, the stream it always publishes, the age it is silent
/// at, s)` — robot/state at 100 Hz, mpc/diag at 10 Hz, planner/status at 5 Hz.
pub const HEARTBEATS: [(&str, Topic, f64); 3] =
    [("robot", Topic::RobotState, 0.5), ("mpc", Topic::MpcDiagnostics, 1.0), ("planner", Topic::ExamStatus, 1.5)];

/// When each heartbeat stream was last heard.
type Heard = Arc<Mutex<HashMap<&'static str, std::time::Instant>>>;

/// Health: `services` says for each service whether it is up (its token seen and, for the
/// [`HEARTBEATS`], its stream fresh); `state` says `alive`, `silent` (token seen, stream stale)
/// or `down` (no token); `stream_age_s` the heartbeats' ages (null: never heard).
fn health_json(alive: &BTreeSet<String>, heard: &HashMap<&'static str, std::time::Instant>) -> Value {
    let now = std::time::Instant::now();
    let age = |s: &str| heard.get(s).map(|t| now.saturating_duration_since(*t).as_secs_f64());
    let state = |s: &str| {
        if !alive.contains(s) {
            return "down";
        }
        match HEARTBEATS.iter().find(|h| h.0 == s) {
            Some((_, _, max)) if age(s).is_none_or(|a| a > *max) => "silent",
            _ => "alive",
        }
    };
    let services: serde_json::Map<String, Value> =
        SERVICES.iter().map(|s| ((*s).to_owned(), json!(state(s) == "alive"))).collect();
    let states: serde_json::Map<String, Value> = SERVICES.iter().map(|s| ((*s).to_owned(), json!(state(s)))).collect();
    let ages: serde_json::Map<String, Value> =
        HEARTBEATS.iter().map(|(s, _, _)| ((*s).to_owned(), json!(age(s)))).collect();
    json!({ "services": services, "state": states, "stream_age_s": ages })
}

impl ZenohBackend {
    async fn command(&self, c: v1::exam_command::Command, user: String) -> Result<CommandOutcome, String> {
        let request = v1::ExamCommand {
            header: Some(v1::Header { stamp_ns: now_ns(), seq: 1, frame_id: String::new() }),
            requested_by: user,
            command: Some(c),
        };
        let reply = self
            .node
            .query::<v1::ExamCommand, v1::ExamReply>(Topic::ExamCommand, &request, self.query_timeout)
            .await
            .map_err(|e| e.to_string())?;
        Ok(CommandOutcome { accepted: reply.accepted, exam_id: reply.exam_id, message: reply.message })
    }

    /// The fan-out of `topic` (made on first use).
    async fn sender(&self, topic: LiveTopic) -> LiveSender {
        let mut live = self.live.lock().await;
        live.entry(topic).or_insert_with(|| (broadcast::channel(LIVE_CAPACITY).0, None)).0.clone()
    }

    /// Subscribes `topic` (once) and returns a receiver of its frames.
    async fn open(&self, topic: LiveTopic) -> Result<broadcast::Receiver<Arc<LiveFrame>>, RuntimeError> {
        let mut live = self.live.lock().await;
        let (tx, sub) = live.entry(topic).or_insert_with(|| (broadcast::channel(LIVE_CAPACITY).0, None));
        if sub.is_none() {
            *sub = self.subscribe(topic, tx.clone()).await?;
        }
        Ok(tx.subscribe())
    }

    /// The zenoh subscription feeding `topic` (none for `health`, which the gateway makes).
    async fn subscribe(&self, topic: LiveTopic, tx: LiveSender) -> Result<Option<Subscription>, RuntimeError> {
        let best = self.best.clone();
        let sub = match topic {
            LiveTopic::RobotState => self.forward(Topic::RobotState, topic, tx, views::robot_state).await,
            LiveTopic::SafetyStatus => self.forward(Topic::SafetyStatus, topic, tx, views::safety_status).await,
            LiveTopic::MpcDiagnostics => self.forward(Topic::MpcDiagnostics, topic, tx, views::mpc_diagnostics).await,
            LiveTopic::EStop => self.forward(Topic::EStop, topic, tx, views::estop).await,
            LiveTopic::ExamReport => self.forward(Topic::ExamReport, topic, tx, views::exam_report).await,
            LiveTopic::RobotDiagnostics => {
                self.forward(Topic::RobotDiagnostics, topic, tx, views::robot_diagnostics).await
            }
            LiveTopic::ExamStatus => {
                let (cine, measuring) = (self.cine.clone(), self.measuring.clone());
                self.node
                    .subscribe(Topic::ExamStatus, move |m: v1::ExamStatus| {
                        let data = views::exam_status(&m);
                        let state = data["state"].as_str().unwrap_or_default();
                        lock(&best).status(&m.exam_id, state);
                        let wanted = {
                            let mut c = lock(&cine);
                            c.status(&m.exam_id, state);
                            c.wants_frames()
                        };
                        measuring.send_if_modified(|w| std::mem::replace(w, wanted) != wanted);
                        fan_out(&tx, || telemetry_frame(topic, data));
                    })
                    .await
            }
            LiveTopic::AortaMeasurement => {
                self.node
                    .subscribe(Topic::AortaMeasurement, move |m: v1::AortaMeasurement| {
                        lock(&best).measurement(m.frame_seq, m.detected, m.confidence);
                        fan_out(&tx, || telemetry_frame(topic, views::aorta_measurement(&m)));
                    })
                    .await
            }
            LiveTopic::UltrasoundPreview => {
                self.node
                    .subscribe(Topic::UltrasoundPreview, move |m: v1::UltrasoundPreview| {
                        lock(&best).preview(m.frame_seq, &m.jpeg);
                        let stamp = m.header.as_ref().map_or(0, |h| h.stamp_ns);
                        fan_out(&tx, || preview_frame(stamp, m.frame_seq, m.width, m.height, &m.jpeg));
                    })
                    .await
            }
            LiveTopic::Health => return Ok(None),
        };
        sub.map(Some)
    }

    async fn forward<M: WireMessage>(
        &self,
        key: Topic,
        topic: LiveTopic,
        tx: LiveSender,
        view: fn(&M) -> Value,
    ) -> Result<Subscription, RuntimeError> {
        self.node.subscribe(key, move |m: M| fan_out(&tx, || telemetry_frame(topic, view(&m)))).await
    }
}

impl Backend for ZenohBackend {
    fn start_exam(
        &self,
        pseudonym: String,
        sweep: bool,
        user: String,
    ) -> BoxFuture<'_, Result<CommandOutcome, String>> {
        let options = sweep.then_some(v1::ExamOptions { sweep: true, sweep_length_mm: 0.0, sweep_step_mm: 0.0 });
        let start = v1::StartExam { patient_pseudonym: pseudonym, options };
        Box::pin(self.command(v1::exam_command::Command::Start(start), user))
    }

    fn abort_exam(&self, exam_id: String, user: String) -> BoxFuture<'_, Result<CommandOutcome, String>> {
        let abort = v1::AbortExam { exam_id, reason: "from the dashboard".into() };
        Box::pin(self.command(v1::exam_command::Command::Abort(abort), user))
    }

    fn estop(&self, engaged: bool, user: String) -> BoxFuture<'_, Result<(), String>> {
        Box::pin(async move {
            let m = v1::EStop {
                header: Some(v1::Header { stamp_ns: now_ns(), seq: 1, frame_id: String::new() }),
                engaged,
                source: user,
                reason: if engaged { "dashboard e-stop".into() } else { "dashboard reset".into() },
            };
            self.estop.put(&m).await.map_err(|e| e.to_string())
        })
    }

    fn exams(&self) -> Vec<Value> {
        lock(&self.history).list(200).unwrap_or_default()
    }

    fn exam(&self, exam_id: &str) -> Option<Value> {
        let history = lock(&self.history);
        let mut report = history.get(exam_id).ok().flatten()?;
        report["best_frame"] = json!(history.best_frame(exam_id).ok().flatten().is_some());
        let start = history.start_of(exam_id).ok().flatten();
        drop(history);
        let pseudonym = report["patient_pseudonym"].clone();
        report["patient"] = match start.as_ref().and_then(|(_, p)| p.clone()) {
            Some(p) => p,
            None => json!({ "patient_id": pseudonym, "source": "pseudonym" }),
        };
        report["started_by"] = json!(start.map(|(u, _)| u));
        let objects = lock(&self.outbox).objects(exam_id).unwrap_or_default();
        report["pacs"] = json!({
            "enabled": self.pacs.enabled,
            "objects": objects.iter().map(crate::pacs::object_json).collect::<Vec<_>>(),
        });
        Some(report)
    }

    fn worklist(&self) -> BoxFuture<'_, Result<Vec<Value>, String>> {
        Box::pin(async move {
            if !self.pacs.worklist {
                return Err("no worklist is configured (service.pacs.worklist = false)".to_owned());
            }
            let peer = crate::sender::peer(&self.pacs)?;
            let query = aorta_dicom::worklist::WorklistQuery {
                modality: self.pacs.worklist_modality.clone(),
                scheduled_date: String::new(),
                station_ae_title: self.pacs.worklist_station.clone(),
            };
            let items = tokio::task::spawn_blocking(move || aorta_dicom::worklist::query(&peer, &query))
                .await
                .map_err(|e| format!("worklist query: {e}"))?
                .map_err(|e| e.to_string())?;
            let items: Vec<Value> = items.iter().map(crate::pacs::worklist_json).collect();
            *lock(&self.worklist) = items.clone();
            Ok(items)
        })
    }

    fn worklist_item(&self, accession_number: &str) -> Option<Value> {
        lock(&self.worklist).iter().find(|i| i["accession_number"] == accession_number).cloned()
    }

    fn exam_started(&self, exam_id: &str, user: &str, item: Option<&Value>) {
        if let Err(e) = lock(&self.history).started(exam_id, user, item) {
            tracing::error!(exam = %exam_id, "exam history: {e}");
        }
    }

    fn pacs_status(&self) -> Value {
        let summary = lock(&self.outbox).summary();
        let p = &self.pacs;
        let mut v = json!({
            "enabled": p.enabled, "address": p.address, "called_ae_title": p.called_ae_title,
            "calling_ae_title": p.calling_ae_title, "tls": !p.tls_ca.is_empty(), "worklist": p.worklist,
            "device_serial": p.device_serial, "institution": p.institution,
        });
        match summary {
            Ok(s) => {
                v["pending"] = json!(s.pending);
                v["stored"] = json!(s.stored);
                v["rejected"] = json!(s.rejected);
                v["oldest_pending_ns"] = json!(s.oldest_pending_ns);
                v["last_failure"] = json!(s.last_failure);
            }
            Err(e) => v["error"] = json!(e.to_string()),
        }
        v
    }

    fn pacs_retry(&self, exam_id: &str, _user: &str) -> Result<usize, String> {
        if !self.pacs.enabled {
            return Err("no PACS is configured (service.pacs.enabled = false)".to_owned());
        }
        let n = lock(&self.outbox).requeue(exam_id, now_ns() as i64).map_err(|e| e.to_string())?;
        if n == 0 {
            return Err(format!("{exam_id} has no object the PACS refused"));
        }
        let _ = lock(&self.jobs).send(Job::Wake);
        Ok(n)
    }

    fn recording(&self, exam_id: &str) -> Option<PathBuf> {
        let p = self.recordings.join(format!("{exam_id}.mcap"));
        p.is_file().then_some(p)
    }

    fn health(&self) -> Value {
        health_json(&self.alive.borrow(), &lock(&self.heard))
    }

    fn live(&self, topic: LiveTopic) -> BoxFuture<'_, Result<broadcast::Receiver<Arc<LiveFrame>>, String>> {
        Box::pin(async move { self.open(topic).await.map_err(|e| e.to_string()) })
    }

    fn best_frame(&self, exam_id: &str) -> Option<Vec<u8>> {
        lock(&self.history).best_frame(exam_id).ok().flatten()
    }
}

/// Creates the first operator when there is none; returns its password (written next to the
/// database for `aorta up` to print once).
pub fn ensure_operator(users: &mut UserStore, database: &Path) -> Result<Option<String>, String> {
    if users.count(Role::Operator).map_err(|e| e.to_string())? > 0 {
        return Ok(None);
    }
    let password = token()[..20].to_owned();
    users.add("operator", Role::Operator, &password, now_ns() as i64).map_err(|e| e.to_string())?;
    let file = first_operator_file(database);
    std::fs::write(&file, format!("user: operator\npassword: {password}\n"))
        .map_err(|e| format!("{}: {e}", file.display()))?;
    restrict(&file);
    Ok(Some(password))
}

#[cfg(unix)]
fn restrict(file: &Path) {
    use std::os::unix::fs::PermissionsExt;
    if let Err(e) = std::fs::set_permissions(file, std::fs::Permissions::from_mode(0o600)) {
        tracing::warn!("{}: {e}", file.display());
    }
}

#[cfg(not(unix))]
fn restrict(_: &Path) {}

/// Where the first operator's credentials are left for `aorta up`.
pub fn first_operator_file(database: &Path) -> PathBuf {
    database.with_file_name("first-operator.txt")
}

fn invalid(e: impl std::fmt::Display) -> RuntimeError {
    RuntimeError::Config(ConfigError::Invalid(e.to_string()))
}

/// Runs the service until `shutdown`.
pub async fn run(config: ServiceConfig<Settings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    let s = config.service.clone();
    s.validate().map_err(invalid)?;
    let database = PathBuf::from(&s.database);
    if let Some(dir) = database.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| invalid(format!("service.database = {}: {e}", database.display())))?;
    }
    let mut users = UserStore::open(&database).map_err(|e| invalid(format!("service.database: {e}")))?;
    if ensure_operator(&mut users, &database).map_err(invalid)?.is_some() {
        tracing::warn!(
            file = %first_operator_file(&database).display(),
            "no operator yet: created user \"operator\" with a random password (in the file)"
        );
    }
    let history = ExamHistory::open(&database).map_err(|e| invalid(format!("service.database: {e}")))?;
    let listener = tokio::net::TcpListener::bind(&s.listen)
        .await
        .map_err(|e| invalid(format!("service.listen = {}: {e}", s.listen)))?;
    let node = Node::start(NAME, &config, shutdown.clone()).await?;
    let estop = node.publisher::<v1::EStop>(Topic::EStop).await?;
    let (_liveliness, alive) = node.watch_alive().await?;
    let outbox_path = PathBuf::from(&s.pacs.outbox);
    if let Some(dir) = outbox_path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| invalid(format!("service.pacs.outbox = {}: {e}", outbox_path.display())))?;
    }
    let stop_sender = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (jobs, sender_thread) =
        crate::sender::spawn(&s.pacs, &outbox_path, &database, || now_ns() as i64, stop_sender.clone())
            .map_err(invalid)?;
    let outbox = aorta_dicom::outbox::Outbox::open(&outbox_path, s.pacs.retry())
        .map_err(|e| invalid(format!("service.pacs.outbox: {e}")))?;
    if s.pacs.enabled {
        tracing::info!(pacs = %s.pacs.address, ae = %s.pacs.called_ae_title, tls = !s.pacs.tls_ca.is_empty(), "exams go to the PACS");
    }
    let backend = Arc::new(ZenohBackend {
        node,
        estop,
        history: Mutex::new(history),
        recordings: PathBuf::from(&s.recordings),
        alive: alive.clone(),
        heard: Arc::default(),
        query_timeout: Duration::from_secs_f64(s.query_timeout_s),
        best: Arc::default(),
        cine: Arc::default(),
        measuring: watch::channel(false).0,
        pacs: s.pacs.clone(),
        outbox: Mutex::new(outbox),
        jobs: Mutex::new(jobs),
        worklist: Mutex::default(),
        live: tokio::sync::Mutex::default(),
    });
    // Followed from the start: they make each exam's best frame.
    for t in [LiveTopic::ExamStatus, LiveTopic::AortaMeasurement, LiveTopic::UltrasoundPreview] {
        drop(backend.open(t).await?);
    }
    // us/frame only while the exam measures: the cine of its DICOM export.
    let cine_follower = {
        let (b, stop, mut wanted) = (backend.clone(), shutdown.clone(), backend.measuring.subscribe());
        tokio::spawn(async move {
            let mut sub = None;
            loop {
                if *wanted.borrow_and_update() && sub.is_none() {
                    let cine = b.cine.clone();
                    let follow = b.node.subscribe(Topic::UltrasoundFrame, move |f: v1::UltrasoundFrame| {
                        let t_s = f.header.as_ref().map_or(0, |h| h.stamp_ns) as f64 * 1e-9;
                        lock(&cine).frame(t_s, f.width, f.height, f.mm_per_px, &f.pixels);
                    });
                    match follow.await {
                        Ok(s) => sub = Some(s),
                        Err(e) => tracing::warn!("us/frame for the cine: {e}"),
                    }
                } else if !*wanted.borrow() {
                    sub = None;
                }
                tokio::select! {
                    _ = stop.wait() => break,
                    changed = wanted.changed() => if changed.is_err() { break },
                }
            }
        })
    };
    let b = backend.clone();
    let _reports = backend
        .node
        .subscribe(Topic::ExamReport, move |r: v1::ExamReport| {
            let finished = i64::try_from(r.finished_ns).unwrap_or(i64::MAX);
            let best = lock(&b.best).take(&r.exam_id);
            let report = views::exam_report(&r);
            let history = lock(&b.history);
            if let Err(e) = history.record(&r.exam_id, finished, &report, best.as_deref()) {
                tracing::error!("exam history: {e}");
            }
            let start = history.start_of(&r.exam_id).ok().flatten();
            drop(history);
            let (cine, width_mm) = lock(&b.cine).take(&r.exam_id);
            let (user, item) = start.map_or(("unknown".to_owned(), None), |(u, p)| (u, p));
            let patient = crate::pacs::patient(item.as_ref(), &r.patient_pseudonym);
            let job = ExportJob { report, best_jpeg: best, cine, width_mm, patient, user };
            if lock(&b.jobs).send(Job::Export(Box::new(job))).is_err() {
                tracing::error!(exam = %r.exam_id, "the PACS sender has stopped: no DICOM export");
            }
        })
        .await?;
    // Heartbeats: only the arrival time matters, so the samples are not decoded.
    let mut _heartbeats = Vec::new();
    for (service, topic, _) in HEARTBEATS {
        let heard = backend.heard.clone();
        let sub = backend
            .node
            .session()
            .declare_subscriber(backend.node.keys().topic(topic))
            .callback(move |_| {
                lock(&heard).insert(service, std::time::Instant::now());
            })
            .await
            .map_err(|e| invalid(format!("{service} heartbeat subscriber: {e}")))?;
        _heartbeats.push(sub);
    }
    let health_tx = backend.sender(LiveTopic::Health).await;
    let gateway = Gateway::new(users, s.auth, backend.clone(), Arc::new(|| now_ns() as f64 * 1e-9), s.web_root())
        .map_err(|e| invalid(format!("password-check threads: {e}")))?;
    let app = router(gateway).into_make_service_with_connect_info::<std::net::SocketAddr>();
    tracing::info!(listen = %s.listen, web_root = %s.web_root().display(), "gateway ready: dashboard on http://{}/", s.listen);
    // Health to the pages at once when a token comes or goes, and every second for the streams'
    // ages.
    let health = {
        let (b, stop, mut alive) = (backend.clone(), shutdown.clone(), alive);
        tokio::spawn(async move {
            loop {
                let h = b.health();
                fan_out(&health_tx, || telemetry_frame(LiveTopic::Health, h));
                tokio::select! {
                    _ = stop.wait() => break,
                    changed = alive.changed() => if changed.is_err() { break },
                    _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                }
            }
        })
    };
    let stop = shutdown.clone();
    let served = axum::serve(listener, app).with_graceful_shutdown(async move { stop.wait().await }).await;
    if let Err(e) = served {
        tracing::error!("http server: {e}");
    }
    health.abort();
    cine_follower.abort();
    stop_sender.store(true, std::sync::atomic::Ordering::Relaxed);
    if sender_thread.join().is_err() {
        tracing::error!("the PACS sender thread panicked");
    }
    drop(_heartbeats);
    drop(_liveliness);
    drop(_reports);
    backend.live.lock().await.clear();
    if let Ok(b) = Arc::try_unwrap(backend) {
        b.node.close().await;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_are_checked_and_the_first_operator_is_made_once() {
        Settings::default().validate().unwrap();
        let bad = Settings { listen: "localhost".into(), ..Settings::default() };
        assert!(bad.validate().unwrap_err().contains("service.listen"));
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("gateway.sqlite");
        let mut users = UserStore::open(&db).unwrap();
        let password = ensure_operator(&mut users, &db).unwrap().unwrap();
        assert!(users.verify("operator", &password).unwrap().is_some());
        let text = std::fs::read_to_string(first_operator_file(&db)).unwrap();
        assert!(text.contains(&password));
        assert_eq!(ensure_operator(&mut users, &db).unwrap(), None, "only when there is no operator");
    }

    #[test]
    fn a_frozen_service_is_silent_though_its_token_is_seen() {
        let alive: BTreeSet<String> = ["robot", "mpc", "planner", "perception"].map(String::from).into();
        let now = std::time::Instant::now();
        let heard = HashMap::from([
            ("robot", now - Duration::from_secs(2)),
            ("mpc", now),
            ("planner", now - Duration::from_millis(200)),
        ]);
        let h = health_json(&alive, &heard);
        assert_eq!(h["state"]["robot"], "silent", "{h}");
        assert_eq!(h["services"]["robot"], false);
        assert_eq!((h["state"]["mpc"].as_str(), h["state"]["planner"].as_str()), (Some("alive"), Some("alive")));
        assert_eq!(h["state"]["perception"], "alive", "no heartbeat: its token decides");
        assert_eq!(h["state"]["recorder"], "down");
        assert!(h["stream_age_s"]["robot"].as_f64().unwrap() >= 2.0);
        let never = health_json(&alive, &HashMap::new());
        assert_eq!(
            (never["state"]["robot"].as_str(), never["stream_age_s"]["robot"].is_null()),
            (Some("silent"), true)
        );
    }
}
