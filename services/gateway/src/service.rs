//! The `aorta gateway` process: the REST API of [`crate::api`] on `listen`, over zenoh.
//!
//! * Commands: `POST /api/exams` and `/abort` become `exam/command` queries (the planner's
//!   answer is the reply); the e-stop buttons put `estop` messages (source: the user).
//! * History: every `exam/report` is kept in the gateway's SQLite file; recordings are read from
//!   the recorder's folder on this host.
//! * Health: the liveliness tokens of the cell, refreshed every second.
//! * On first start, when no operator exists, one is created with a random password, written
//!   to `first-operator.txt` next to the database (mode 0600) for `aorta up` to print once.
//!
//! The dashboard's assets and WebSocket streams are the rest of issue #8.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use aorta_proto::{Topic, v1};
use aorta_runtime::{ConfigError, Node, RuntimeError, ServiceConfig, Shutdown, TypedPublisher};
use serde_json::{Value, json};

use crate::api::{Backend, BoxFuture, CommandOutcome, Gateway, router};
use crate::auth::{AuthSettings, token};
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
    /// Sessions and login rate limits.
    pub auth: AuthSettings,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8080".into(),
            database: ".aorta/gateway.sqlite".into(),
            recordings: ".aorta/recordings".into(),
            query_timeout_s: 5.0,
            auth: AuthSettings::default(),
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
        self.auth.validate().map_err(|e| format!("service.{e}"))
    }
}

fn now_ns() -> u64 {
    aorta_runtime::now_ns()
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The system over zenoh.
struct ZenohBackend {
    node: Node,
    estop: TypedPublisher<v1::EStop>,
    history: Mutex<ExamHistory>,
    recordings: PathBuf,
    alive: Arc<Mutex<Vec<String>>>,
    query_timeout: Duration,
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
        lock(&self.history).get(exam_id).ok().flatten()
    }

    fn recording(&self, exam_id: &str) -> Option<PathBuf> {
        let p = self.recordings.join(format!("{exam_id}.mcap"));
        p.is_file().then_some(p)
    }

    fn health(&self) -> Value {
        let alive = lock(&self.alive).clone();
        let services: serde_json::Map<String, Value> =
            SERVICES.iter().map(|s| ((*s).to_owned(), json!(alive.iter().any(|a| a == s)))).collect();
        json!({ "services": services })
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
    let alive: Arc<Mutex<Vec<String>>> = Arc::default();
    let backend = Arc::new(ZenohBackend {
        node,
        estop,
        history: Mutex::new(history),
        recordings: PathBuf::from(&s.recordings),
        alive: alive.clone(),
        query_timeout: Duration::from_secs_f64(s.query_timeout_s),
    });
    let b = backend.clone();
    let _reports = backend
        .node
        .subscribe(Topic::ExamReport, move |r: v1::ExamReport| {
            let finished = i64::try_from(r.finished_ns).unwrap_or(i64::MAX);
            if let Err(e) = lock(&b.history).record(&r.exam_id, finished, &aorta_proto::json::exam_report(&r)) {
                tracing::error!("exam history: {e}");
            }
        })
        .await?;
    let gateway = Gateway::new(users, s.auth, backend.clone(), Arc::new(|| now_ns() as f64 * 1e-9));
    let app = router(gateway).into_make_service_with_connect_info::<std::net::SocketAddr>();
    tracing::info!(listen = %s.listen, "gateway ready: REST API on http://{}/api", s.listen);
    let health = {
        let (b, stop) = (backend.clone(), shutdown.clone());
        tokio::spawn(async move {
            loop {
                match b.node.alive_services(Duration::from_millis(300)).await {
                    Ok(names) => *lock(&alive) = names,
                    Err(e) => tracing::warn!("liveliness: {e}"),
                }
                tokio::select! {
                    _ = stop.wait() => break,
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
    drop(_reports);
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
}
