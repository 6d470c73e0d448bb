//! Virtual patients and a physically grounded B-mode ultrasound simulator — the project's data
//! source and test world (DESIGN §5).
//!
//! * [`patient`] — the `aorta.patient.v1` file: schema, validation naming the JSON path, geometry.
//! * [`cohort`] — a seeded generator of realistic virtual patients.
//! * [`probe`] — probe pose (6-DoF) and scanner settings (convex array, frequency, depth, gain,
//!   dynamic range, TGC).
//! * [`tissue`] — the tissue model: layers, aorta, IVC, spine, bowel gas; probe indentation,
//!   breathing and pulsation; a homogeneous phantom for calibration.
//! * [`render`] — image formation: scatterers fixed in tissue, point spread function from
//!   frequency and depth, attenuation, envelope detection, TGC, log compression and scan
//!   conversion to the fan, with ground-truth labels and the true section.
//! * [`image`] — PNG output and the labelled gallery contact sheet.
//!
//! Everything is pure and deterministic: the same inputs give a byte-identical image.

pub mod cohort;
pub mod image;
pub mod patient;
pub mod probe;
pub mod render;
pub mod rng;
pub mod tissue;

pub use patient::Patient;
pub use probe::{ProbePose, ScannerSettings};
pub use render::{Frame, LineData, Section, Simulator};
pub use tissue::Label;

/// Errors of the simulator library.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A patient file breaks the schema; `path` is the JSON path (`$.aorta.diameter_mm[1]`).
    #[error("patient {path}: {reason}")]
    Patient {
        /// JSON path, possibly prefixed by the file name.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// Scanner settings or a probe pose are out of range.
    #[error("{field}: {reason}")]
    Settings {
        /// The setting.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Encoding an image failed.
    #[error("{0}")]
    Encode(String),
}
