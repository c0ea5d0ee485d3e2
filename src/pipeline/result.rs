//! What the pipeline hands out for each frame: its tracking status, the pose estimate with its
//! diagnostics and covariance, and the self-check's findings.

use nalgebra::Matrix6;

use crate::base::error::EstimationFailure;
use crate::geometry::pose::{Motion, Pose};

/// How a frame was tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum TrackingStatus {
    /// Motion estimated from enough consistent correspondences.
    Ok,
    /// Too few temporal matches to estimate a motion.
    FewMatches,
    /// Matches exist but no motion explains enough of them (or the geometry is degenerate).
    Degenerate,
    /// The frame itself has too few stereo features (blank, saturated, covered lens...).
    Lost,
}

impl TrackingStatus {
    /// The status as written in logs and Python (`ok`, `few_matches`, ...).
    pub fn as_str(&self) -> &'static str {
        match self {
            TrackingStatus::Ok => "ok",
            TrackingStatus::FewMatches => "few_matches",
            TrackingStatus::Degenerate => "degenerate",
            TrackingStatus::Lost => "lost",
        }
    }
}

impl std::fmt::Display for TrackingStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The estimated motion between two stereo frames, with its diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    /// `P_cur = R P_ref + t` for the physical left camera. Identity when `status` is not `Ok`.
    /// In `StereoOdometry`, before the self-calibration's first correction, measured at the
    /// disparity offset its pairs so far show when that is beyond its noise (the trajectory
    /// takes the offset at the correction).
    pub motion: Motion,
    /// How the frame was tracked.
    pub status: TrackingStatus,
    /// Stereo features in the current frame.
    pub num_features: usize,
    /// Temporal correspondences passed to the estimator.
    pub num_matches: usize,
    /// Correspondences consistent with the motion.
    pub num_inliers: usize,
    /// RMS stereo reprojection error of the inliers (px); NaN when not `Ok`.
    pub rms_error: f64,
    /// Why the frame was not `Ok`, in words with the numbers (empty when it is).
    pub reason: String,
    /// The kind of failure, with its counts (`None` when `Ok`). When the self-check rejected
    /// the frame this is [`EstimationFailure::RejectedByCheck`], or the failure of the full
    /// re-match.
    pub failure: Option<EstimationFailure>,
    /// Mean image motion of the inliers between the reference and the current left image (px);
    /// NaN when not `Ok`. Drives the keyframe rule.
    pub mean_flow: f64,
    /// Index of the frame the motion was measured against (the current keyframe; in
    /// `StereoOdometry` the reported `motion` is still the step from the previous frame).
    pub reference_frame: usize,
    /// The inliers' 3-D points in the current (physical) left camera frame.
    pub points: Vec<[f64; 3]>,
    /// Disparity offset (px) estimated with `motion.estimate_disparity_offset`, else 0.
    pub disparity_offset: f64,
    /// The disparity offset this pair's inliers measure on top of the one applied, with its
    /// sigma: the self-calibration's input (`selfcal.enabled`; `None` when not measured).
    pub offset_measurement: Option<crate::motion::OffsetMeasurement>,
    /// 6x6 covariance of the measurement against `reference_frame`, for fusion or a pose
    /// graph: of ξ = (tx, ty, tz, rx, ry, rz) with T_true = T_est · exp(ξ) for the pose T_ref_cur
    /// of the physical left camera (a twist in the current camera's axes; translation first,
    /// as ROS orders it; calibration units and radians). From the bundle adjustment's
    /// information with the points marginalised, plus what errors common to the pair's
    /// points (a disparity offset, a shift of the current image) add, plus what the inliers'
    /// residuals show beyond that model (errors of unequal spread: the sandwich estimate's
    /// excess); `None` when not `Ok` or without `motion.refine_structure`. On the rendered
    /// rigs its mean NEES is 3.6-7.3 (6 when consistent) with a 95th percentile of 9-16. It
    /// leaves out the errors the same in every frame (`systematic_factor`), which a chain of
    /// motions must add (docs/accuracy.md, "The covariance").
    pub covariance: Option<Matrix6<f64>>,
    /// `covariance` without the residuals' excess: what the self-check's gates and the
    /// sliding window's odometry edges weigh with (they were tuned on it).
    pub(crate) model_covariance: Option<Matrix6<f64>>,
    /// The step without the three inliers that inform its translation most
    /// (`MotionEstimate::leave_out`): the self-check's measure of a step that rests on a
    /// few points (`SelfCheck::thin_translation`).
    pub(crate) leave_out: Option<crate::motion::LeaveOut>,
    /// The motion (`T_cur_ref`, rectified) on which the matches the estimate rejected agree,
    /// when enough of them do: a second motion the pair supports, which the self-check
    /// compares with the estimate (`SelfCheck::rival`).
    pub(crate) rival: Option<nalgebra::Isometry3<f64>>,
    /// How the motion moves under errors that are the same in every frame, at their spreads
    /// (`motion.principal_point_sigma`, `baseline_sigma`, `rotation_sigma`,
    /// `rotation_drift_sigma`): a 6x7 factor F whose columns are a principal point off in u,
    /// in v, the baseline off, every rotation's size off and a rotation drift with the distance
    /// about x, y and z; same perturbation and frame as `covariance`, which leaves them out
    /// (one frame's share, F Fᵀ, is within its noise). A chain of motions sums the factors
    /// (moved along by the adjoint) and adds G Gᵀ of the sum G: the drift they cause grows with
    /// the distance, not with its square root. `None` when `covariance` is.
    pub systematic_factor: Option<crate::geometry::pose::SystematicFactor>,
    /// What the per-frame self-check of `StereoOdometry` found (all false for
    /// `estimate_pose`, which has no sequence to compare with).
    pub check: SelfCheck,
    /// The pair is the previous frame's again, pixel for pixel (a driver or a recording
    /// repeated it): `ok`, zero motion, no covariance, and nothing of the frame's state
    /// (reference, velocity, self-check history) changed.
    pub repeated: bool,
}

