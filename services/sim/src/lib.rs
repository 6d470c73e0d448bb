//! Virtual patients and the B-mode ultrasound simulator: the project's data source and test world.
//!
//! **Status: skeleton.** This crate's capability lands with issue #3; it has no API yet.

/// What this crate does today.
pub const STATUS: &str = "skeleton (issue #3)";
