//! The motion between two processed frames (robust QUEST, then the refinement and the
//! two-view bundle adjustment, in `crate::motion`), and the one place where a
//! `PoseEstimate` is built from it: converted to the physical left camera, with its
//! diagnostics, or a failed estimate saying why.

use nalgebra::Isometry3;

use super::frontend::{FrameData, Frontend};
use super::{PoseEstimate, SelfCheck, TrackingStatus};
use crate::error::{Error, EstimationFailure, Result};
use crate::motion::{estimate_motion, Correspondence, MotionEstimate};
use crate::pose::Motion;

impl PoseEstimate {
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
            covariance: None,
            check: SelfCheck::default(),
        }
    }
}

impl Frontend {
    /// Motion between two processed frames, in the rectified left frame, with diagnostics,
    /// from matching their descriptors.
    pub(super) fn estimate(
        &mut self,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
    ) -> Result<(Option<Isometry3<f64>>, PoseEstimate)> {
        self.estimate_from(reference, current, prior, None)
    }

    /// As [`Frontend::estimate`], or from `tracked` when given: the correspondences
    /// [`Frontend::track`] found and their `estimate_motion` (on the same parameters and
    /// prior, so the same result as here).
    pub(super) fn estimate_from(
        &mut self,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
        tracked: Option<(Vec<Correspondence>, Result<MotionEstimate>)>,
    ) -> Result<(Option<Isometry3<f64>>, PoseEstimate)> {
        let mp = self.params.motion;
        let nf = current.feats.len();
        if nf < mp.min_inliers || reference.feats.len() < mp.min_inliers {
            let which = if nf < mp.min_inliers {
                "current"
            } else {
                "reference"
            };
            let failure = EstimationFailure::FewFeatures {
                frame: which,
                found: nf.min(reference.feats.len()),
                need: mp.min_inliers,
            };
            return Ok((None, PoseEstimate::failed(failure, nf, 0)));
        }
        let was_tracked = tracked.is_some();
        let scale_aware = self.params.temporal.scale_aware;
        let (mut corrs, computed) = match tracked {
            Some((c, m)) => (c, Some(m)),
            None => {
                let scale_motion = if scale_aware { prior } else { None };
                let c = self.correspondences(reference, current, prior, scale_motion)?;
                (c, None)
            }
        };
        if corrs.len() < mp.min_inliers {
            let failure = EstimationFailure::FewMatches {
                found: corrs.len(),
                need: mp.min_inliers,
            };
            return Ok((None, PoseEstimate::failed(failure, nf, corrs.len())));
        }
        let mut result = match computed {
            Some(r) => r,
            None => estimate_motion(&self.rect.geometry, &corrs, &mp, prior),
        };
        if scale_aware && !was_tracked {
            // Second pass: refine every match again with the scale change the first estimate
            // predicts, then re-estimate from there.
            if let Ok(first) = &result {
                let m = first.motion;
                let again = self.correspondences(reference, current, Some(&m), Some(&m))?;
                if again.len() >= mp.min_inliers {
                    if let Ok(second) = estimate_motion(&self.rect.geometry, &again, &mp, Some(&m))
                    {
                        corrs = again;
                        result = Ok(second);
                    }
                }
            }
        }
        match result {
            Ok(est) => {
                let motion = self.rect.motion_to_physical(&est.motion);
                let flows = corrs
                    .iter()
                    .zip(&est.inliers)
                    .filter(|(_, &k)| k)
                    .map(|(c, _)| {
                        ((c.cur_obs.u - c.ref_obs.u).powi(2) + (c.cur_obs.v - c.ref_obs.v).powi(2))
                            .sqrt()
                    });
                let mean_flow = flows.sum::<f64>() / est.num_inliers.max(1) as f64;
                let pe = PoseEstimate {
                    motion: Motion(motion),
                    status: TrackingStatus::Ok,
                    num_features: nf,
                    num_matches: corrs.len(),
                    num_inliers: est.num_inliers,
                    rms_error: est.rms_error,
                    reason: String::new(),
                    failure: None,
                    mean_flow,
                    reference_frame: 0,
                    disparity_offset: est.disparity_offset,
                    covariance: est.covariance.map(|c| self.rect.covariance_to_physical(&c)),
                    check: SelfCheck::default(),
                    points: corrs
                        .iter()
                        .zip(&est.inliers)
                        .filter(|(_, &k)| k)
                        .map(|(c, _)| {
                            let p = self.rect.point_to_physical(&c.p_cur);
                            [p.x, p.y, p.z]
                        })
                        .collect(),
                };
                Ok((Some(est.motion), pe))
            }
            Err(Error::Estimation(failure)) => {
                Ok((None, PoseEstimate::failed(failure, nf, corrs.len())))
            }
            Err(e) => Err(e),
        }
    }
}