impl PoseEstimate {
    /// Whether the motion was estimated (`status` is `Ok`).
    pub fn ok(&self) -> bool {
        self.status == TrackingStatus::Ok
    }

    /// The covariance and systematic factor of an `ok` frame's measurement (what a chain of
    /// motions adds for it); `None` when not `ok` or without a covariance.
    pub fn measured(
        &self,
    ) -> Option<(
        Matrix6<f64>,
        Option<crate::geometry::pose::SystematicFactor>,
    )> {
        self.covariance
            .filter(|_| self.ok())
            .map(|c| (c, self.systematic_factor))
    }

    /// Inliers per temporal match (0 without matches).
    pub fn inlier_ratio(&self) -> f64 {
        self.num_inliers as f64 / self.num_matches.max(1) as f64
    }

    /// Pose of the current left camera in the reference left camera.
    pub fn pose(&self) -> Pose {
        self.motion.to_pose()
    }

    /// A frame without a motion: its status follows from the failure (too few features:
    /// `lost`, too few matches: `few_matches`, otherwise `degenerate`), and the reason is the
    /// failure in words.
    pub(super) fn failed(
        failure: EstimationFailure,
        num_features: usize,
        num_matches: usize,
    ) -> Self {
        let status = match failure {
            EstimationFailure::FewFeatures { .. } => TrackingStatus::Lost,
            EstimationFailure::FewMatches { .. } => TrackingStatus::FewMatches,
            _ => TrackingStatus::Degenerate,
        };
        Self {
            motion: Motion::identity(),
            status,
            num_features,
            num_matches,
            num_inliers: 0,
            rms_error: f64::NAN,
            reason: failure.to_string(),
            failure: Some(failure),
            mean_flow: f64::NAN,
            reference_frame: 0,
            points: Vec::new(),
            disparity_offset: 0.0,
            offset_measurement: None,
            covariance: None,
            model_covariance: None,
            leave_out: None,
            rival: None,
            systematic_factor: None,
            check: SelfCheck::default(),
            repeated: false,
        }
    }

    /// The estimate of a repeated pair (see [`PoseEstimate::repeated`]).
    pub(super) fn repeated(reference_frame: usize) -> Self {
        Self {
            motion: Motion::identity(),
            status: TrackingStatus::Ok,
            num_features: 0,
            num_matches: 0,
            num_inliers: 0,
            rms_error: f64::NAN,
            reason: String::new(),
            failure: None,
            mean_flow: 0.0,
            reference_frame,
            points: Vec::new(),
            disparity_offset: 0.0,
            offset_measurement: None,
            covariance: None,
            model_covariance: None,
            leave_out: None,
            rival: None,
            systematic_factor: None,
            check: SelfCheck::default(),
            repeated: true,
        }
    }
}

