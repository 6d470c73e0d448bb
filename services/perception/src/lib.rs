//! Perception: U-Net aorta segmentation per frame, minimum enclosing circle, ellipse fit, pixel→mm, confidence and latency.
//!
//! * [`dataset`] — frames and masks from the simulator, split by patient, and their
//!   `manifest.csv` read back for training and evaluation.
//! * [`augment`] — training augmentation (brightness/contrast, flip, scale, rotation).
//! * [`model`] — the compact U-Net, BCE + Dice loss, Dice/IoU (burn, `flex` CPU backend).
//! * [`train`] — the training loop, checkpoints, history and training curve.
//! * [`engine`] — the same weights on burn or tract (chosen by `aorta bench perception`).
//! * [`onnx`] — the same network as an ONNX file (`aorta perception export --onnx`).
//! * [`segment`] — inference from a model directory and the measurement of a frame.
//! * [`error`] — what loading a model or measuring a frame can fail with.
//! * [`eval`] — Dice / IoU / false detections on held-out patients.
//! * [`geometry`] — largest connected component, exact minimum enclosing circle (Welzl),
//!   least-squares ellipse of the boundary.
//! * [`overlay`] — the RGB canvas and the `us/preview` picture.
//! * [`pipeline`] — frame in → measurement + preview out, time as an argument.
//! * [`service`] — the `aorta perception` process (zenoh / iceoryx2 wiring only).

pub mod augment;
pub mod dataset;
pub mod engine;
pub mod error;
pub mod eval;
pub mod geometry;
pub mod model;
pub mod onnx;
pub mod overlay;
pub mod pipeline;
pub mod randomise;
pub mod segment;
pub mod service;
pub mod train;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "U-Net segmentation of us/frame → perception/aorta + us/preview (10 Hz)";
