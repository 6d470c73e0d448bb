//! Virtual patients and a physically grounded B-mode ultrasound simulator — the project's data
//! source and test world (DESIGN §5).
//!
//! * [`patient`] — the `aorta.patient.v2` file (v1 upgraded on load): schema, validation naming the
//!   JSON path, geometry.
//! * [`cohort`] — a seeded generator of realistic virtual patients.
//! * [`probe`] — probe pose (6-DoF) and scanner settings (convex array, frequency, depth, gain,
//!   dynamic range, TGC).
//! * [`tissue`] — the tissue model: layers, aorta with bifurcation, branches, plaque and
//!   thrombus, IVC, left renal vein, liver, psoas, crura, mesenteric fat, spine, bowel loops;
//!   probe indentation, graded compression, peristalsis, breathing and pulsation; a homogeneous phantom for calibration.
//! * [`render`] — image formation: scatterers fixed in tissue, point spread function from
//!   frequency and depth, attenuation, envelope detection, TGC, log compression and scan
//!   conversion to the fan, with ground-truth labels and the true section.
//! * [`image`] — PNG output and the labelled gallery contact sheet.
//! * [`world`] — the patient on the table in the robot base frame and the probe–abdomen contact.
//! * [`control`] — scanner control (`us/settings`): depth, gain, focal depth and frequency
//!   requests checked, applied and acknowledged in each frame.
//! * [`scanner`] — the simulated scanner for an external arm: robot state in, frame out.
//! * [`wire`] — conversions to and from the `aorta.v1` messages.
//! * [`service`] — the `aorta sim scanner` process (zenoh wiring only).
//!
//! Everything but [`service`] is pure and deterministic: the same inputs give a byte-identical
//! image.

mod error;

pub mod cohort;
pub mod control;
pub mod image;
pub mod patient;
pub mod probe;
pub mod render;
pub mod rng;
pub mod scanner;
pub mod service;
pub mod tissue;
pub mod wire;
pub mod world;

pub use control::ScannerControl;
pub use error::SimError;
pub use patient::{EXAMPLE_PATIENT, Patient};
pub use probe::{ProbePose, ScannerSettings};
pub use render::{AortaEcho, Frame, LineData, Section, Simulator};
pub use tissue::{Label, TissueState};
pub use world::PatientWorld;