/// The self-check's findings for one frame (see `CheckParams`): which checks the first
/// measurement failed, whether the frame was measured again with the full search, and
/// whether the check rejected it in the end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub struct SelfCheck {
    /// Fewer inliers than `check.min_inlier_fraction` of the recent median.
    pub weak_inliers: bool,
    /// Inlier ratio below `check.min_ratio_fraction` of the recent median.
    pub weak_ratio: bool,
    /// The motion's change from the constant-velocity prediction exceeds the gate.
    pub prediction: bool,
    /// The first measurement failed outright (too few features, matches or inliers).
    pub first_failed: bool,
    /// The frame was measured again: corners re-detected, the whole disparity range,
    /// descriptor matching without the prior.
    pub retried: bool,
    /// A tracking from a motion other than the prediction placed the frame: from the full
    /// re-match's motion, or, when the re-match failed, from a seed (a consensus of a few
    /// descriptor matches, single-scale or multi-scale). The prediction had missed (a turn, a change of speed, a dropped
    /// frame) and the full re-match alone had weak support or none.
    pub guided: bool,
    /// The check rejected the frame (status `degenerate` although a motion was found).
    pub rejected: bool,
    /// The matches the motion rejected agree on another motion, and that one is nearer the
    /// constant-velocity prediction in both translation and rotation: the pair supports two
    /// motions and the inlier count chose the one the prediction favours less. Far points fit
    /// any translation along the view, so over a long step a consensus of them and a few bad
    /// near matches can outnumber the near points that measure the step.
    pub rival: bool,
    /// The translation rests on a few points: without the three inliers that inform it most,
    /// its sigma exceeds a fortieth of the step (of the baseline, for shorter steps), or the
    /// rest of the inliers put the motion far from it. A long step that sees mostly far
    /// points, which fix the rotation but not the translation, and a few near ones: a wrong
    /// match among those few fits as well as a right one, so the step is not measured.
    pub thin_translation: bool,
}

impl SelfCheck {
    /// Whether any check fired on the first measurement.
    pub fn fired(&self) -> bool {
        self.weak_inliers
            || self.weak_ratio
            || self.prediction
            || self.first_failed
            || self.rival
            || self.thin_translation
    }
}

/// How often each self-check fired over a run: [`CheckCounts::add`] each frame's
/// [`SelfCheck`]; `Display` gives the line `stereovo run` prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub struct CheckCounts {
    /// Frames on which any check fired.
    pub fired: usize,
    /// Frames with too few inliers.
    pub weak_inliers: usize,
    /// Frames with a weak inlier ratio.
    pub weak_ratio: usize,
    /// Frames far from the prediction.
    pub prediction: usize,
    /// Frames whose rejected matches agree on a motion nearer the prediction.
    pub rival: usize,
    /// Frames whose translation rested on a few points.
    pub thin_translation: usize,
    /// Frames whose first measurement failed.
    pub first_failed: usize,
    /// Frames measured again with the full search.
    pub retried: usize,
    /// Frames placed by tracking from the re-match's motion.
    pub guided: usize,
    /// Frames the check rejected.
    pub rejected: usize,
}

impl CheckCounts {
    /// Counts one frame's findings.
    pub fn add(&mut self, c: &SelfCheck) {
        self.fired += c.fired() as usize;
        self.weak_inliers += c.weak_inliers as usize;
        self.weak_ratio += c.weak_ratio as usize;
        self.prediction += c.prediction as usize;
        self.rival += c.rival as usize;
        self.thin_translation += c.thin_translation as usize;
        self.first_failed += c.first_failed as usize;
        self.retried += c.retried as usize;
        self.guided += c.guided as usize;
        self.rejected += c.rejected as usize;
    }
}

impl std::fmt::Display for CheckCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "self-check: re-matched {} frames (weak inliers {}, inlier ratio {}, prediction {}, \
             a rival motion {}, translation on a few points {}, first measurement failed {}), \
             placed by tracking from the re-match {}, rejected {}",
            self.retried,
            self.weak_inliers,
            self.weak_ratio,
            self.prediction,
            self.rival,
            self.thin_translation,
            self.first_failed,
            self.guided,
            self.rejected
        )
    }
}
