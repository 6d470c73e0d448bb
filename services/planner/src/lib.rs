//! Planner: the screening exam of thesis chapter 4 (Algorithm 1, eq. 1–4) and what a clinic
//! needs around it.
//!
//! * [`settings`] — the exam's configuration (grid, cost weights, refinement, observations,
//!   sweep, limits), validated with errors naming the setting.
//! * [`exam`] — the exam as a pure state machine: robot samples and aorta measurements in, with
//!   their time stamps; impedance targets, phase transitions and the result out.
//! * [`classify`] — screening classes and surveillance recommendations, one table.
//! * [`imaging`] — the imaging depth policy: the scanner settings (`us/settings`) a sonographer
//!   would set, and which frames carry them (the scanner's acknowledgement).
//! * [`runner`] — the exam loop around it as one pure step: the motion policy (impedance targets,
//!   or force cap and reference for the MPC), pauses on outages, parking after the exam. The
//!   service and the in-process simulation (`aorta-harness`) run the same runner.
//! * [`reference`] — the straight-line reference to each target for the MPC.
//! * [`wire`] — conversions between the `aorta.v1` messages and these types.
//! * [`store`] — the SQLite exam records.
//! * [`service`] — the `aorta planner` process: zenoh, the clock and the database around the runner.
//!
//! Decisions where the thesis leaves room (written down here because they change results):
//! * **d in the cost is the ellipse minor axis**, not the minimum enclosing circle. An oblique
//!   image plane cuts the aorta as an ellipse whose enclosing circle *grows* with the obliquity,
//!   so `w2/d` on the circle would reward tilting away from the orthogonal section — the opposite
//!   of the thesis' intent ("orient the plane closer to the orthogonal section"). Both diameters
//!   are measured and reported.
//! * ∇c is estimated by **forward differences**, one probing move per enabled axis from the
//!   current pose (thesis: "sequentially moving the robot along and around the three Cartesian
//!   axes"); every observation is the median of a few frames taken after the probe settled, which
//!   damps the breathing the thesis blames for its cost increases (Fig. 26).
//! * Grid points are visited nearest-first from the start pose (the operator placed the probe
//!   where the aorta is expected); a lost detection restarts level 1 around the last pose, at
//!   the layer it was found in.
//! * The measuring frames span `measure_s` (≥ one heart cycle), so the pulsation (± a few %)
//!   averages out; the classification uses the largest obliquity-corrected diameter measured.

pub mod classify;
pub mod exam;
pub mod imaging;
pub mod reference;
pub mod runner;
pub mod service;
pub mod settings;
pub mod store;
pub mod wire;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "Algorithm 1 exam over exam/command, SQLite records";

/// Errors of the planner library.
#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    /// A setting is out of range; the message names it.
    #[error("exam settings: {0}")]
    Settings(String),
    /// An input (pose, time, measurement) is unusable.
    #[error("input: {0}")]
    Input(String),
}
