//! Gateway: the web dashboard's server (DESIGN §2, §9).
//!
//! * [`users`] — accounts (argon2id hashes) and the audit log in SQLite.
//! * [`auth`] — sessions with CSRF tokens, login rate limiting.
//! * [`api`] — the REST API (axum) over a [`api::Backend`], with its OpenAPI document.
//!
//! The service that serves the dashboard's assets and WebSocket streams over zenoh is still the
//! skeleton of issue #8; the library parts above are in place and tested.

pub mod api;
pub mod auth;
pub mod service;
pub mod users;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #8)";
