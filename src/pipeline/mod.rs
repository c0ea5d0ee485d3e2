//! The end-to-end method: per stereo pair rectify → (pre-process) → Harris → NCC row matching
//! with Lucas-Kanade sub-pixel refinement → triangulation; between pairs, the reference
//! features are tracked by LK from the constant-velocity prediction (descriptor matching when
//! there is no prediction or too few tracks survive), new corners fill the free buckets, and
//! robust QUEST gives the motion (+ reprojection refinement). `estimate_pose` handles two
//! pairs, `StereoOdometry` a sequence, chaining motions into the trajectory of the left camera.
//! Every motion is reported for the physical left camera in its own (unrectified) axes.

mod calibration;
mod check;
mod estimate;
mod frontend;
mod stereo;
mod track;

use std::mem::take;

use nalgebra::{Isometry3, Matrix6};

use crate::camera::StereoRig;
use crate::error::{EstimationFailure, Result};
use crate::image::ImageView;
use crate::motion::Correspondence;
use crate::params::Params;
use crate::pose::{Motion, Pose};
use crate::rectify::RectifiedStereo;

pub use calibration::CalibrationHealth;
use check::CheckSample;
pub use check::{CheckCounts, SelfCheck};
use frontend::{FrameData, Frontend};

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
    /// 6x6 covariance of the measurement against `reference_frame`, for fusion or a pose
    /// graph: of ξ = (tx, ty, tz, rx, ry, rz) with T_true = T_est · exp(ξ) for the pose T_ref_cur
    /// of the physical left camera (a twist in the current camera's axes; translation first,
    /// as ROS orders it; calibration units and radians). From the bundle adjustment's
    /// information with the points marginalised; `None` when not `Ok` or without
    /// `motion.refine_structure`. It assumes independent pixel errors: consistent with the
    /// actual errors to about 5 % in sigma when they are (synthetic correspondences), optimistic
    /// where image errors correlate (real images: inflate it before fusing).
    pub covariance: Option<Matrix6<f64>>,
    /// What the per-frame self-check of `StereoOdometry` found (all false for
    /// `estimate_pose`, which has no sequence to compare with).
    pub check: SelfCheck,
}

impl PoseEstimate {
    /// Whether the motion was estimated (`status` is `Ok`).
    pub fn ok(&self) -> bool {
        self.status == TrackingStatus::Ok
    }

    /// Inliers per temporal match (0 without matches).
    pub fn inlier_ratio(&self) -> f64 {
        self.num_inliers as f64 / self.num_matches.max(1) as f64
    }

    /// Pose of the current left camera in the reference left camera.
    pub fn pose(&self) -> Pose {
        self.motion.to_pose()
    }
}

/// Motion of the left camera between a reference and a current stereo pair.
///
/// The result is `ok` only with enough consistent correspondences; otherwise its `status`,
/// `failure` and `reason` say why, and the motion is the identity. Images of the wrong size,
/// or left and right swapped, are errors.
///
/// ```
/// use stereovo::{estimate_pose, scenarios, Params};
///
/// // A rendered KITTI-like car rig (0.54 m baseline), driving forward.
/// let seq = scenarios::car(2);
/// let (l0, r0) = (seq.left[0].view()?, seq.right[0].view()?);
/// let (l1, r1) = (seq.left[1].view()?, seq.right[1].view()?);
/// let est = estimate_pose(&l0, &r0, &l1, &r1, &seq.rig, &Params::default())?;
/// assert!(est.ok(), "{}", est.reason);
/// // P_cur = R P_ref + t; the pose of the current camera is its inverse.
/// let truth = seq.poses[1].0.translation.vector;
/// let got = est.pose().0.translation.vector;
/// assert!((got - truth).norm() < 0.01 * truth.norm());
/// # Ok::<(), stereovo::Error>(())
/// ```
pub fn estimate_pose(
    ref_left: &ImageView<'_>,
    ref_right: &ImageView<'_>,
    cur_left: &ImageView<'_>,
    cur_right: &ImageView<'_>,
    rig: &StereoRig,
    params: &Params,
) -> Result<PoseEstimate> {
    let mut fe = Frontend::new(rig, params)?;
    let mut a = FrameData::default();
    let mut b = FrameData::default();
    fe.process(ref_left, ref_right, &mut a)?;
    // Swapped images are an error, not a failed estimate.
    fe.first_pair_check(ref_left, ref_right, &a)?;
    fe.process(cur_left, cur_right, &mut b)?;
    Ok(fe.estimate(&a, &b, None)?.1)
}

