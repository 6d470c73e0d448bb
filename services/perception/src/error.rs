//! The error of loading a model and measuring a frame, shared by the inference engines, the
//! segmenter, the pipeline and the evaluation.

use std::path::PathBuf;

use crate::geometry::GeometryError;

/// Errors of inference.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    /// The model directory is missing a file or it does not parse.
    #[error("model {path}: {reason}")]
    Model {
        /// The offending file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The frame cannot be measured (size, spacing).
    #[error("frame: {0}")]
    Frame(String),
    /// Geometry failed.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
}
