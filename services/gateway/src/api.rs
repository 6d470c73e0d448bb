//! The REST API (DESIGN §9; OpenAPI document at `/api/openapi.json`): login and sessions, exam
//! commands, the e-stop, exam history and reports, recordings and health. The system behind it
//! is a [`Backend`] (the service's is zenoh: `exam/command` queries, `estop` puts, reports and
//! liveliness it has seen); time comes from the [`Clock`] in the state.
//!
//! Rules every handler follows: errors are JSON `{"error": "…"}` with a 4xx status naming what
//! is wrong — bad input never gives a 500; JSON bodies need `Content-Type: application/json`
//! (else 415: a cross-site "simple request" cannot send it) and nothing after the value;
//! state-changing requests need a live session cookie (exactly one) and the session's CSRF
//! token in `X-CSRF-Token`; every authenticated request re-reads the user from the store, so a
//! deleted user or a changed password ends the session at once and the role is the stored one;
//! starting and aborting exams and resetting the e-stop need the `operator` role, engaging the
//! e-stop any logged-in user; every command is written to the audit log with the user, the time
//! and its outcome (bursts of identical login refusals as one row with a count). Every `/api`
//! answer carries `Cache-Control: no-store`.
//!
//! Logins check passwords on a few fixed threads ([`crate::hashing`], [`AuthSettings`]), never
//! on an async worker nor holding the user store's lock: a login flood does not slow the e-stop.
//!
//! Live data: `GET /api/live` upgrades to a WebSocket of the allow-listed streams of
//! [`crate::live`] (session cookie and a same-origin `Origin` required). Every other path
//! outside `/api` is the dashboard: the built assets in the web root.

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::rejection::BytesRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade, rejection::WebSocketUpgradeRejection};
use axum::extract::{ConnectInfo, DefaultBodyLimit, Path, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, Uri, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Json, Router};
use serde_json::{Value, json};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, broadcast, mpsc};

use crate::auth::{AuthSettings, LoginLimiter, Session, Sessions};
use crate::hashing::HashPool;
use crate::live::{LiveFrame, LiveTopic, MAX_REQUEST_BYTES, error_frame, parse_request};
use crate::users::{AuditEntry, Role, UserStore};

/// The session cookie's name.
pub const SESSION_COOKIE: &str = "aorta_session";
/// The header state-changing requests carry the CSRF token in.
pub const CSRF_HEADER: &str = "x-csrf-token";
/// Largest JSON body accepted, bytes.
pub const MAX_BODY_BYTES: usize = 16 * 1024;
/// Identical login refusals from one address within this long are one audit row, s.
const AUDIT_BURST_S: f64 = 60.0;

/// A boxed future (object-safe async in [`Backend`]).
pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// What the system answered to a command.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CommandOutcome {
    /// Accepted.
    pub accepted: bool,
    /// The exam concerned.
    pub exam_id: String,
    /// The planner's message (why, when refused).
    pub message: String,
}

/// The system behind the API.
pub trait Backend: Send + Sync + 'static {
    /// Starts an exam for `pseudonym` (optionally with the sweep) on behalf of `user`.
    fn start_exam(&self, pseudonym: String, sweep: bool, user: String)
    -> BoxFuture<'_, Result<CommandOutcome, String>>;
    /// Aborts exam `exam_id` on behalf of `user`.
    fn abort_exam(&self, exam_id: String, user: String) -> BoxFuture<'_, Result<CommandOutcome, String>>;
    /// Engages (`true`) or asks to reset (`false`) the e-stop on behalf of `user`.
    fn estop(&self, engaged: bool, user: String) -> BoxFuture<'_, Result<(), String>>;
    /// Exams seen, newest first (JSON objects with at least `exam_id`).
    fn exams(&self) -> Vec<Value>;
    /// One exam's report.
    fn exam(&self, exam_id: &str) -> Option<Value>;
    /// The MCAP file of an exam, when this host has it.
    fn recording(&self, exam_id: &str) -> Option<PathBuf>;
    /// Service health (liveliness of each service).
    fn health(&self) -> Value;
    /// A receiver of `topic`'s frames (the backend subscribes on first use).
    fn live(&self, topic: LiveTopic) -> BoxFuture<'_, Result<broadcast::Receiver<Arc<LiveFrame>>, String>>;
    /// The best frame (JPEG with the overlay) of an exam, when one was kept.
    fn best_frame(&self, exam_id: &str) -> Option<Vec<u8>>;
    /// The PACS's worklist: the scheduled procedures (C-FIND), as JSON objects with at least
    /// `accession_number`, `patient_id` and `patient_name`.
    fn worklist(&self) -> BoxFuture<'_, Result<Vec<Value>, String>> {
        Box::pin(async { Err("no worklist is configured (service.pacs.worklist)".to_owned()) })
    }
    /// The worklist item with `accession_number`, from the latest worklist answer.
    fn worklist_item(&self, _accession_number: &str) -> Option<Value> {
        None
    }
    /// Records that `user` started exam `exam_id`, of the worklist's `item` when given (its
    /// identifiers go into the exam's DICOM objects and printed report).
    fn exam_started(&self, _exam_id: &str, _user: &str, _item: Option<&Value>) {}
    /// The PACS link: configuration and the outbox's counts.
    fn pacs_status(&self) -> Value {
        json!({ "enabled": false })
    }
    /// Puts the objects of `exam_id` the PACS refused back in the outbox; how many.
    fn pacs_retry(&self, _exam_id: &str, _user: &str) -> Result<usize, String> {
        Err("no PACS is configured (service.pacs.enabled)".to_owned())
    }
}

/// Counters of the live streams, shown in `/api/health`.
#[derive(Debug, Default)]
pub struct LiveCounters {
    /// Pages connected now.
    pub connected: AtomicU64,
    /// Requests refused (not on the allow-list, malformed, binary).
    pub rejected: AtomicU64,
    /// Frames a slow page did not get (the newest are sent, old ones dropped).
    pub dropped: AtomicU64,
}

/// Seconds since the epoch, as the state's owner measures them.
pub type Clock = Arc<dyn Fn() -> f64 + Send + Sync>;

/// Everything the handlers share.
pub struct Gateway {
    users: Mutex<UserStore>,
    sessions: Mutex<Sessions>,
    limiter: Mutex<LoginLimiter>,
    backend: Arc<dyn Backend>,
    clock: Clock,
    web_root: PathBuf,
    live: LiveCounters,
    auth: AuthSettings,
    /// Permits to check a password (`max_concurrent_hashes`).
    hashes: Arc<Semaphore>,
    hasher: HashPool,
    /// Logins waiting for a permit.
    waiting_logins: AtomicUsize,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Gateway {
    /// The state for [`router`]; the dashboard's built assets are in `web_root`.
    pub fn new(
        users: UserStore,
        auth: AuthSettings,
        backend: Arc<dyn Backend>,
        clock: Clock,
        web_root: PathBuf,
    ) -> std::io::Result<Arc<Gateway>> {
        let hasher = HashPool::new(auth.max_concurrent_hashes)?;
        Ok(Arc::new(Gateway {
            users: Mutex::new(users),
            sessions: Mutex::new(Sessions::new(auth)),
            limiter: Mutex::new(LoginLimiter::new(auth)),
            backend,
            clock,
            web_root,
            live: LiveCounters::default(),
            auth,
            hashes: Arc::new(Semaphore::new(auth.max_concurrent_hashes)),
            hasher,
            waiting_logins: AtomicUsize::new(0),
        }))
    }

    fn now_s(&self) -> f64 {
        (self.clock)()
    }

    fn entry(&self, user: &str, action: &str, detail: &str, outcome: &str) -> AuditEntry {
        AuditEntry {
            t_ns: (self.now_s() * 1e9) as i64,
            user: user.into(),
            action: action.into(),
            detail: detail.into(),
            outcome: outcome.into(),
            count: 1,
        }
    }

    fn audit(&self, user: &str, action: &str, detail: &str, outcome: &str) {
        if let Err(err) = lock(&self.users).audit(&self.entry(user, action, detail, outcome)) {
            tracing::error!("audit log: {err}");
        }
    }

    /// Audits an unauthenticated refusal; a burst of the same from one address is one row.
    fn audit_refusal(&self, user: &str, action: &str, address: &str, outcome: &str) {
        let since_ns = ((self.now_s() - AUDIT_BURST_S) * 1e9) as i64;
        if let Err(err) = lock(&self.users).audit_coalesced(&self.entry(user, action, address, outcome), since_ns) {
            tracing::error!("audit log: {err}");
        }
    }

    /// The latest audit rows, newest first.
    pub fn audit_log(&self, limit: usize) -> Vec<AuditEntry> {
        lock(&self.users).audit_log(limit).unwrap_or_default()
    }
}

/// An API error: a status and a message.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
    retry_after_s: Option<f64>,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self { status, message: message.into(), retry_after_s: None }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut body = json!({ "error": self.message });
        let mut r = match self.retry_after_s {
            Some(s) => {
                body["retry_after_s"] = json!(s.ceil());
                (self.status, Json(body)).into_response()
            }
            None => (self.status, Json(body)).into_response(),
        };
        if let Some(s) = self.retry_after_s
            && let Ok(v) = HeaderValue::from_str(&format!("{}", s.ceil() as u64))
        {
            r.headers_mut().insert(header::RETRY_AFTER, v);
        }
        r
    }
}

type ApiResult = Result<Response, ApiError>;

fn database_down(e: crate::users::UserError) -> ApiError {
    tracing::error!("user database: {e}");
    ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "the user database is unavailable")
}

/// The session cookie's token; 400 when there are several (one may be a sibling site's,
/// "cookie tossing", and which one wins must not be up to the browser).
fn cookie_token(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let mut tokens =
        headers.get_all(header::COOKIE).iter().filter_map(|v| v.to_str().ok()).flat_map(|v| v.split(';')).filter_map(
            |kv| kv.trim().split_once('=').filter(|(k, _)| *k == SESSION_COOKIE).map(|(_, v)| v.to_owned()),
        );
    let token = tokens.next();
    if tokens.next().is_some() {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("more than one {SESSION_COOKIE} cookie: clear this site's cookies and log in again"),
        ));
    }
    Ok(token)
}