/// Visual odometry over a sequence: keeps the previous frame's features and 3-D points and
/// chains each frame's motion into the trajectory of the left camera (`T_0_i`).
///
/// Every frame gets a pose: a frame that cannot be measured is extrapolated at constant
/// velocity with a status that says so, and the run goes on.
///
/// ```
/// use stereovo::{eval::evaluate, scenarios, Params, StereoOdometry};
///
/// let seq = scenarios::car(4);
/// let mut vo = StereoOdometry::new(&seq.rig, &Params::default())?;
/// for (left, right) in seq.left.iter().zip(&seq.right) {
///     if let Some(est) = vo.process(&left.view()?, &right.view()?)? {
///         assert!(est.ok(), "{}", est.reason);
///     }
/// }
/// assert_eq!(vo.trajectory().len(), 4);
/// // The pixel ranges the defaults derived for this rig.
/// assert!(vo.params().stereo.max_disparity.is_some());
/// let ev = evaluate(&seq.poses, vo.trajectory())?;
/// assert!(ev.final_drift_percent < 1.0, "{ev}");
/// # Ok::<(), stereovo::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct StereoOdometry {
    frontend: Frontend,
    reference: Option<FrameData>,
    spare: FrameData,
    /// Last good motion in the rectified frame (constant-velocity prediction).
    velocity: Option<Isometry3<f64>>,
    trajectory: Vec<Pose>,
    statuses: Vec<TrackingStatus>,
    /// Pose given to the next first frame (set by `resume_from`).
    origin: Option<Pose>,
    /// Trajectory index of the reference (key) frame.
    keyframe: usize,
    /// Recent `ok` frames, oldest first (at most `check.history`).
    history: std::collections::VecDeque<CheckSample>,
    /// Measured on the first pair.
    health: Option<CalibrationHealth>,
    /// Frames skipped since the reference (`skip_frame`): the next measurement spans
    /// `skipped + 1` frame intervals.
    skipped: usize,
}

impl StereoOdometry {
    /// Odometry for `rig` with `params`; the pixel ranges left unset are derived from the rig.
    pub fn new(rig: &StereoRig, params: &Params) -> Result<Self> {
        Ok(Self {
            frontend: Frontend::new(rig, params)?,
            reference: None,
            spare: FrameData::default(),
            velocity: None,
            trajectory: Vec::new(),
            statuses: Vec::new(),
            origin: None,
            keyframe: 0,
            history: Default::default(),
            health: None,
            skipped: 0,
        })
    }

    /// The rectified geometry the pipeline works in.
    pub fn geometry(&self) -> RectifiedStereo {
        self.frontend.geometry()
    }

    /// The parameters in use: the given ones with every pixel range derived from the rig
    /// (see [`Params::resolve`]).
    pub fn params(&self) -> &Params {
        &self.frontend.params
    }

    /// How well the calibration fits the images, measured on the first pair (`None` before
    /// it).
    pub fn calibration_health(&self) -> Option<&CalibrationHealth> {
        self.health.as_ref()
    }

