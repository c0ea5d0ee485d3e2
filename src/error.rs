//! The crate's one error type. Every fallible public function returns [`Result`];
//! the Python bindings map each variant onto a real exception class
//! (`ValueError`/`TypeError` for bad input, `StereoVOError` subclasses for the rest).

use std::path::PathBuf;

/// Everything that can go wrong in stereovo, named so that a user can act on it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An image has the wrong size, is empty, or its buffer does not match its shape.
    #[error("invalid image: {0}")]
    InvalidImage(String),
    /// A camera or rig is impossible (f <= 0, zero baseline, non-orthonormal rotation, NaN...).
    #[error("invalid calibration: {0}")]
    InvalidCalibration(String),
    /// A parameter is outside its meaningful range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
    /// An input array/vector set has the wrong shape or contains non-finite values.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A calibration or trajectory file could not be parsed.
    #[error("{path}:{line}: cannot parse `{field}`: {reason}")]
    Parse {
        path: String,
        line: usize,
        field: String,
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An image file could not be decoded.
    #[error("{path}: cannot decode image: {reason}")]
    ImageDecode { path: PathBuf, reason: String },
    /// The motion estimate could not be computed (too few correspondences, degenerate geometry).
    #[error("estimation failed: {0}")]
    Estimation(String),
}

impl Error {
    pub(crate) fn param(name: &'static str, reason: impl Into<String>) -> Self {
        Error::InvalidParameter {
            name,
            reason: reason.into(),
        }
    }
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

/// Crate-wide result alias.
pub type Result<T> = std::result::Result<T, Error>;