/// What a request may do when the user database cannot be read.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Unreadable {
    /// Refuse (503): the account may have been deleted or demoted.
    Refuse,
    /// Go on with the session as it was (the e-stop: a stop never waits on a database).
    Trust,
}

/// The caller's live session (marked used), or 401.
fn session(g: &Gateway, headers: &HeaderMap) -> Result<(String, Session), ApiError> {
    session_or(g, headers, Unreadable::Refuse)
}

fn session_or(g: &Gateway, headers: &HeaderMap, unreadable: Unreadable) -> Result<(String, Session), ApiError> {
    let token = cookie_token(headers)?.ok_or_else(|| ApiError::new(StatusCode::UNAUTHORIZED, "not logged in"))?;
    let s = lock(&g.sessions)
        .touch(&token, g.now_s())
        .ok_or_else(|| ApiError::new(StatusCode::UNAUTHORIZED, "session expired or unknown: log in again"))?;
    let s = current(g, &token, s, unreadable)?;
    Ok((token, s))
}

/// `s` as the store has its user now (the CLI may change it from another process): the
/// session ends (401) when the user is gone or their password changed; the role is the stored
/// one.
fn current(g: &Gateway, token: &str, mut s: Session, unreadable: Unreadable) -> Result<Session, ApiError> {
    let stored = match lock(&g.users).user(&s.user) {
        Ok(stored) => stored,
        Err(e) if unreadable == Unreadable::Trust => {
            tracing::error!(user = %s.user, "user database unreadable, the session stands for the e-stop: {e}");
            return Ok(s);
        }
        Err(e) => return Err(database_down(e)),
    };
    let ended = match stored {
        Some(u) if u.generation == s.generation => {
            s.role = u.role;
            return Ok(s);
        }
        Some(_) => format!("session ended: the password of {} was changed; log in again", s.user),
        None => format!("session ended: user {} no longer exists", s.user),
    };
    lock(&g.sessions).remove(token);
    Err(ApiError::new(StatusCode::UNAUTHORIZED, ended))
}

/// A live session whose CSRF token the request echoes, or 401/403.
fn changing(g: &Gateway, headers: &HeaderMap) -> Result<(String, Session), ApiError> {
    changing_or(g, headers, Unreadable::Refuse)
}

fn changing_or(g: &Gateway, headers: &HeaderMap, unreadable: Unreadable) -> Result<(String, Session), ApiError> {
    let (token, s) = session_or(g, headers, unreadable)?;
    let sent = headers.get(CSRF_HEADER).and_then(|v| v.to_str().ok());
    if sent != Some(s.csrf.as_str()) {
        return Err(ApiError::new(StatusCode::FORBIDDEN, "missing or wrong CSRF token (header X-CSRF-Token)"));
    }
    Ok((token, s))
}

fn operator(s: &Session, what: &str) -> Result<(), ApiError> {
    if s.role == Role::Operator {
        Ok(())
    } else {
        Err(ApiError::new(StatusCode::FORBIDDEN, format!("{what} needs the operator role; {} is a viewer", s.user)))
    }
}

/// The JSON body as `T`: another Content-Type (415), a body over [`MAX_BODY_BYTES`], not `T`
/// or with anything after the value is a 4xx naming why.
fn parse<T: serde::de::DeserializeOwned>(
    headers: &HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<T, ApiError> {
    let content_type = headers.get(header::CONTENT_TYPE).map(|v| String::from_utf8_lossy(v.as_bytes()));
    let media = content_type.as_deref().and_then(|c| c.split(';').next()).unwrap_or_default();
    if !media.trim().eq_ignore_ascii_case("application/json") {
        let got = content_type.map_or_else(|| "none".to_owned(), |c| format!("{c:?}"));
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            format!("Content-Type must be application/json, got {got}"),
        ));
    }
    let body = body.map_err(|e| ApiError::new(e.status(), format!("request body: {}", e.body_text())))?;
    let mut de = serde_json::Deserializer::from_slice(&body);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let at = e.path().to_string();
        let field = if at == "." { String::new() } else { format!(" at {at}") };
        ApiError::new(StatusCode::BAD_REQUEST, format!("invalid JSON body{field}: {}", e.inner()))
    })?;
    de.end().map_err(|e| {
        ApiError::new(StatusCode::BAD_REQUEST, format!("invalid JSON body: {e} (nothing may follow the JSON value)"))
    })?;
    Ok(value)
}

/// A patient pseudonym as the planner accepts it ([`aorta_proto::validate::is_pseudonym`]):
/// never a name.
fn check_pseudonym(p: &str) -> Result<(), ApiError> {
    aorta_proto::validate::validate_pseudonym("patient_pseudonym", p)
        .map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, e.to_string()))
}

fn check_exam_id(id: &str) -> Result<(), ApiError> {
    let ok = (1..=64).contains(&id.len()) && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-');
    if ok { Ok(()) } else { Err(ApiError::new(StatusCode::BAD_REQUEST, format!("exam id {id:?} is malformed"))) }
}

fn session_json(s: &Session) -> Value {
    json!({ "user": s.user, "role": s.role, "csrf": s.csrf })
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LoginBody {
    username: String,
    password: String,
}

/// A place in the queue of logins waiting to check a password; given up when dropped (also
/// when the client goes away).
struct Queued<'a>(&'a AtomicUsize);

impl Drop for Queued<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A permit to check a password: at once, or after waiting when fewer than
/// `max_waiting_logins` are waiting already; `None` when they are.
async fn hash_permit(g: &Gateway) -> Option<OwnedSemaphorePermit> {
    if let Ok(p) = g.hashes.clone().try_acquire_owned() {
        return Some(p);
    }
    let ahead = g.waiting_logins.fetch_add(1, Ordering::AcqRel);
    let _queued = Queued(&g.waiting_logins);
    if ahead >= g.auth.max_waiting_logins {
        return None;
    }
    g.hashes.clone().acquire_owned().await.ok()
}

async fn login(
    State(g): State<Arc<Gateway>>,
    peer: Option<Extension<ConnectInfo<SocketAddr>>>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    let b: LoginBody = parse(&headers, body)?;
    let now = g.now_s();
    let address = peer.map_or_else(|| "unknown".to_owned(), |Extension(ConnectInfo(a))| a.ip().to_string());
    // A quick read under the lock; the slow hash runs outside it, below.
    let check = lock(&g.users).login_check(&b.username).map_err(database_down)?;
    let begun = lock(&g.limiter).begin(&b.username, check.exists(), &address, now);
    let attempt = match begun {
        Ok(a) => a,
        Err(wait) => {
            g.audit_refusal(&b.username, "login", &address, "refused: rate limited");
            return Err(ApiError {
                status: StatusCode::TOO_MANY_REQUESTS,
                message: format!("too many failed logins: try again in {} s", wait.ceil()),
                retry_after_s: Some(wait),
            });
        }
    };
    let Some(permit) = hash_permit(&g).await else {
        lock(&g.limiter).abandon(attempt);
        g.audit_refusal(&b.username, "login", &address, "refused: too many logins in progress");
        return Err(ApiError {
            status: StatusCode::SERVICE_UNAVAILABLE,
            message: "too many logins in progress: try again".into(),
            retry_after_s: Some(1.0),
        });
    };
    let password = b.password;
    // argon2 takes tens of milliseconds of CPU and 19 MiB: never on an async worker, and always
    // on the same few threads (crate::hashing).
    let verified = g
        .hasher
        .run(move || {
            let _permit = permit;
            check.verify(&password)
        })
        .await;
    let user = match verified {
        Ok(Ok(Some(u))) => u,
        Ok(Ok(None)) => {
            drop(attempt); // counted as a failure when it began
            g.audit_refusal(&b.username, "login", &address, "refused: wrong user name or password");
            return Err(ApiError::new(StatusCode::UNAUTHORIZED, "wrong user name or password"));
        }
        Ok(Err(e)) => {
            lock(&g.limiter).abandon(attempt);
            return Err(database_down(e));
        }
        Err(e) => {
            lock(&g.limiter).abandon(attempt);
            tracing::error!("login: the password check failed: {e}");
            return Err(ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "the password check failed: try again"));
        }
    };
    lock(&g.limiter).succeeded(attempt);
    let (token, s) = lock(&g.sessions).create(&user.name, user.role, user.generation, g.now_s());
    g.audit(&user.name, "login", &address, "ok");
    let cookie = format!("{SESSION_COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/");
    let mut r = Json(session_json(&s)).into_response();
    if let Ok(v) = HeaderValue::from_str(&cookie) {
        r.headers_mut().insert(header::SET_COOKIE, v);
    }
    Ok(r)
}

async fn logout(State(g): State<Arc<Gateway>>, headers: HeaderMap) -> ApiResult {
    let (token, s) = changing(&g, &headers)?;
    lock(&g.sessions).remove(&token);
    g.audit(&s.user, "logout", "", "ok");
    let mut r = Json(json!({ "logged_out": true })).into_response();
    let expire = format!("{SESSION_COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0");
    if let Ok(v) = HeaderValue::from_str(&expire) {
        r.headers_mut().insert(header::SET_COOKIE, v);
    }
    Ok(r)
}

