//! Perception: U-Net aorta segmentation per frame, minimum enclosing circle, ellipse fit, pixel→mm, confidence and latency.
//!
//! **Status: skeleton.** This crate's capability lands with issue #5. Until then the
//! service only joins the zenoh network and declares its liveliness token, so `aorta up` and
//! `aorta status` can show the whole system; it does not do aorta segmentation and measurement.

pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #5)";
