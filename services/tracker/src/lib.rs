//! Tracker: human capsules (scripted virtual obstacles, replay from file).
//!
//! **Status: skeleton.** This crate's capability lands with issue #7. Until then the
//! service only joins the zenoh network and declares its liveliness token, so `aorta up` and
//! `aorta status` can show the whole system; it does not do human tracking.

pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #7)";