async fn whoami(State(g): State<Arc<Gateway>>, headers: HeaderMap) -> ApiResult {
    let (_, s) = session(&g, &headers)?;
    Ok(Json(session_json(&s)).into_response())
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct StartBody {
    patient_pseudonym: String,
    #[serde(default)]
    sweep: bool,
    /// A worklist item's accession number: the exam is of that scheduled patient.
    #[serde(default)]
    accession_number: Option<String>,
}

fn outcome_response(r: Result<CommandOutcome, String>) -> ApiResult {
    match r {
        Ok(o) if o.accepted => {
            Ok((StatusCode::ACCEPTED, Json(json!({ "exam_id": o.exam_id, "message": o.message }))).into_response())
        }
        Ok(o) => Err(ApiError::new(StatusCode::CONFLICT, o.message)),
        Err(e) => Err(ApiError::new(StatusCode::SERVICE_UNAVAILABLE, format!("the planner did not answer: {e}"))),
    }
}

fn outcome_text(r: &Result<CommandOutcome, String>) -> String {
    match r {
        Ok(o) if o.accepted => "ok".into(),
        Ok(o) => format!("refused: {}", o.message),
        Err(e) => format!("failed: {e}"),
    }
}

async fn start_exam(
    State(g): State<Arc<Gateway>>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    let (_, s) = changing(&g, &headers)?;
    operator(&s, "starting an exam")?;
    let b: StartBody = parse(&headers, body)?;
    check_pseudonym(&b.patient_pseudonym)?;
    let item = match &b.accession_number {
        None => None,
        Some(a) => Some(g.backend.worklist_item(a).ok_or_else(|| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("accession_number {a:?} is not on the worklist (refresh it: GET /api/worklist)"),
            )
        })?),
    };
    let r = g.backend.start_exam(b.patient_pseudonym.clone(), b.sweep, s.user.clone()).await;
    if let Some(o) = r.as_ref().ok().filter(|o| o.accepted) {
        g.backend.exam_started(&o.exam_id, &s.user, item.as_ref());
    }
    let detail = match &b.accession_number {
        Some(a) => format!("{} (worklist accession {a})", b.patient_pseudonym),
        None => b.patient_pseudonym.clone(),
    };
    g.audit(&s.user, "exam.start", &detail, &outcome_text(&r));
    outcome_response(r)
}

async fn worklist(State(g): State<Arc<Gateway>>, headers: HeaderMap) -> ApiResult {
    let (_, s) = session(&g, &headers)?;
    let r = g.backend.worklist().await;
    let outcome = r.as_ref().map_or_else(|e| format!("failed: {e}"), |items| format!("{} item(s)", items.len()));
    g.audit(&s.user, "worklist.query", "", &outcome);
    r.map(|items| Json(json!({ "items": items })).into_response())
        .map_err(|e| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, format!("worklist: {e}")))
}

async fn pacs_status(State(g): State<Arc<Gateway>>, headers: HeaderMap) -> ApiResult {
    session(&g, &headers)?;
    Ok(Json(g.backend.pacs_status()).into_response())
}

async fn pacs_retry(State(g): State<Arc<Gateway>>, Path(id): Path<String>, headers: HeaderMap) -> ApiResult {
    let (_, s) = changing(&g, &headers)?;
    operator(&s, "sending an exam to the PACS again")?;
    check_exam_id(&id)?;
    let r = g.backend.pacs_retry(&id, &s.user);
    let outcome = r.as_ref().map_or_else(|e| format!("failed: {e}"), |n| format!("{n} object(s) queued again"));
    g.audit(&s.user, "pacs.retry", &id, &outcome);
    r.map(|n| (StatusCode::ACCEPTED, Json(json!({ "requeued": n }))).into_response())
        .map_err(|e| ApiError::new(StatusCode::CONFLICT, e))
}

async fn report_pdf(State(g): State<Arc<Gateway>>, Path(id): Path<String>, headers: HeaderMap) -> ApiResult {
    let (_, s) = session(&g, &headers)?;
    check_exam_id(&id)?;
    let report = g.backend.exam(&id).ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no exam {id}")))?;
    let jpeg = g.backend.best_frame(&id);
    let printed = format!("printed {} by {}", crate::pacs::utc_text((g.now_s() * 1e9) as u64), s.user);
    let pdf = crate::pacs::printable_report(&report, jpeg.as_deref(), &g.backend.pacs_status(), &printed)
        .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, format!("report of {id}: {e}")))?;
    g.audit(&s.user, "report.print", &id, "ok");
    let disposition = format!("inline; filename=\"aorta-{id}.pdf\"");
    Ok(([(header::CONTENT_TYPE, "application/pdf".to_owned()), (header::CONTENT_DISPOSITION, disposition)], pdf)
        .into_response())
}

async fn abort_exam(State(g): State<Arc<Gateway>>, Path(id): Path<String>, headers: HeaderMap) -> ApiResult {
    let (_, s) = changing(&g, &headers)?;
    operator(&s, "aborting an exam")?;
    check_exam_id(&id)?;
    let r = g.backend.abort_exam(id.clone(), s.user.clone()).await;
    g.audit(&s.user, "exam.abort", &id, &outcome_text(&r));
    outcome_response(r)
}

async fn estop_engage(State(g): State<Arc<Gateway>>, headers: HeaderMap) -> ApiResult {
    // Every logged-in user, always: no role check, and no wait on the user database.
    let (_, s) = changing_or(&g, &headers, Unreadable::Trust)?;
    let r = g.backend.estop(true, s.user.clone()).await;
    g.audit(&s.user, "estop.engage", "", r.as_ref().map_or_else(|e| format!("failed: {e}"), |()| "ok".into()).as_str());
    r.map(|()| Json(json!({ "estop": "engaged" })).into_response())
        .map_err(|e| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, format!("e-stop not sent: {e}")))
}

async fn estop_reset(State(g): State<Arc<Gateway>>, headers: HeaderMap) -> ApiResult {
    let (_, s) = changing(&g, &headers)?;
    operator(&s, "resetting the e-stop")?;
    let r = g.backend.estop(false, s.user.clone()).await;
    g.audit(&s.user, "estop.reset", "", r.as_ref().map_or_else(|e| format!("failed: {e}"), |()| "ok".into()).as_str());
    r.map(|()| Json(json!({ "estop": "reset requested" })).into_response())
        .map_err(|e| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, format!("reset not sent: {e}")))
}

async fn list_exams(State(g): State<Arc<Gateway>>, headers: HeaderMap) -> ApiResult {
    session(&g, &headers)?;
    Ok(Json(json!({ "exams": g.backend.exams() })).into_response())
}

async fn get_exam(State(g): State<Arc<Gateway>>, Path(id): Path<String>, headers: HeaderMap) -> ApiResult {
    session(&g, &headers)?;
    check_exam_id(&id)?;
    g.backend
        .exam(&id)
        .map(|r| Json(r).into_response())
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no exam {id}")))
}

async fn recording(State(g): State<Arc<Gateway>>, Path(id): Path<String>, headers: HeaderMap) -> ApiResult {
    session(&g, &headers)?;
    check_exam_id(&id)?;
    let path = g
        .backend
        .recording(&id)
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no recording of {id}")))?;
    let unreadable =
        |e: std::io::Error| ApiError::new(StatusCode::NOT_FOUND, format!("recording of {id} unreadable: {e}"));
    let file = tokio::fs::File::open(&path).await.map_err(unreadable)?;
    let length = file.metadata().await.map_err(unreadable)?.len();
    // Streamed in chunks: recordings are tens of megabytes.
    let mut r = Body::from_stream(tokio_util::io::ReaderStream::new(file)).into_response();
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/octet-stream"));
    h.insert(header::CONTENT_LENGTH, HeaderValue::from(length));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{id}.mcap\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(r)
}

async fn best_frame(State(g): State<Arc<Gateway>>, Path(id): Path<String>, headers: HeaderMap) -> ApiResult {
    session(&g, &headers)?;
    check_exam_id(&id)?;
    let jpeg = g
        .backend
        .best_frame(&id)
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no frame kept for {id}")))?;
    // Cache-Control: no-store, as every /api answer (see `no_store`).
    Ok(([(header::CONTENT_TYPE, "image/jpeg")], jpeg).into_response())
}

/// A browser's `Origin` must be this server (no other site may open a stream with the cookie).
fn same_origin(headers: &HeaderMap) -> Result<(), ApiError> {
    let Some(origin) = headers.get(header::ORIGIN) else { return Ok(()) };
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or_default();
    let origin_host = origin.to_str().ok().and_then(|o| o.split_once("://")).map(|(_, h)| h);
    if origin_host.is_some_and(|o| !host.is_empty() && o == host) {
        Ok(())
    } else {
        Err(ApiError::new(StatusCode::FORBIDDEN, format!("origin {origin:?} is not this gateway ({host})")))
    }
}

/// How often an open stream checks that its session is still alive.
const SESSION_CHECK: Duration = Duration::from_secs(2);
/// Frames queued per page before the oldest are dropped.
const PAGE_QUEUE: usize = 256;

async fn live(
    State(g): State<Arc<Gateway>>,
    headers: HeaderMap,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> ApiResult {
    let (token, s) = session(&g, &headers)?;
    same_origin(&headers)?;
    let ws =
        ws.map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, format!("/api/live is a WebSocket: {}", e.body_text())))?;
    tracing::info!(user = %s.user, "live stream opened");
    Ok(ws.max_message_size(MAX_REQUEST_BYTES).on_upgrade(move |socket| stream(g, socket, token)))
}

fn message(f: &LiveFrame) -> Message {
    match f {
        LiveFrame::Text(t) => Message::Text(t.clone().into()),
        LiveFrame::Binary(b) => Message::Binary(Bytes::from(b.clone())),
    }
}

/// Forwards one topic to a page's queue; a full queue drops (and counts) the frame.
async fn forward(g: Arc<Gateway>, mut rx: broadcast::Receiver<Arc<LiveFrame>>, tx: mpsc::Sender<Arc<LiveFrame>>) {
    loop {
        match rx.recv().await {
            Ok(f) => match tx.try_send(f) {
                Ok(()) => {}
                Err(mpsc::error::TrySendError::Full(_)) => {
                    g.live.dropped.fetch_add(1, Ordering::Relaxed);
                }
                Err(mpsc::error::TrySendError::Closed(_)) => return,
            },
            Err(broadcast::error::RecvError::Lagged(n)) => {
                g.live.dropped.fetch_add(n, Ordering::Relaxed);
            }
            Err(broadcast::error::RecvError::Closed) => return,
        }
    }
}