    /// Processes the next stereo pair. Returns `None` for the first frame, else the motion from
    /// the previous frame. A frame that cannot be tracked yields an estimate with `ok() == false`;
    /// its pose is extrapolated at constant velocity, the odometry re-initialises on it and the
    /// run goes on. Errors are reserved for bad input (wrong image size, left and right
    /// swapped, ...).
    pub fn process(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
    ) -> Result<Option<PoseEstimate>> {
        if let Some(pool) = &self.frontend.pool {
            // Helpers parked since the last frame get up during the size checks and copies.
            pool.wake();
        }
        let mut cur = std::mem::take(&mut self.spare);
        let span = std::mem::take(&mut self.skipped) + 1;
        // Over skipped frames the constant-velocity prior spans several intervals.
        let prior = match self.velocity {
            Some(v) if span > 1 => Some(power(&v, span as f64)),
            v => v,
        };
        let FrontResult {
            tracked,
            narrowed,
            pending,
        } = self.track_or_detect(left, right, &mut cur, prior.as_ref())?;
        if let Some(range) = pending {
            self.frontend.match_detected(&mut cur, range, false)?;
        }
        let Some(reference) = self.reference.take() else {
            if self.health.is_none() {
                self.health = Some(self.frontend.first_pair_check(left, right, &cur)?);
            }
            self.reference = Some(cur);
            // After a reset the trajectory continues from its last pose.
            let start = self
                .origin
                .take()
                .or(self.trajectory.last().copied())
                .unwrap_or_else(Pose::identity);
            self.trajectory.push(start);
            self.statuses.push(TrackingStatus::Ok);
            self.keyframe = self.trajectory.len() - 1;
            return Ok(None);
        };
        let (mut rect_motion, mut est) =
            self.frontend
                .estimate_from(&reference, &cur, prior.as_ref(), tracked)?;
        if self.frontend.params.check.enabled {
            (rect_motion, est) =
                self.self_check(&reference, &mut cur, prior, rect_motion, est, narrowed)?;
        }
        let last = *self.trajectory.last().unwrap_or(&Pose::identity());
        let kf_pose = self.trajectory.get(self.keyframe).copied().unwrap_or(last);
        est.reference_frame = self.keyframe;
        let (pose, keep_keyframe) = match rect_motion {
            Some(m) => {
                self.velocity = Some(if span > 1 {
                    power(&m, 1.0 / span as f64)
                } else {
                    m
                });
                // Measured against the keyframe; below the flow threshold the keyframe stays.
                (
                    kf_pose.then(&est.motion.to_pose()),
                    est.mean_flow < self.frontend.params.keyframe.min_flow_px,
                )
            }
            // Lost: carry on at constant velocity so the path does not jump back, and
            // re-initialise on this frame.
            None => {
                let v = self.velocity.map_or(Isometry3::identity(), |v| {
                    self.frontend.rect.motion_to_physical(&v)
                });
                (last.then(&Motion(v).to_pose()), false)
            }
        };
        if est.ok() {
            // Report the step from the previous frame, whatever the keyframe.
            est.motion = Pose(last.0.inverse() * pose.0).to_motion();
        }
        self.trajectory.push(pose);
        self.statuses.push(est.status);
        if keep_keyframe {
            self.spare = cur;
            self.reference = Some(reference);
        } else {
            self.spare = reference;
            self.reference = Some(cur);
            self.keyframe = self.trajectory.len() - 1;
        }
        Ok(Some(est))
    }

