//! The simulator library's error type.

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