/// One page's stream: its requests in, its topics' frames out, until it leaves or its session
/// ends.
async fn stream(g: Arc<Gateway>, mut socket: WebSocket, token: String) {
    g.live.connected.fetch_add(1, Ordering::Relaxed);
    let (tx, mut rx) = mpsc::channel::<Arc<LiveFrame>>(PAGE_QUEUE);
    let mut forwards: Vec<tokio::task::JoinHandle<()>> = Vec::new();
    let mut check = tokio::time::interval(SESSION_CHECK);
    loop {
        let reply = tokio::select! {
            m = socket.recv() => match m {
                Some(Ok(Message::Text(t))) => match parse_request(t.as_str()) {
                    Ok(topics) => {
                        forwards.drain(..).for_each(|f| f.abort());
                        let mut names = Vec::new();
                        let mut failed = Vec::new();
                        for t in topics {
                            match g.backend.live(t).await {
                                Ok(brx) => {
                                    forwards.push(tokio::spawn(forward(g.clone(), brx, tx.clone())));
                                    names.push(t.name());
                                }
                                Err(e) => failed.push(format!("{}: {e}", t.name())),
                            }
                        }
                        Some(LiveFrame::Text(json!({ "subscribed": names, "failed": failed }).to_string()))
                    }
                    Err(e) => {
                        g.live.rejected.fetch_add(1, Ordering::Relaxed);
                        Some(error_frame(&e))
                    }
                },
                Some(Ok(Message::Binary(_))) => {
                    g.live.rejected.fetch_add(1, Ordering::Relaxed);
                    Some(error_frame("pages send text requests only: {\"subscribe\": [names]}"))
                }
                Some(Ok(Message::Ping(_) | Message::Pong(_))) => None,
                Some(Ok(Message::Close(_)) | Err(_)) | None => break,
            },
            Some(f) = rx.recv() => Some((*f).clone()),
            _ = check.tick() => {
                // Liveness only: stream traffic is not the user's use, so it must not keep the
                // session from idling out.
                let live = lock(&g.sessions).live(&token, g.now_s());
                let ended = match live {
                    None => Some("session ended: log in again".to_owned()),
                    Some(s) => current(&g, &token, s, Unreadable::Refuse).err().map(|e| e.message),
                };
                if let Some(why) = ended {
                    let _ = socket.send(message(&error_frame(&why))).await;
                    break;
                }
                None
            }
        };
        if let Some(f) = reply
            && socket.send(message(&f)).await.is_err()
        {
            break;
        }
    }
    forwards.into_iter().for_each(|f| f.abort());
    g.live.connected.fetch_sub(1, Ordering::Relaxed);
}

fn content_type(path: &str) -> &'static str {
    match path.rsplit_once('.').map(|(_, e)| e) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("svg") => "image/svg+xml",
        Some("png") => "image/png",
        Some("ico") => "image/x-icon",
        Some("json" | "map") => "application/json",
        Some("woff2") => "font/woff2",
        _ => "application/octet-stream",
    }
}

/// The dashboard: the built assets under the web root, `index.html` at `/`.
async fn dashboard(State(g): State<Arc<Gateway>>, method: Method, uri: Uri) -> Response {
    let path = uri.path();
    if path == "/api" || path.starts_with("/api/") {
        return ApiError::new(StatusCode::NOT_FOUND, "no such API route (see /api/openapi.json)").into_response();
    }
    if method != Method::GET && method != Method::HEAD {
        return ApiError::new(StatusCode::METHOD_NOT_ALLOWED, "the dashboard's pages are read with GET")
            .into_response();
    }
    let rel = if path == "/" { "index.html" } else { path.trim_start_matches('/') };
    let safe = rel.split('/').all(|seg| !seg.is_empty() && !seg.starts_with('.')) && !rel.contains('\\');
    if !safe {
        return ApiError::new(StatusCode::NOT_FOUND, format!("no page {path}")).into_response();
    }
    match tokio::fs::read(g.web_root.join(rel)).await {
        Ok(bytes) => {
            // Hashed asset names never change; the page itself is always fetched fresh.
            let cache = if rel.starts_with("assets/") { "public, max-age=31536000, immutable" } else { "no-cache" };
            let headers = [
                (header::CONTENT_TYPE, content_type(rel)),
                (header::CACHE_CONTROL, cache),
                (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
                (header::X_FRAME_OPTIONS, "DENY"),
                (
                    header::CONTENT_SECURITY_POLICY,
                    "default-src 'self'; img-src 'self' blob: data:; style-src 'self' 'unsafe-inline'; connect-src 'self'",
                ),
            ];
            (headers, bytes).into_response()
        }
        Err(_) if rel == "index.html" => ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "the dashboard is not built in {}: run services/gateway/web/build (or set service.web_root)",
                g.web_root.display()
            ),
        )
        .into_response(),
        Err(_) => ApiError::new(StatusCode::NOT_FOUND, format!("no page {path}")).into_response(),
    }
}

async fn health(State(g): State<Arc<Gateway>>) -> Response {
    let mut h = g.backend.health();
    let c = &g.live;
    h["live"] = json!({
        "connected": c.connected.load(Ordering::Relaxed),
        "rejected": c.rejected.load(Ordering::Relaxed),
        "dropped": c.dropped.load(Ordering::Relaxed),
    });
    Json(h).into_response()
}

async fn openapi() -> Response {
    Json(openapi_document()).into_response()
}

async fn method_not_allowed() -> ApiError {
    ApiError::new(StatusCode::METHOD_NOT_ALLOWED, "method not allowed on this route (see /api/openapi.json)")
}

/// The API's routes (method, path), as the OpenAPI document lists them.
pub const ROUTES: [(&str, &str); 19] = [
    ("post", "/api/login"),
    ("post", "/api/logout"),
    ("get", "/api/session"),
    ("post", "/api/exams"),
    ("get", "/api/exams"),
    ("get", "/api/exams/{id}"),
    ("post", "/api/exams/{id}/abort"),
    ("get", "/api/exams/{id}/recording.mcap"),
    ("get", "/api/exams/{id}/best-frame.jpg"),
    ("get", "/api/exams/{id}/report.pdf"),
    ("post", "/api/exams/{id}/pacs/retry"),
    ("get", "/api/worklist"),
    ("get", "/api/pacs"),
    ("post", "/api/estop"),
    ("post", "/api/estop/reset"),
    ("get", "/api/health"),
    ("get", "/api/openapi.json"),
    ("get", "/api/audit"),
    ("get", "/api/live"),
];

async fn audit(State(g): State<Arc<Gateway>>, headers: HeaderMap) -> ApiResult {
    let (_, s) = session(&g, &headers)?;
    operator(&s, "reading the audit log")?;
    Ok(Json(json!({ "audit": g.audit_log(200) })).into_response())
}

/// Every `/api` answer, errors and downloads included, is for its session only and changes:
/// no cache (browser or proxy) may keep it. The dashboard's assets keep their own headers.
async fn no_store(req: Request, next: Next) -> Response {
    let path = req.uri().path();
    let api = path == "/api" || path.starts_with("/api/");
    let mut r = next.run(req).await;
    if api {
        r.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    }
    r
}

/// The API router over `gateway`.
pub fn router(gateway: Arc<Gateway>) -> Router {
    Router::new()
        .route("/api/login", post(login))
        .route("/api/logout", post(logout))
        .route("/api/session", get(whoami))
        .route("/api/exams", post(start_exam).get(list_exams))
        .route("/api/exams/{id}", get(get_exam))
        .route("/api/exams/{id}/abort", post(abort_exam))
        .route("/api/exams/{id}/recording.mcap", get(recording))
        .route("/api/exams/{id}/best-frame.jpg", get(best_frame))
        .route("/api/exams/{id}/report.pdf", get(report_pdf))
        .route("/api/exams/{id}/pacs/retry", post(pacs_retry))
        .route("/api/worklist", get(worklist))
        .route("/api/pacs", get(pacs_status))
        .route("/api/estop", post(estop_engage))
        .route("/api/estop/reset", post(estop_reset))
        .route("/api/health", get(health))
        .route("/api/openapi.json", get(openapi))
        .route("/api/audit", get(audit))
        .route("/api/live", get(live))
        .fallback(dashboard)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(middleware::from_fn(no_store))
        .with_state(gateway)
}

