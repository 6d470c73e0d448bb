//! The gateway's request bodies and live requests: arbitrary bytes as the JSON body of `POST
//! /api/login`, `POST /api/exams` (with a live operator session and its CSRF token), as the exam id
//! of `POST /api/exams/{id}/abort`, and as a page's WebSocket request. Whatever arrives, the answer
//! is a JSON error or success — never a 500 — and the live parser never panics.
#![no_main]

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use aorta_gateway::api::{Backend, BoxFuture, CSRF_HEADER, CommandOutcome, Gateway, SESSION_COOKIE, router};
use aorta_gateway::auth::AuthSettings;
use aorta_gateway::live::{LiveFrame, LiveTopic, parse_request};
use aorta_gateway::users::{Role, UserStore};
use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use libfuzzer_sys::fuzz_target;
use serde_json::{Value, json};
use tokio::sync::broadcast;
use tower::ServiceExt;

/// A system that accepts every command.
struct Accepting;

impl Backend for Accepting {
    fn start_exam(&self, _: String, _: bool, _: String) -> BoxFuture<'_, Result<CommandOutcome, String>> {
        Box::pin(async { Ok(CommandOutcome { accepted: true, exam_id: "EX-1".into(), message: "started".into() }) })
    }
    fn abort_exam(&self, id: String, _: String) -> BoxFuture<'_, Result<CommandOutcome, String>> {
        Box::pin(async move { Ok(CommandOutcome { accepted: true, exam_id: id, message: "aborting".into() }) })
    }
    fn estop(&self, _: bool, _: String) -> BoxFuture<'_, Result<(), String>> {
        Box::pin(async { Ok(()) })
    }
    fn exams(&self) -> Vec<Value> {
        Vec::new()
    }
    fn exam(&self, _: &str) -> Option<Value> {
        None
    }
    fn recording(&self, _: &str) -> Option<PathBuf> {
        None
    }
    fn health(&self) -> Value {
        json!({ "services": {} })
    }
    fn live(&self, _: LiveTopic) -> BoxFuture<'_, Result<broadcast::Receiver<Arc<LiveFrame>>, String>> {
        Box::pin(async { Err("no live data".into()) })
    }
    fn best_frame(&self, _: &str) -> Option<Vec<u8>> {
        None
    }
}

struct Rig {
    rt: tokio::runtime::Runtime,
    app: Router,
    cookie: String,
    csrf: String,
}

fn rig() -> &'static Rig {
    static RIG: OnceLock<Rig> = OnceLock::new();
    RIG.get_or_init(|| {
        let mut users = UserStore::in_memory().expect("users");
        users.add("op", Role::Operator, "operator password", 1).expect("operator");
        // A session that never expires during the run: time stands still.
        let gateway = Gateway::new(
            users,
            AuthSettings::default(),
            Arc::new(Accepting),
            Arc::new(|| 1000.0),
            PathBuf::from("/nonexistent"),
        );
        let app = router(gateway);
        let rt = tokio::runtime::Builder::new_current_thread().build().expect("runtime");
        let login = Request::post("/api/login")
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(r#"{"username":"op","password":"operator password"}"#))
            .expect("request");
        let r = rt.block_on(app.clone().oneshot(login)).expect("login");
        let cookie =
            r.headers()[header::SET_COOKIE].to_str().expect("cookie").split(';').next().expect("pair").to_owned();
        let body = rt.block_on(axum::body::to_bytes(r.into_body(), 1 << 16)).expect("body");
        let csrf = serde_json::from_slice::<Value>(&body).expect("json")["csrf"].as_str().expect("csrf").to_owned();
        assert!(cookie.starts_with(SESSION_COOKIE));
        Rig { rt, app, cookie, csrf }
    })
}

fn status(r: &Rig, request: Request<Body>) -> StatusCode {
    r.rt.block_on(r.app.clone().oneshot(request)).expect("infallible").status()
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, body)) = data.split_first() else { return };
    let r = rig();
    let post = |uri: &str| {
        Request::post(uri)
            .header(header::CONTENT_TYPE, "application/json")
            .header(header::COOKIE, &r.cookie)
            .header(CSRF_HEADER, &r.csrf)
    };
    let s = match which % 4 {
        0 => status(r, Request::post("/api/login").body(Body::from(body.to_vec())).expect("request")),
        1 => status(r, post("/api/exams").body(Body::from(body.to_vec())).expect("request")),
        2 => {
            let id: String = body.iter().map(|b| format!("%{b:02X}")).collect();
            match post(&format!("/api/exams/{id}/abort")).body(Body::empty()) {
                Ok(req) => status(r, req),
                Err(_) => return,
            }
        }
        _ => {
            if let Ok(text) = std::str::from_utf8(body) {
                let _ = parse_request(text);
            }
            return;
        }
    };
    assert_ne!(s, StatusCode::INTERNAL_SERVER_ERROR, "a 500 for input {body:?}");
});