    /// Fills `cur` from the pair. With a reference, a motion prior and `temporal.track`, the
    /// reference features are tracked first and new corners fill the free buckets; the tracks'
    /// correspondences are returned. Otherwise (or when fewer than three times
    /// `motion.min_inliers` tracks survive) every corner is detected and stereo-matched anew.
    /// New corners are searched first at the disparities the tracks (or, without tracking,
    /// the reference frame) show. The flag says whether anything was narrowed that way, so
    /// that a full search could find more. After tracking, the detected corners are left to
    /// match: the range to match them at is returned, for [`Frontend::match_detected`].
    fn track_or_detect(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        cur: &mut FrameData,
        prior: Option<&Isometry3<f64>>,
    ) -> Result<FrontResult> {
        let fe = &mut self.frontend;
        let Some(reference) = &self.reference else {
            fe.process(left, right, cur)?;
            return Ok(FrontResult {
                tracked: None,
                narrowed: false,
                pending: None,
            });
        };
        fe.prepare(left, right, cur)?;
        cur.feats.clear();
        cur.desc.clear();
        let (Some(prior), true) = (prior, fe.params.temporal.track) else {
            let range = fe.disparity_range(&reference.feats);
            fe.detect_and_match(cur, range, false)?;
            return Ok(FrontResult {
                tracked: None,
                narrowed: range.is_some(),
                pending: None,
            });
        };
        // Tracking and detection read the same new pair and nothing of each other: side by
        // side on the pool; only matching the new corners needs both. The tracks' motion
        // needs nothing of the new corners: it is estimated as soon as they are tracked,
        // while detection still runs (the same computation as in `estimate`, so the same
        // result), which leaves the matching of the new corners alone in the next step,
        // split evenly over the pool.
        let FrameData {
            left,
            right,
            feats,
            desc,
        } = cur;
        let (mut harris, mut corners) = (take(&mut fe.harris), take(&mut fe.corners));
        let pool = fe.pool.clone();
        let (g, mp) = (fe.rect.geometry, fe.params.motion);
        let (tracks, detected) = crate::par::join_in(
            pool.as_deref(),
            || {
                let corrs = fe.track(reference, [left, right], feats, desc, prior)?;
                let motion = (corrs.len() >= 3 * mp.min_inliers)
                    .then(|| crate::motion::estimate_motion(&g, &corrs, &mp, Some(prior)));
                Ok::<_, crate::Error>(motion.map(|m| (corrs, m)))
            },
            || stereo::detect_prepared(&mut harris, &mut corners, pool.as_deref(), left),
        );
        (fe.harris, fe.corners) = (harris, corners);
        let tracks = tracks?;
        detected?;
        let tracked = tracks.is_some();
        if !tracked {
            cur.feats.clear();
            cur.desc.clear();
        }
        let range = if tracked {
            fe.disparity_range(&cur.feats)
        } else {
            fe.disparity_range(&reference.feats)
        };
        // The new corners are matched by the caller (beside the motion, with a pool).
        Ok(FrontResult {
            tracked: tracks,
            narrowed: true,
            pending: Some(range),
        })
    }

    /// Poses `T_0_i` of the left camera, one per processed frame.
    pub fn trajectory(&self) -> &[Pose] {
        &self.trajectory
    }

    /// Status of each processed frame (the first is `Ok`).
    pub fn statuses(&self) -> &[TrackingStatus] {
        &self.statuses
    }

    /// Records a frame that could not be read (or was dropped) so that the trajectory keeps
    /// one pose per input frame: its pose is extrapolated at constant velocity, the frame is
    /// `lost`, and tracking re-initialises on the next pair.
    pub fn skip_frame(&mut self) {
        let last = *self.trajectory.last().unwrap_or(&Pose::identity());
        let pose = match (self.trajectory.is_empty(), self.velocity) {
            (true, _) => self.origin.take().unwrap_or(last),
            (false, Some(v)) => {
                last.then(&Motion(self.frontend.rect.motion_to_physical(&v)).to_pose())
            }
            (false, None) => last,
        };
        self.trajectory.push(pose);
        self.statuses.push(TrackingStatus::Lost);
        // The next pair is measured against the same reference, over one more frame.
        if self.reference.is_some() {
            self.skipped += 1;
        }
    }

    /// Restarts tracking with the next frame placed at `pose` (e.g. the last pose of an
    /// interrupted run).
    pub fn resume_from(&mut self, pose: Pose) {
        self.reset();
        self.origin = Some(pose);
    }

    /// Forgets the reference frame and velocity; the trajectory continues from its last pose.
    pub fn reset(&mut self) {
        self.reference = None;
        self.velocity = None;
    }
}

/// What [`StereoOdometry::track_or_detect`] leaves for the motion estimate.
struct FrontResult {
    /// The tracks' correspondences and their motion, when tracking held.
    tracked: Option<(Vec<Correspondence>, Result<crate::motion::MotionEstimate>)>,
    /// Whether new corners were searched at narrowed disparities first.
    narrowed: bool,
    /// Detected corners still to match, and the disparities to search first (`None`: all).
    pending: Option<Option<(usize, usize)>>,
}

/// `m` raised to the power `k` along its screw (rotation angle and translation scaled by `k`;
/// exact for the constant-velocity use here up to the screw's pitch).
fn power(m: &Isometry3<f64>, k: f64) -> Isometry3<f64> {
    let r = nalgebra::UnitQuaternion::from_scaled_axis(m.rotation.scaled_axis() * k);
    Isometry3::from_parts((m.translation.vector * k).into(), r)
}
