//! MPC: DS-based modulation and dual-layer MPC around the closest human capsule, ISO/TS 15066 speed and separation monitoring.
//!
//! **Status: skeleton.** This crate's capability lands with issue #7. Until then the
//! service only joins the zenoh network and declares its liveliness token, so `aorta up` and
//! `aorta status` can show the whole system; it does not do the human-aware motion controller.

pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #7)";
