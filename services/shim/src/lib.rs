//! C ABI (`cdylib` + header) through which C and C++ robot controllers publish and subscribe aorta messages on zenoh.
//!
//! **Status: skeleton.** This crate's capability lands with issue #4; it has no API yet.

/// What this crate does today.
pub const STATUS: &str = "skeleton (issue #4)";
