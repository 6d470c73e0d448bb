//! Gateway: the web dashboard's server (static UI, login, REST commands, WebSocket live streams).
//!
//! **Status: skeleton.** This crate's capability lands with issue #8. Until then the
//! service only joins the zenoh network and declares its liveliness token, so `aorta up` and
//! `aorta status` can show the whole system; it does not do the web dashboard.

pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #8)";
