//! Perception: U-Net aorta segmentation per frame, minimum enclosing circle, ellipse fit, pixel→mm, confidence and latency.
//!
//! * [`dataset`] — frames and masks from the simulator, split by patient.
//! * [`model`] — the compact U-Net, BCE + Dice loss, Dice/IoU (burn, `flex` CPU backend).
//! * [`geometry`] — largest connected component, exact minimum enclosing circle (Welzl),
//!   least-squares ellipse of the boundary.
//!
//! **Status:** the geometry and the dataset have landed (issue #5); segmentation (the U-Net),
//! training, evaluation and the real-time service have not, so the service only joins the zenoh
//! network and declares its liveliness token; it does not segment or measure frames yet.

pub mod dataset;
pub mod geometry;
pub mod model;
pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #5): geometry, dataset, model; no segmentation yet";
