//! Planner: the screening exam (thesis Algorithm 1: grid search in layers of increasing force, then gradient / APF refinement), reports and durable exam records.
//!
//! **Status: skeleton.** This crate's capability lands with issue #6. Until then the
//! service only joins the zenoh network and declares its liveliness token, so `aorta up` and
//! `aorta status` can show the whole system; it does not do the screening exam.

pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #6)";
