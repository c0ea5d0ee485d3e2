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
    InvalidParameter {
        /// The dotted field (`stereo.max_disparity`) or argument.
        name: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
    /// An input array/vector set has the wrong shape or contains non-finite values.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A calibration or trajectory file could not be parsed.
    #[error("{path}:{line}: cannot parse `{field}`: {reason}")]
    Parse {
        /// The file (or a label such as `<params>`).
        path: String,
        /// 1-based line of the problem.
        line: usize,
        /// The field or value that could not be read.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// An image file could not be decoded.
    #[error("{path}: cannot decode image: {reason}")]
    ImageDecode {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// A bag (ROS 1, ROS 2 or MCAP) that cannot be read as a stereo recording: truncated,
    /// missing a topic, an unsupported encoding, no calibration.
    #[error("{}: {reason}", path.display())]
    Bag {
        /// The bag file or folder.
        path: std::path::PathBuf,
        /// What is wrong, naming the topic or field.
        reason: String,
    },
    /// The motion estimate could not be computed (too few correspondences, degenerate
    /// geometry); the failure says which, with its counts.
    #[error("estimation failed: {0}")]
    Estimation(EstimationFailure),
}

/// Why no motion could be estimated between two frames, with the counts. A
/// `PoseEstimate` that is not `ok` carries one (`failure`) beside its readable `reason`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EstimationFailure {
    /// Too few stereo features in the reference or the current frame (status `lost`).
    #[error("only {found} stereo features in the {frame} frame")]
    FewFeatures {
        /// `"reference"` or `"current"`.
        frame: &'static str,
        /// Stereo features in that frame.
        found: usize,
        /// `motion.min_inliers`.
        need: usize,
    },
    /// Too few temporal matches between the frames (status `few_matches`).
    #[error("only {found} temporal matches (need {need})")]
    FewMatches {
        /// Temporal correspondences found.
        found: usize,
        /// `motion.min_inliers`.
        need: usize,
    },
    /// Too few correspondences given to the motion estimator.
    #[error("only {found} correspondences (need {need})")]
    FewCorrespondences {
        /// Correspondences given.
        found: usize,
        /// `motion.min_inliers` (at least 3).
        need: usize,
    },
    /// No RANSAC sample gave a motion (degenerate point set).
    #[error("RANSAC found no valid hypothesis (degenerate point set)")]
    NoHypothesis,
    /// The best motion explains too few correspondences.
    #[error("only {inliers} inliers of {matches} (need {need})")]
    FewInliers {
        /// Inliers of the best hypothesis.
        inliers: usize,
        /// Correspondences.
        matches: usize,
        /// `motion.min_inliers`.
        need: usize,
    },
    /// Too few inliers remain after the refinement.
    #[error("only {inliers} inliers of {matches} after refinement")]
    FewInliersAfterRefinement {
        /// Inliers after the refinement.
        inliers: usize,
        /// Correspondences.
        matches: usize,
        /// `motion.min_inliers`.
        need: usize,
    },
    /// Every correspondence has zero weight.
    #[error("all weights are zero")]
    ZeroWeights,
    /// QUEST's vectors leave the rotation undetermined (collinear, or no eigen-solution).
    #[error("quest: {0}")]
    Quest(&'static str),
    /// The per-frame self-check rejected the motion (the reason gives the numbers).
    #[error("rejected by the self-check ({inliers} inliers of {matches} matches)")]
    RejectedByCheck {
        /// Inliers of the last measurement.
        inliers: usize,
        /// Its correspondences.
        matches: usize,
    },
}

impl EstimationFailure {
    /// A stable snake_case name of the kind, for logs and Python (`few_inliers`, ...).
    pub fn kind(&self) -> &'static str {
        match self {
            Self::FewFeatures { .. } => "few_features",
            Self::FewMatches { .. } => "few_matches",
            Self::FewCorrespondences { .. } => "few_correspondences",
            Self::NoHypothesis => "no_hypothesis",
            Self::FewInliers { .. } => "few_inliers",
            Self::FewInliersAfterRefinement { .. } => "few_inliers_after_refinement",
            Self::ZeroWeights => "zero_weights",
            Self::Quest(_) => "quest",
            Self::RejectedByCheck { .. } => "rejected_by_check",
        }
    }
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
