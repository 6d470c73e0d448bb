//! Recorder: one MCAP file per exam with protobuf schemas, and replay.
//!
//! **Status: skeleton.** This crate's capability lands with issue #6. Until then the
//! service only joins the zenoh network and declares its liveliness token, so `aorta up` and
//! `aorta status` can show the whole system; it does not do exam recording.

pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #6)";
