//! Gateway: the web dashboard's server (DESIGN §2, §9).
//!
//! * [`users`] — accounts (argon2id hashes) and the audit log in SQLite.
//! * [`auth`] — sessions with CSRF tokens, login rate limiting.
//! * [`api`] — the REST API (axum) over a [`api::Backend`], with its OpenAPI document.
//!
//! * [`service`] — the `aorta gateway` process: the API over zenoh.
//!
//! Still to come (issue #8): the dashboard's pages and the WebSocket streams of live data.

pub mod api;
pub mod auth;
pub mod service;
pub mod users;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "REST API (login, roles, CSRF, exams, e-stop, history, recordings); dashboard pages: issue #8";
