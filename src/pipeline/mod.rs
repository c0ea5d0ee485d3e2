//! The end-to-end method: per stereo pair rectify → (pre-process) → Harris → NCC row matching
//! with Lucas-Kanade sub-pixel refinement → triangulation; between pairs, the reference
//! features are tracked by LK from the constant-velocity prediction (descriptor matching when
//! there is no prediction or too few tracks survive), new corners fill the free buckets, and
//! robust QUEST gives the motion (+ reprojection refinement). `estimate_pose` handles two
//! pairs, `StereoOdometry` a sequence, chaining motions into the trajectory of the left camera.
//! Every motion is reported for the physical left camera in its own (unrectified) axes.
//!
//! The rooms, from the bottom: `frame` (the records the stages hand each other), the stages
//! `prepare`, `detect`, `stereo`, `track`, `estimate`, `scale_space` (multi-scale matches
//! for a seed when a frame has no usable prior) and `calibration`, the `frontend` that
//! calls them in order, the self-check (`check`), the back end's sliding window (`window`)
//! and the self-calibration (`selfcal`) beside it, and the frame loop (`odometry`).
//! `result` holds what the pipeline hands out.

mod calibration;
mod check;
mod detect;
mod estimate;
mod frame;
mod frontend;
mod odometry;
mod prepare;
mod result;
mod scale_space;
mod selfcal;
mod stereo;
mod track;
mod window;

use crate::base::error::Result;
use crate::base::image::ImageView;
use crate::geometry::camera::StereoRig;
use crate::params::Params;

pub use calibration::{CalibrationHealth, RowFit, MAX_ROW_ERROR_DEG};
use frame::FrameData;
use frontend::Frontend;
pub use odometry::StereoOdometry;
pub use result::{CheckCounts, PoseEstimate, SelfCheck, TrackingStatus};
pub use selfcal::{CalibrationEstimate, RowCorrection};

/// Motion of the left camera between a reference and a current stereo pair.
///
/// The result is `ok` only with enough consistent correspondences; otherwise its `status`,
/// `failure` and `reason` say why, and the motion is the identity. Images of the wrong size,
/// or left and right swapped, are errors.
///
/// ```
/// use stereovo::{estimate_pose, synth::scenarios, Params};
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