/// The OpenAPI 3.1 document of [`router`].
pub fn openapi_document() -> Value {
    let err = json!({ "description": "error", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Error" } } } });
    let csrf = json!([{ "in": "header", "name": "X-CSRF-Token", "required": true, "schema": { "type": "string" } }]);
    let id = json!({ "in": "path", "name": "id", "required": true, "schema": { "type": "string" } });
    let ok = |d: &str| json!({ "description": d });
    json!({
        "openapi": "3.1.0",
        "info": { "title": "aorta gateway", "version": env!("CARGO_PKG_VERSION"),
                  "description": "Watch and drive an aorta screening cell. State-changing requests need the session cookie (exactly one: several are a 400) and its CSRF token; JSON bodies need Content-Type: application/json (else 415). Every answer is Cache-Control: no-store." },
        "components": {
            "securitySchemes": { "session": { "type": "apiKey", "in": "cookie", "name": SESSION_COOKIE } },
            "schemas": {
                "Error": { "type": "object", "required": ["error"], "properties": { "error": { "type": "string" }, "retry_after_s": { "type": "number" } } },
                "Login": { "type": "object", "required": ["username", "password"], "additionalProperties": false,
                           "properties": { "username": { "type": "string" }, "password": { "type": "string" } } },
                "Session": { "type": "object", "properties": { "user": { "type": "string" }, "role": { "enum": ["viewer", "operator"] }, "csrf": { "type": "string" } } },
                "StartExam": { "type": "object", "required": ["patient_pseudonym"], "additionalProperties": false,
                               "properties": { "patient_pseudonym": { "type": "string", "pattern": "^[A-Z]{1,12}-?[0-9]{1,12}$" }, "sweep": { "type": "boolean" },
                                               "accession_number": { "type": "string", "description": "a worklist item's: the exam is of that scheduled patient" } } }
            }
        },
        "paths": {
            "/api/login": { "post": { "summary": "Log in; sets the session cookie",
                "requestBody": { "required": true, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Login" } } } },
                "responses": { "200": { "description": "logged in", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Session" } } } },
                               "400": err, "401": err, "415": err, "429": err, "503": err } } },
            "/api/logout": { "post": { "summary": "Log out", "security": [{ "session": [] }], "parameters": csrf, "responses": { "200": ok("logged out"), "401": err, "403": err } } },
            "/api/session": { "get": { "summary": "The caller's session and CSRF token", "security": [{ "session": [] }], "responses": { "200": ok("the session"), "401": err } } },
            "/api/exams": {
                "post": { "summary": "Start an exam (operator)", "security": [{ "session": [] }], "parameters": csrf,
                          "requestBody": { "required": true, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/StartExam" } } } },
                          "responses": { "202": ok("started: {exam_id, message}"), "400": err, "401": err, "403": err, "409": err, "415": err, "503": err } },
                "get": { "summary": "Exams seen, newest first", "security": [{ "session": [] }], "responses": { "200": ok("{exams: [...]}"), "401": err } } },
            "/api/exams/{id}": { "get": { "summary": "An exam's report", "security": [{ "session": [] }], "parameters": [id], "responses": { "200": ok("the report"), "400": err, "401": err, "404": err } } },
            "/api/exams/{id}/abort": { "post": { "summary": "Abort an exam (operator)", "security": [{ "session": [] }],
                "parameters": [id, csrf[0]], "responses": { "202": ok("aborting"), "400": err, "401": err, "403": err, "409": err, "503": err } } },
            "/api/exams/{id}/recording.mcap": { "get": { "summary": "The exam's MCAP recording", "security": [{ "session": [] }], "parameters": [id],
                "responses": { "200": { "description": "MCAP", "content": { "application/octet-stream": {} } }, "401": err, "404": err } } },
            "/api/exams/{id}/best-frame.jpg": { "get": { "summary": "The exam's best frame: the preview with the overlay of its most confident measurement", "security": [{ "session": [] }], "parameters": [id],
                "responses": { "200": { "description": "JPEG", "content": { "image/jpeg": {} } }, "401": err, "404": err } } },
            "/api/exams/{id}/report.pdf": { "get": { "summary": "The printable report: one A4 page (identifiers, best frame, diameters, classification, recommendation and its guideline, device)", "security": [{ "session": [] }], "parameters": [id],
                "responses": { "200": { "description": "PDF", "content": { "application/pdf": {} } }, "401": err, "404": err, "422": err } } },
            "/api/exams/{id}/pacs/retry": { "post": { "summary": "Queue the exam's objects the PACS refused again (operator)", "security": [{ "session": [] }],
                "parameters": [id, csrf[0]], "responses": { "202": ok("{requeued: n}"), "401": err, "403": err, "409": err } } },
            "/api/worklist": { "get": { "summary": "The PACS's modality worklist (C-FIND): the scheduled screenings", "security": [{ "session": [] }], "responses": { "200": ok("{items: [...]}"), "401": err, "503": err } } },
            "/api/pacs": { "get": { "summary": "The PACS link: configuration and the outbox (pending, stored, rejected, last failure)", "security": [{ "session": [] }], "responses": { "200": ok("{enabled, address, pending, stored, rejected, ...}"), "401": err } } },
            "/api/estop": { "post": { "summary": "Engage the e-stop (any logged-in user)", "security": [{ "session": [] }], "parameters": csrf, "responses": { "200": ok("engaged"), "401": err, "403": err, "503": err } } },
            "/api/estop/reset": { "post": { "summary": "Ask the robot to reset a latched e-stop (operator)", "security": [{ "session": [] }], "parameters": csrf, "responses": { "200": ok("reset requested"), "401": err, "403": err, "503": err } } },
            "/api/health": { "get": { "summary": "Liveliness of every service", "responses": { "200": ok("{services: {...}}") } } },
            "/api/openapi.json": { "get": { "summary": "This document", "responses": { "200": ok("OpenAPI 3.1") } } },
            "/api/audit": { "get": { "summary": "The latest 200 audit rows (operator)", "security": [{ "session": [] }], "responses": { "200": ok("{audit: [{t_ns, user, action, detail, outcome, count}]}"), "401": err, "403": err } } },
            "/api/live": { "get": { "summary": "WebSocket of live streams: send {\"subscribe\": [names]} (robot/state, us/preview, perception/aorta, planner/status, exam/report, mpc/safety, mpc/diag, estop, robot/diag, health); telemetry arrives as JSON {topic, data}, previews as binary (u32 LE header length, JSON header, JPEG)",
                "security": [{ "session": [] }], "responses": { "101": ok("switching to WebSocket"), "400": err, "401": err, "403": err } } }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::http::Request;
    use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
    use tower::ServiceExt;

    /// Records every command; `down` makes it fail like an unreachable planner.
    #[derive(Default)]
    struct Recorder {
        commands: Mutex<Vec<String>>,
        down: std::sync::atomic::AtomicBool,
    }

    impl Backend for Recorder {
        fn start_exam(&self, p: String, sweep: bool, user: String) -> BoxFuture<'_, Result<CommandOutcome, String>> {
            Box::pin(async move {
                if self.down.load(Ordering::Relaxed) {
                    return Err("no reply within 5 s".into());
                }
                let mut c = lock(&self.commands);
                let busy = c.iter().any(|x| x.starts_with("start"));
                c.push(format!("start {p} sweep={sweep} by {user}"));
                Ok(CommandOutcome {
                    accepted: !busy,
                    exam_id: "EX-1".into(),
                    message: if busy { "an exam is already running".into() } else { "started".into() },
                })
            })
        }
        fn abort_exam(&self, id: String, user: String) -> BoxFuture<'_, Result<CommandOutcome, String>> {
            Box::pin(async move {
                lock(&self.commands).push(format!("abort {id} by {user}"));
                Ok(CommandOutcome { accepted: true, exam_id: id, message: "aborting".into() })
            })
        }
        fn estop(&self, engaged: bool, user: String) -> BoxFuture<'_, Result<(), String>> {
            Box::pin(async move {
                lock(&self.commands).push(format!("estop {engaged} by {user}"));
                Ok(())
            })
        }
        fn exams(&self) -> Vec<Value> {
            vec![json!({ "exam_id": "EX-1" })]
        }
        fn exam(&self, id: &str) -> Option<Value> {
            (id == "EX-1").then(|| json!({ "exam_id": "EX-1", "outcome": "measured" }))
        }
        fn recording(&self, _: &str) -> Option<PathBuf> {
            None
        }
        fn health(&self) -> Value {
            json!({ "services": { "planner": true } })
        }
        fn live(&self, _: LiveTopic) -> BoxFuture<'_, Result<broadcast::Receiver<Arc<LiveFrame>>, String>> {
            Box::pin(async { Err("no live data in this test".into()) })
        }
        fn best_frame(&self, id: &str) -> Option<Vec<u8>> {
            (id == "EX-1").then(|| vec![0xff, 0xd8, 0xff])
        }
    }

    struct Rig {
        app: Router,
        backend: Arc<Recorder>,
        gateway: Arc<Gateway>,
        clock: Arc<AtomicU64>,
        _web: tempfile::TempDir,
    }

    fn rig() -> Rig {
        rig_with(UserStore::in_memory().unwrap(), AuthSettings::default())
    }

    /// A rig over `users` (with "op" and "viewer" added) and `auth`.
    fn rig_with(mut users: UserStore, auth: AuthSettings) -> Rig {
        users.add("op", Role::Operator, "operator password", 1).unwrap();
        users.add("viewer", Role::Viewer, "viewer password", 1).unwrap();
        let backend = Arc::new(Recorder::default());
        let clock = Arc::new(AtomicU64::new(1000f64.to_bits()));
        let c = clock.clone();
        let web = tempfile::tempdir().unwrap();
        std::fs::create_dir(web.path().join("assets")).unwrap();
        std::fs::write(web.path().join("index.html"), "<!doctype html><title>aorta</title>").unwrap();
        std::fs::write(web.path().join("assets/app-1234.js"), "console.log(1)").unwrap();
        std::fs::write(web.path().join(".secret"), "hidden").unwrap();
        let gateway = Gateway::new(
            users,
            auth,
            backend.clone(),
            Arc::new(move || f64::from_bits(c.load(Ordering::Relaxed))),
            web.path().to_owned(),
        )
        .unwrap();
        Rig { app: router(gateway.clone()), backend, gateway, clock, _web: web }
    }

    impl Rig {
        fn advance(&self, s: f64) {
            let now = f64::from_bits(self.clock.load(Ordering::Relaxed));
            self.clock.store((now + s).to_bits(), Ordering::Relaxed);
        }

        async fn call(
            &self,
            method: &str,
            uri: &str,
            auth: Option<&(String, String)>,
            body: &str,
        ) -> (StatusCode, HeaderMap, Value) {
            let (status, headers, bytes) = self.raw(method, uri, auth, body, &[]).await;
            (status, headers, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
        }

        async fn raw(
            &self,
            method: &str,
            uri: &str,
            auth: Option<&(String, String)>,
            body: &str,
            extra: &[(&str, &str)],
        ) -> (StatusCode, HeaderMap, Bytes) {
            let mut req = Request::builder().method(method).uri(uri);
            if !extra.iter().any(|(k, _)| k.eq_ignore_ascii_case("content-type")) {
                req = req.header(header::CONTENT_TYPE, "application/json");
            }
            if let Some((cookie, csrf)) = auth {
                req = req.header(header::COOKIE, format!("theme=dark; {SESSION_COOKIE}={cookie}"));
                if !csrf.is_empty() {
                    req = req.header(CSRF_HEADER, csrf);
                }
            }
            for (k, v) in extra {
                req = req.header(*k, *v);
            }
            let r = self.app.clone().oneshot(req.body(Body::from(body.to_owned())).unwrap()).await.unwrap();
            let (status, headers) = (r.status(), r.headers().clone());
            (status, headers, axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap())
        }

        /// Logs in; returns (cookie token, csrf).
        async fn login(&self, user: &str, password: &str) -> (String, String) {
            let (status, headers, body) = self
                .call("POST", "/api/login", None, &json!({ "username": user, "password": password }).to_string())
                .await;
            assert_eq!(status, StatusCode::OK, "{body}");
            let cookie = headers.get(header::SET_COOKIE).unwrap().to_str().unwrap().to_owned();
            assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"), "{cookie}");
            let token = cookie.split(';').next().unwrap().split_once('=').unwrap().1.to_owned();
            (token, body["csrf"].as_str().unwrap().to_owned())
        }
    }

    #[tokio::test]
    async fn login_sessions_csrf_and_roles() {
        let r = rig();
        let (s, _, b) = r.call("POST", "/api/login", None, r#"{"username":"op","password":"wrong password"}"#).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED);
        assert_eq!(b["error"], "wrong user name or password");
        let op = r.login("op", "operator password").await;
        let (s, _, b) = r.call("GET", "/api/session", Some(&(op.0.clone(), String::new())), "").await;
        assert_eq!((s, b["user"].as_str(), b["role"].as_str()), (StatusCode::OK, Some("op"), Some("operator")));

        // A state-changing request without (or with a wrong) CSRF token is refused.
        let start = r#"{"patient_pseudonym":"IT-0001","sweep":true}"#;
        let (s, _, b) = r.call("POST", "/api/exams", Some(&(op.0.clone(), String::new())), start).await;
        assert_eq!(s, StatusCode::FORBIDDEN, "{b}");
        assert!(b["error"].as_str().unwrap().contains("CSRF"));
        let (s, _, _) = r.call("POST", "/api/exams", Some(&(op.0.clone(), "forged".into())), start).await;
        assert_eq!(s, StatusCode::FORBIDDEN);
        assert!(lock(&r.backend.commands).is_empty(), "nothing reached the planner");
        let (s, _, b) = r.call("POST", "/api/exams", Some(&op), start).await;
        assert_eq!((s, b["exam_id"].as_str()), (StatusCode::ACCEPTED, Some("EX-1")), "{b}");
        let (s, _, b) = r.call("POST", "/api/exams", Some(&op), start).await;
        assert_eq!(s, StatusCode::CONFLICT);
        assert!(b["error"].as_str().unwrap().contains("already running"));

        // A viewer watches and may press the e-stop, nothing else.
        let viewer = r.login("viewer", "viewer password").await;
        let (s, _, b) = r.call("POST", "/api/exams", Some(&viewer), start).await;
        assert_eq!(s, StatusCode::FORBIDDEN);
        assert!(b["error"].as_str().unwrap().contains("operator role"), "{b}");
        assert_eq!(r.call("POST", "/api/exams/EX-1/abort", Some(&viewer), "").await.0, StatusCode::FORBIDDEN);
        assert_eq!(r.call("POST", "/api/estop", Some(&viewer), "").await.0, StatusCode::OK);
        assert_eq!(r.call("POST", "/api/estop/reset", Some(&viewer), "").await.0, StatusCode::FORBIDDEN);
        assert_eq!(r.call("POST", "/api/estop/reset", Some(&op), "").await.0, StatusCode::OK);
        assert_eq!(r.call("POST", "/api/exams/EX-1/abort", Some(&op), "").await.0, StatusCode::ACCEPTED);
        let (s, _, b) = r.call("GET", "/api/exams", Some(&viewer), "").await;
        assert_eq!((s, b["exams"][0]["exam_id"].as_str()), (StatusCode::OK, Some("EX-1")));
        assert_eq!(r.call("GET", "/api/exams/EX-1", Some(&viewer), "").await.2["outcome"], "measured");
        assert_eq!(r.call("GET", "/api/exams/EX-9", Some(&viewer), "").await.0, StatusCode::NOT_FOUND);
        assert_eq!(r.call("GET", "/api/exams", None, "").await.0, StatusCode::UNAUTHORIZED);
        assert_eq!(r.call("GET", "/api/audit", Some(&viewer), "").await.0, StatusCode::FORBIDDEN);

        // What reached the planner and the robot, and the audit log of it all.
        let commands = lock(&r.backend.commands).clone();
        assert_eq!(
            commands,
            [
                "start IT-0001 sweep=true by op",
                "start IT-0001 sweep=true by op",
                "estop true by viewer",
                "estop false by op",
                "abort EX-1 by op"
            ]
        );
        let audit = r.gateway.audit_log(50);
        let actions: Vec<(String, String, String)> =
            audit.iter().rev().map(|e| (e.user.clone(), e.action.clone(), e.outcome.clone())).collect();
        assert!(actions.contains(&("op".into(), "exam.start".into(), "ok".into())), "{actions:?}");
        assert!(actions.iter().any(|a| a.1 == "exam.start" && a.2.starts_with("refused: an exam is already running")));
        assert!(actions.contains(&("viewer".into(), "estop.engage".into(), "ok".into())));
        assert!(actions.iter().any(|a| a.0 == "op" && a.1 == "login" && a.2.contains("wrong")));
        assert!(audit.iter().all(|e| e.t_ns == 1_000_000_000_000));

        // Logout ends the session; sessions expire when idle.
        assert_eq!(r.call("POST", "/api/logout", Some(&viewer), "").await.0, StatusCode::OK);
        assert_eq!(r.call("GET", "/api/session", Some(&viewer), "").await.0, StatusCode::UNAUTHORIZED);
        r.advance(AuthSettings::default().idle_timeout_s + 1.0);
        let (s, _, b) = r.call("GET", "/api/session", Some(&op), "").await;
        assert_eq!(s, StatusCode::UNAUTHORIZED);
        assert!(b["error"].as_str().unwrap().contains("expired"));
    }

    #[tokio::test]
    async fn worklist_pacs_and_printed_report_requests_are_answered_with_reasons_and_audited() {
        let r = rig();
        let op = r.login("op", "operator password").await;
        let viewer = r.login("viewer", "viewer password").await;
        let (s, _, b) = r.call("GET", "/api/worklist", Some(&viewer), "").await;
        assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE, "{b}");
        assert!(b["error"].as_str().unwrap().contains("service.pacs.worklist"), "{b}");
        let start = r#"{"patient_pseudonym":"IT-0001","accession_number":"ACC-7"}"#;
        let (s, _, b) = r.call("POST", "/api/exams", Some(&op), start).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{b}");
        assert!(b["error"].as_str().unwrap().contains("\"ACC-7\" is not on the worklist"), "{b}");
        assert!(lock(&r.backend.commands).is_empty(), "nothing reached the planner");
        assert_eq!(r.call("POST", "/api/exams/EX-1/pacs/retry", Some(&viewer), "").await.0, StatusCode::FORBIDDEN);
        let (s, _, b) = r.call("POST", "/api/exams/EX-1/pacs/retry", Some(&op), "").await;
        assert_eq!(s, StatusCode::CONFLICT, "{b}");
        assert!(b["error"].as_str().unwrap().contains("service.pacs.enabled"), "{b}");
        assert_eq!(r.call("GET", "/api/pacs", Some(&viewer), "").await.2["enabled"], false);
        assert_eq!(r.call("GET", "/api/pacs", None, "").await.0, StatusCode::UNAUTHORIZED);
        assert_eq!(r.call("GET", "/api/exams/EX-9/report.pdf", Some(&viewer), "").await.0, StatusCode::NOT_FOUND);
        assert_eq!(r.call("GET", "/api/exams/bad%20id/report.pdf", Some(&viewer), "").await.0, StatusCode::BAD_REQUEST);
        // The fake's best frame is not a JPEG: the PDF is refused naming why, never a 500.
        let (s, _, b) = r.call("GET", "/api/exams/EX-1/report.pdf", Some(&viewer), "").await;
        assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{b}");
        assert!(b["error"].as_str().unwrap().contains("best frame"), "{b}");
        let audit = r.gateway.audit_log(50);
        let has = |action: &str, outcome: &str| audit.iter().any(|e| e.action == action && e.outcome.contains(outcome));
        assert!(has("worklist.query", "failed: no worklist"), "{audit:?}");
        assert!(has("pacs.retry", "failed: no PACS"), "{audit:?}");
    }

    #[tokio::test]
    async fn names_are_refused_as_pseudonyms_saying_what_is_expected() {
        let r = rig();
        let op = r.login("op", "operator password").await;
        for name in ["JohnSmith", "Max-Mustermann", "Mueller_Hans_1957-03-12"] {
            let body = json!({ "patient_pseudonym": name }).to_string();
            let (s, _, b) = r.call("POST", "/api/exams", Some(&op), &body).await;
            assert_eq!(s, StatusCode::BAD_REQUEST, "{name}: {b}");
            let e = b["error"].as_str().unwrap_or_default();
            assert!(e.contains("not a pseudonym") && e.contains("e.g. IT-0001"), "{e}");
        }
        assert!(lock(&r.backend.commands).is_empty(), "nothing reached the planner");
    }

    #[tokio::test]
    async fn bad_input_gets_a_json_4xx_never_a_500() {
        let r = rig();
        let op = r.login("op", "operator password").await;
        let cases: [(&str, &str, &str, StatusCode, &str); 9] = [
            ("POST", "/api/login", "not json", StatusCode::BAD_REQUEST, "invalid JSON"),
            ("POST", "/api/login", r#"{"username":"op"}"#, StatusCode::BAD_REQUEST, "password"),
            (
                "POST",
                "/api/exams",
                r#"{"patient_pseudonym":"John Smith"}"#,
                StatusCode::BAD_REQUEST,
                "patient_pseudonym",
            ),
            ("POST", "/api/exams", r#"{"patient_pseudonym":"P1","speed":9}"#, StatusCode::BAD_REQUEST, "speed"),
            ("POST", "/api/exams", r#"{"patient_pseudonym":"P1","sweep":"yes"}"#, StatusCode::BAD_REQUEST, "sweep"),
            ("POST", "/api/exams/..%2Fetc/abort", "", StatusCode::BAD_REQUEST, "malformed"),
            ("GET", "/api/exams/EX-1/recording.mcap", "", StatusCode::NOT_FOUND, "no recording"),
            ("GET", "/api/nothing", "", StatusCode::NOT_FOUND, "no such API route"),
            ("DELETE", "/api/exams", "", StatusCode::METHOD_NOT_ALLOWED, "method not allowed"),
        ];
        for (method, uri, body, status, says) in cases {
            let (s, _, b) = r.call(method, uri, Some(&op), body).await;
            assert_eq!(s, status, "{method} {uri} {body}: {b}");
            assert!(b["error"].as_str().is_some_and(|e| e.contains(says)), "{method} {uri}: {b}");
        }
        let huge = format!(r#"{{"patient_pseudonym":"{}"}}"#, "P".repeat(MAX_BODY_BYTES));
        let (s, _, b) = r.call("POST", "/api/exams", Some(&op), &huge).await;
        assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE, "{b}");
        assert!(b["error"].is_string());
        r.backend.down.store(true, Ordering::Relaxed);
        let (s, _, b) = r.call("POST", "/api/exams", Some(&op), r#"{"patient_pseudonym":"P1"}"#).await;
        assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE);
        assert!(b["error"].as_str().unwrap().contains("did not answer"));
    }

    const RIGHT: &str = r#"{"username":"op","password":"operator password"}"#;
    const WRONG: &str = r#"{"username":"op","password":"not the password"}"#;

    #[tokio::test]
    async fn failed_logins_back_off_and_the_right_password_works_after_the_backoff() {
        let r = rig();
        for _ in 0..AuthSettings::default().max_failures {
            assert_eq!(r.call("POST", "/api/login", None, WRONG).await.0, StatusCode::UNAUTHORIZED);
        }
        let (s, h, b) = r.call("POST", "/api/login", None, RIGHT).await;
        assert_eq!(s, StatusCode::TOO_MANY_REQUESTS, "even the right password: {b}");
        assert!(h.get(header::RETRY_AFTER).is_some() && b["retry_after_s"].as_f64().unwrap() > 0.0);
        r.advance(b["retry_after_s"].as_f64().unwrap());
        assert_eq!(r.call("POST", "/api/login", None, RIGHT).await.0, StatusCode::OK);
    }

    /// `n` logins with `body`, each a task of its own, as parallel clients' would be; the
    /// counter goes up as each one ends.
    fn spawn_logins(
        r: &Arc<Rig>,
        n: usize,
        body: &'static str,
        ended: &Arc<AtomicUsize>,
    ) -> Vec<tokio::task::JoinHandle<StatusCode>> {
        (0..n)
            .map(|_| {
                let (r, ended) = (r.clone(), ended.clone());
                tokio::spawn(async move {
                    let s = r.call("POST", "/api/login", None, body).await.0;
                    ended.fetch_add(1, Ordering::SeqCst);
                    s
                })
            })
            .collect()
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_estop_is_not_held_up_by_a_flood_of_logins() {
        // Parallel logins of one name would be refused past max_failures (they count until they
        // succeed): raised, so that all 16 check a password.
        let r = Arc::new(rig_with(
            UserStore::in_memory().unwrap(),
            AuthSettings { max_failures: 100, ..AuthSettings::default() },
        ));
        let op = r.login("op", "operator password").await;
        let ended = Arc::new(AtomicUsize::new(0));
        let logins = spawn_logins(&r, 16, RIGHT, &ended);
        // The e-stop is a request like the others: a task queued behind the logins.
        let estop = {
            let (r, ended) = (r.clone(), ended.clone());
            tokio::spawn(async move {
                let s = r.call("POST", "/api/estop", Some(&op), "").await.0;
                (s, ended.load(Ordering::SeqCst))
            })
        };
        let (status, logins_ended) = estop.await.unwrap();
        assert_eq!(status, StatusCode::OK);
        // Two hashes at a time: the last login ends after eight hash times, the e-stop needs
        // none. (Hashing on the async workers under the store's lock, it came after ~14.)
        assert!(logins_ended < 8, "the e-stop waited for {logins_ended} of 16 logins");
        for l in logins {
            assert_eq!(l.await.unwrap(), StatusCode::OK);
        }
        assert!(lock(&r.backend.commands).contains(&"estop true by op".to_owned()));
    }

    #[tokio::test]
    async fn a_full_login_queue_is_answered_503_with_retry_after() {
        let auth = AuthSettings { max_failures: 100, max_waiting_logins: 3, ..AuthSettings::default() };
        let r = Arc::new(rig_with(UserStore::in_memory().unwrap(), auth));
        // Every hashing permit taken: logins queue.
        let permits = u32::try_from(auth.max_concurrent_hashes).unwrap();
        let held = r.gateway.hashes.clone().acquire_many_owned(permits).await.unwrap();
        let ended = Arc::new(AtomicUsize::new(0));
        let queued = spawn_logins(&r, 3, RIGHT, &ended);
        while r.gateway.waiting_logins.load(Ordering::SeqCst) < 3 {
            tokio::task::yield_now().await;
        }
        let (s, h, b) = r.call("POST", "/api/login", None, RIGHT).await;
        assert_eq!(
            (s, b["error"].as_str()),
            (StatusCode::SERVICE_UNAVAILABLE, Some("too many logins in progress: try again"))
        );
        assert_eq!(h[header::RETRY_AFTER], "1");
        drop(held);
        for q in queued {
            assert_eq!(q.await.unwrap(), StatusCode::OK, "the queued ones get their turn");
        }
        assert_eq!(r.gateway.waiting_logins.load(Ordering::SeqCst), 0);
        assert!(r.gateway.audit_log(10).iter().any(|e| e.outcome == "refused: too many logins in progress"));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn parallel_wrong_logins_let_at_most_max_failures_reach_the_password_check() {
        let r = Arc::new(rig());
        let ended = Arc::new(AtomicUsize::new(0));
        let mut statuses = Vec::new();
        for l in spawn_logins(&r, 16, WRONG, &ended) {
            statuses.push(l.await.unwrap());
        }
        let checked = statuses.iter().filter(|s| **s == StatusCode::UNAUTHORIZED).count();
        let refused = statuses.iter().filter(|s| **s == StatusCode::TOO_MANY_REQUESTS).count();
        assert_eq!((checked, refused), (AuthSettings::default().max_failures, 16 - checked), "{statuses:?}");
    }

    #[tokio::test]
    async fn a_stranger_cannot_lock_a_known_user_out() {
        let r = rig();
        let max_backoff_s = AuthSettings::default().max_backoff_s;
        // From one address (a proxy's): 100 wrong passwords for "op", one a second, and 50
        // unknown names, which lock the address for unknown names.
        let mut refusals = Vec::new();
        for i in 0..100 {
            let (s, _, b) = r.call("POST", "/api/login", None, WRONG).await;
            assert!(matches!(s, StatusCode::UNAUTHORIZED | StatusCode::TOO_MANY_REQUESTS), "{s} {b}");
            if i < 50 {
                let guess = json!({ "username": format!("guess{i}"), "password": "not the password" }).to_string();
                let (s, _, b) = r.call("POST", "/api/login", None, &guess).await;
                assert!(matches!(s, StatusCode::UNAUTHORIZED | StatusCode::TOO_MANY_REQUESTS), "{s} {b}");
                if s == StatusCode::TOO_MANY_REQUESTS {
                    refusals.push(b);
                }
            }
            r.advance(1.0);
        }
        let (s, _, b) = r.call("POST", "/api/login", None, RIGHT).await;
        assert_eq!(s, StatusCode::TOO_MANY_REQUESTS, "backing off: {b}");
        let wait = b["retry_after_s"].as_f64().unwrap();
        assert!(wait <= max_backoff_s, "{b}");
        // A refusal for a known name reads like one for an unknown name.
        let wording = |b: &Value| b["error"].as_str().unwrap().split(" in ").next().unwrap().to_owned();
        assert!(refusals.iter().all(|u| wording(u) == wording(&b)), "{b} vs {refusals:?}");
        r.advance(max_backoff_s);
        assert_eq!(r.call("POST", "/api/login", None, RIGHT).await.0, StatusCode::OK);
        // That success cleared the address too: unknown names are checked again.
        let guess = r#"{"username":"guess-again","password":"not the password"}"#;
        assert_eq!(r.call("POST", "/api/login", None, guess).await.0, StatusCode::UNAUTHORIZED);
    }

    #[tokio::test]
    async fn logins_and_exam_starts_need_a_json_content_type() {
        let r = rig();
        for ct in ["text/plain", "application/x-www-form-urlencoded", ""] {
            let (s, _, b) = r.raw("POST", "/api/login", None, RIGHT, &[("content-type", ct)]).await;
            let b: Value = serde_json::from_slice(&b).unwrap();
            assert_eq!(s, StatusCode::UNSUPPORTED_MEDIA_TYPE, "{ct}: {b}");
            assert!(b["error"].as_str().unwrap().contains("application/json"), "{b}");
        }
        let (s, _, _) =
            r.raw("POST", "/api/login", None, RIGHT, &[("content-type", "Application/JSON; charset=utf-8")]).await;
        assert_eq!(s, StatusCode::OK);
        let op = r.login("op", "operator password").await;
        let start = r#"{"patient_pseudonym":"P1"}"#;
        let (s, _, _) = r.raw("POST", "/api/exams", Some(&op), start, &[("content-type", "text/plain")]).await;
        assert_eq!(s, StatusCode::UNSUPPORTED_MEDIA_TYPE);
        assert!(lock(&r.backend.commands).is_empty(), "nothing reached the planner");
    }

    #[tokio::test]
    async fn a_flood_of_refused_logins_with_huge_names_leaves_a_small_audit_log() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gateway.sqlite");
        let r = rig_with(UserStore::open(&path).unwrap(), AuthSettings::default());
        let body = json!({ "username": "n".repeat(16_000), "password": "not the password" }).to_string();
        for _ in 0..1000 {
            let s = r.call("POST", "/api/login", None, &body).await.0;
            assert!(matches!(s, StatusCode::UNAUTHORIZED | StatusCode::TOO_MANY_REQUESTS), "{s}");
        }
        let audit = r.gateway.audit_log(100);
        assert!(audit.len() <= 3, "{audit:?}");
        assert_eq!(audit.iter().map(|e| e.count).sum::<i64>(), 1000);
        assert!(audit.iter().all(|e| e.user == "<invalid name, 16000 bytes>"), "{audit:?}");
        let c = rusqlite::Connection::open(&path).unwrap();
        c.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(())).unwrap();
        let size = |suffix: &str| std::fs::metadata(format!("{}{suffix}", path.display())).map_or(0, |m| m.len());
        let bytes = size("") + size("-wal");
        assert!(bytes < 256 * 1024, "{bytes} bytes on disk");
    }

    #[tokio::test]
    async fn the_e_stop_works_when_the_user_database_cannot_be_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gateway.sqlite");
        let r = rig_with(UserStore::open(&path).unwrap(), AuthSettings::default());
        let viewer = r.login("viewer", "viewer password").await;
        // Another process breaks the file (a bad migration, an admin's mistake).
        rusqlite::Connection::open(&path).unwrap().execute_batch("ALTER TABLE users RENAME TO gone").unwrap();
        let (s, _, b) = r.call("GET", "/api/exams", Some(&viewer), "").await;
        assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE, "the account cannot be checked: {b}");
        assert_eq!(r.call("POST", "/api/estop", Some(&viewer), "").await.0, StatusCode::OK, "a stop never waits");
        assert!(lock(&r.backend.commands).iter().any(|c| c == "estop true by viewer"));
        assert_eq!(r.call("POST", "/api/estop", None, "").await.0, StatusCode::UNAUTHORIZED, "still a session");
    }

    #[tokio::test]
    async fn deleting_a_user_or_changing_a_password_ends_their_sessions_at_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gateway.sqlite");
        let mut users = UserStore::open(&path).unwrap();
        users.add("op2", Role::Operator, "second operator password", 1).unwrap();
        let r = rig_with(users, AuthSettings::default());
        let (viewer, op, op2) = (
            r.login("viewer", "viewer password").await,
            r.login("op", "operator password").await,
            r.login("op2", "second operator password").await,
        );
        // The CLI: another process on the same file.
        let mut cli = UserStore::open(&path).unwrap();

        cli.delete("viewer").unwrap();
        let (s, _, b) = r.call("GET", "/api/session", Some(&viewer), "").await;
        assert_eq!(
            (s, b["error"].as_str()),
            (StatusCode::UNAUTHORIZED, Some("session ended: user viewer no longer exists"))
        );
        assert_eq!(r.call("POST", "/api/estop", Some(&viewer), "").await.0, StatusCode::UNAUTHORIZED);

        cli.set_password("op", "a brand new password").unwrap();
        let (s, _, b) = r.call("POST", "/api/estop/reset", Some(&op), "").await;
        assert_eq!(s, StatusCode::UNAUTHORIZED);
        assert!(b["error"].as_str().unwrap().contains("password of op was changed"), "{b}");
        let old = r.call("POST", "/api/login", None, RIGHT).await.0;
        assert_eq!(old, StatusCode::UNAUTHORIZED, "the old password is gone");
        let op = r.login("op", "a brand new password").await;
        assert_eq!(r.call("POST", "/api/estop/reset", Some(&op), "").await.0, StatusCode::OK);

        // A demoted operator loses the operator's rights at the next request.
        cli.set_role("op2", Role::Viewer).unwrap();
        let (s, _, b) = r.call("POST", "/api/estop/reset", Some(&op2), "").await;
        assert_eq!(s, StatusCode::FORBIDDEN, "{b}");
        assert_eq!(r.call("GET", "/api/session", Some(&op2), "").await.2["role"], "viewer");
        assert_eq!(lock(&r.backend.commands).clone(), ["estop false by op"]);
    }

    #[tokio::test]
    async fn anything_after_the_json_body_is_a_400() {
        let r = rig();
        let (s, _, b) =
            r.call("POST", "/api/login", None, r#"{"username":"op","password":"operator password"} junk"#).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{b}");
        assert!(b["error"].as_str().unwrap().contains("trailing characters"), "{b}");
        let op = r.login("op", "operator password").await;
        let (s, _, _) = r.call("POST", "/api/exams", Some(&op), r#"{"patient_pseudonym":"P1"}{}"#).await;
        assert_eq!(s, StatusCode::BAD_REQUEST);
        assert!(lock(&r.backend.commands).is_empty());
    }

    #[tokio::test]
    async fn a_request_with_two_session_cookies_is_refused() {
        let r = rig();
        let op = r.login("op", "operator password").await;
        let tossed = format!("{SESSION_COOKIE}=from-a-sibling-site");
        for (uri, method) in [("/api/session", "GET"), ("/api/estop", "POST")] {
            let (s, _, b) = r.raw(method, uri, Some(&op), "", &[("cookie", &tossed)]).await;
            let b: Value = serde_json::from_slice(&b).unwrap();
            assert_eq!(s, StatusCode::BAD_REQUEST, "{uri}: {b}");
            assert!(b["error"].as_str().unwrap().contains("more than one aorta_session cookie"), "{b}");
        }
        let one_header = format!("{SESSION_COOKIE}={}; {tossed}", op.0);
        let (s, _, _) = r.raw("GET", "/api/session", None, "", &[("cookie", &one_header)]).await;
        assert_eq!(s, StatusCode::BAD_REQUEST);
        assert!(lock(&r.backend.commands).is_empty());
        assert_eq!(r.call("GET", "/api/session", Some(&op), "").await.0, StatusCode::OK);
    }

    #[tokio::test]
    async fn every_api_answer_is_no_store_and_the_assets_keep_their_cache_headers() {
        let r = rig();
        let viewer = r.login("viewer", "viewer password").await;
        for (method, uri, auth) in [
            ("POST", "/api/login", None),
            ("GET", "/api/session", None),
            ("GET", "/api/session", Some(&viewer)),
            ("GET", "/api/health", None),
            ("GET", "/api/nothing", None),
            ("DELETE", "/api/exams", Some(&viewer)),
            ("GET", "/api/exams/EX-1/best-frame.jpg", Some(&viewer)),
            ("GET", "/api/exams/EX-1/recording.mcap", Some(&viewer)),
        ] {
            let (s, h, _) = r.raw(method, uri, auth, "{}", &[]).await;
            assert_eq!(
                h.get_all(header::CACHE_CONTROL).iter().collect::<Vec<_>>(),
                ["no-store"],
                "{method} {uri}: {s}"
            );
        }
        let (_, h, _) = r.raw("GET", "/assets/app-1234.js", None, "", &[]).await;
        assert_eq!(h[header::CACHE_CONTROL], "public, max-age=31536000, immutable");
        let (_, h, _) = r.raw("GET", "/", None, "", &[]).await;
        assert_eq!(h[header::CACHE_CONTROL], "no-cache");
    }

    #[tokio::test]
    async fn the_openapi_document_lists_every_route_and_every_route_answers() {
        let r = rig();
        let (s, _, doc) = r.call("GET", "/api/openapi.json", None, "").await;
        assert_eq!(s, StatusCode::OK);
        assert_eq!(doc["openapi"], "3.1.0");
        let paths = doc["paths"].as_object().unwrap();
        assert_eq!(paths.values().map(|p| p.as_object().unwrap().len()).sum::<usize>(), ROUTES.len());
        let op = r.login("op", "operator password").await;
        for (method, path) in ROUTES {
            assert!(paths.get(path).and_then(|p| p.get(method)).is_some(), "{method} {path} undocumented");
            let uri = path.replace("{id}", "EX-1");
            let body = if uri == "/api/exams" && method == "post" { r#"{"patient_pseudonym":"P2"}"# } else { "{}" };
            let (s, _, b) = r.call(&method.to_uppercase(), &uri, Some(&op), body).await;
            assert!(
                !matches!(s, StatusCode::METHOD_NOT_ALLOWED | StatusCode::INTERNAL_SERVER_ERROR)
                    && !b["error"].as_str().is_some_and(|e| e.contains("no such API route")),
                "{method} {uri}: {s} {b}"
            );
        }
        let h = r.call("GET", "/api/health", None, "").await.2;
        assert_eq!((h["services"]["planner"].as_bool(), h["live"]["connected"].as_u64()), (Some(true), Some(0)));
    }

    #[tokio::test]
    async fn the_dashboard_is_served_from_the_web_root_and_nothing_else_is() {
        let r = rig();
        let (s, h, b) = r.raw("GET", "/", None, "", &[]).await;
        assert_eq!((s, h[header::CONTENT_TYPE].to_str().unwrap()), (StatusCode::OK, "text/html; charset=utf-8"));
        assert!(String::from_utf8_lossy(&b).contains("<title>aorta</title>"));
        assert!(h[header::CONTENT_SECURITY_POLICY].to_str().unwrap().contains("default-src 'self'"));
        let (s, h, _) = r.raw("GET", "/assets/app-1234.js", None, "", &[]).await;
        assert_eq!(s, StatusCode::OK);
        assert!(h[header::CACHE_CONTROL].to_str().unwrap().contains("immutable"));
        for bad in ["/.secret", "/assets/../.secret", "/assets//app-1234.js", "/nothing.js", "/%2e%2e/etc/passwd"] {
            let (s, h, _) = r.raw("GET", bad, None, "", &[]).await;
            assert_eq!(s, StatusCode::NOT_FOUND, "{bad}");
            assert_eq!(h[header::CONTENT_TYPE], "application/json", "{bad}: a JSON error");
        }
        assert_eq!(r.call("POST", "/index.html", None, "").await.0, StatusCode::METHOD_NOT_ALLOWED);
        std::fs::remove_file(r._web.path().join("index.html")).unwrap();
        let (s, _, b) = r.call("GET", "/", None, "").await;
        assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE);
        assert!(b["error"].as_str().unwrap().contains("web/build"), "{b}");
    }

    #[tokio::test]
    async fn live_streams_and_best_frames_need_a_session_and_the_same_origin() {
        let r = rig();
        assert_eq!(r.call("GET", "/api/live", None, "").await.0, StatusCode::UNAUTHORIZED);
        let viewer = r.login("viewer", "viewer password").await;
        let auth = Some(&viewer);
        let (s, _, b) =
            r.raw("GET", "/api/live", auth, "", &[("origin", "http://evil.example"), ("host", "127.0.0.1:8080")]).await;
        assert_eq!(s, StatusCode::FORBIDDEN, "{}", String::from_utf8_lossy(&b));
        let (s, _, b) = r
            .raw("GET", "/api/live", auth, "", &[("origin", "http://127.0.0.1:8080"), ("host", "127.0.0.1:8080")])
            .await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "same origin, but not an upgrade");
        assert!(String::from_utf8_lossy(&b).contains("WebSocket"));
        let (s, h, b) = r.raw("GET", "/api/exams/EX-1/best-frame.jpg", auth, "", &[]).await;
        assert_eq!(
            (s, h[header::CONTENT_TYPE].to_str().unwrap(), &b[..]),
            (StatusCode::OK, "image/jpeg", &[0xff, 0xd8, 0xff][..])
        );
        assert_eq!(r.call("GET", "/api/exams/EX-2/best-frame.jpg", auth, "").await.0, StatusCode::NOT_FOUND);
        assert_eq!(r.call("GET", "/api/exams/EX-1/best-frame.jpg", None, "").await.0, StatusCode::UNAUTHORIZED);
    }
}
