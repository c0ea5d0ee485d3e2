//! The motion between two processed frames (robust QUEST, then the refinement and the
//! two-view bundle adjustment, in `crate::motion`), and the one place where a
//! `PoseEstimate` is built from it: converted to the physical left camera, with its
//! diagnostics, or a failed estimate saying why. When the frame's tracks gave no motion, the
//! correspondences come from descriptor matching, refined a second time with the scale change
//! the first estimate predicts (`temporal.scale_aware`); without a motion prior, a match that
//! gives no motion is tried again under a few steps along the view, with the reference's
//! descriptors re-sampled at the patch growth each step predicts. When every measurement
//! failed, the same matches give seeds: motions from as few as six of them, to track from.

use nalgebra::Isometry3;

use super::frame::FrameData;
use super::prepare::Prepare;
use super::result::{PoseEstimate, SelfCheck, TrackingStatus};
use super::track::Track;
use crate::base::error::{Error, EstimationFailure, Result};
use crate::base::par::Workers;
use crate::geometry::pose::Motion;
use crate::geometry::{Correspondence, RectifiedStereo};
use crate::motion::{
    estimate_motion_from_rough, estimate_motion_valid as estimate_motion, measure_disparity_offset,
    MotionEstimate, MotionParams,
};

/// Consistent matches a seed needs (see [`Estimate::seeds`]): the fewest for which a
/// chance consensus is rare. A seed is only a starting point; its tracks are judged as any
/// measurement.
const SEED_INLIERS: usize = 6;

/// A seed's inlier threshold, in `motion.inlier_threshold`s. After a long step the
/// reference's depth noise moves a near point's forward projection by more than the
/// threshold (car drive, 8 m steps: a point 15 m ahead and 3 m aside, 0.1 px of disparity
/// noise, lands 2.5 px off under the true motion), so a correct near match fails it; a seed
/// only has to place the features within Lucas-Kanade's reach.
const SEED_THRESHOLD_FACTOR: f64 = 2.0;

/// How much wider a multi-scale seed's inlier threshold is than a seed's: a match from level
/// k is placed to about s_k / 2 px and its reference point's depth to s_k times the
/// full-resolution noise, which a long step carries into several pixels. On the car drive fed
/// every 10th frame (five stretches of 240 frames), 1x, 2x and 4x gave 73, 79 and 87 of 115
/// frames `ok`, 8x the same as 4x on the first two, none wrong; a wrong seed costs a tracking, which
/// it does not pass.
const SCALE_SEED_THRESHOLD_FACTOR: f64 = 4.0;

/// The largest turn between two frames the sweep of turns tries (`Estimate::turn_seeds`), in
/// degrees.
const MAX_TURN_SWEEP_DEG: f64 = 30.0;

/// The most turns each way the sweep tries (each one descriptor matching): a window of no
/// prior narrower than 30° / 8 of the view spaces them wider.
const MAX_TURN_SWEEP_STEPS: usize = 8;

/// The motion stage: the estimator's parameters and the geometry it works in.
#[derive(Debug, Clone)]
pub(super) struct Estimate {
    params: MotionParams,
    /// `temporal.scale_aware`.
    scale_aware: bool,
    /// Whether each motion's inliers also measure the disparity offset (`selfcal.enabled`).
    measure_offset: bool,
    g: RectifiedStereo,
}

impl Estimate {
    pub(super) fn new(
        params: MotionParams,
        scale_aware: bool,
        measure_offset: bool,
        g: RectifiedStereo,
    ) -> Self {
        Self {
            params,
            scale_aware,
            measure_offset,
            g,
        }
    }

    /// Works from now on in `g` (the same pair with another disparity offset).
    pub(super) fn set_geometry(&mut self, g: RectifiedStereo) {
        self.g = g;
    }

    /// Motions along the view (rectified z, forward and back) by which the patch of a point at
    /// the reference's median depth grows by 1.25x, 1.6x or shrinks by as much.
    /// The factor F (columns: principal point in u, in v, baseline, rotation size) of how the
    /// rectified motion `m` (`T_cur_ref`) moves under systematic errors, at their spreads, in
    /// the perturbation of the motion's covariance (left, ξ = (v, ω)). A principal point off
    /// by c in u seems to turn both cameras by c / f about y: M' = Q M Qᵀ, so
    /// ξ = (I - Ad(M)) (0, ω_c), i.e. v = -t × (R ω_c), ω = ω_c - R ω_c. A baseline off by the
    /// fraction s scales the translation: v = s t. A rotation size off by the fraction k:
    /// ω = k θ, θ the rotation vector. A rotation drift of d rad per baseline travelled, about
    /// each axis: ω_k = d |t| / b.
    fn systematic_factor(&self, m: &Isometry3<f64>) -> crate::geometry::pose::SystematicFactor {
        let r = m.rotation.to_rotation_matrix().into_inner();
        let t = m.translation.vector;
        let (c, g) = (self.params.principal_point_sigma, &self.g);
        let mut f = crate::geometry::pose::SystematicFactor::zeros();
        for (col, w) in [
            (0, nalgebra::Vector3::new(0.0, c / g.fx, 0.0)),
            (1, nalgebra::Vector3::new(c / g.fy, 0.0, 0.0)),
        ] {
            let rw = r * w;
            f.fixed_view_mut::<3, 1>(0, col).copy_from(&-t.cross(&rw));
            f.fixed_view_mut::<3, 1>(3, col).copy_from(&(w - rw));
        }
        f.fixed_view_mut::<3, 1>(0, 2)
            .copy_from(&(t * self.params.baseline_sigma));
        f.fixed_view_mut::<3, 1>(3, 3)
            .copy_from(&(m.rotation.scaled_axis() * self.params.rotation_sigma));
        let drift = self.params.rotation_drift_sigma * t.norm() / g.baseline;
        for k in 0..3 {
            f[(3 + k, 4 + k)] = drift;
        }
        f
    }

    /// The consensus of the matches `est` rejected (at least `motion.min_inliers` of them,
    /// `SEED_INLIERS` agreeing; a rough motion, without the bundle adjustment), for the
    /// self-check to compare with `est` (`SelfCheck::rival`). Only a measurement with a prior
    /// needs one: without a prediction nothing prefers a rival.
    fn rival(&self, corrs: &[Correspondence], est: &MotionEstimate) -> Option<Isometry3<f64>> {
        let rejected: Vec<Correspondence> = corrs
            .iter()
            .zip(&est.inliers)
            .filter(|(_, &k)| !k)
            .map(|(c, _)| *c)
            .collect();
        if rejected.len() < self.params.min_inliers {
            return None;
        }
        let mut mp = self.params;
        mp.min_inliers = SEED_INLIERS;
        mp.refine_structure = false;
        estimate_motion(&self.g, &rejected, &mp, None)
            .ok()
            .map(|e| e.motion)
    }

    fn step_hypotheses(&self, reference: &FrameData) -> Vec<Isometry3<f64>> {
        let mut z: Vec<f64> = reference.feats.iter().map(|f| f.p.z).collect();
        if z.is_empty() {
            return Vec::new();
        }
        let mid = z.len() / 2;
        let z_med = *z.select_nth_unstable_by(mid, f64::total_cmp).1;
        [1.25, 1.6, 0.8, 0.625]
            .iter()
            .map(|grow| {
                // Forward by tz: Z_cur = Z_ref - tz = Z_ref / grow.
                let tz = z_med * (1.0 - 1.0 / grow);
                Isometry3::translation(0.0, 0.0, -tz)
            })
            .collect()
    }

    /// Rough motions to track from when every measurement failed: for the descriptor
    /// matches without a prior, under `prior` and under each step along the view (the
    /// reference's descriptors re-sampled at the growth each predicts), the consensus of
    /// as few as `SEED_INLIERS` matches. Across a large step most near corners are not
    /// detected again at the same points, so the matches rarely reach `motion.min_inliers`;
    /// a few consistent ones still place the reference's features close enough for
    /// Lucas-Kanade, whose tracks are then the measurement. Oldest hypothesis first.
    pub(super) fn seeds(
        &self,
        track: &mut Track,
        pool: Option<&Workers>,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
    ) -> Result<Vec<Isometry3<f64>>> {
        let mut hyps: Vec<Option<Isometry3<f64>>> = vec![None];
        hyps.extend(prior.copied().map(Some));
        hyps.extend(self.step_hypotheses(reference).into_iter().map(Some));
        self.seeds_under(track, pool, reference, current, hyps)
    }

    /// The seed of each hypothesis, in order: the consensus of `SEED_INLIERS` of the
    /// descriptor matches under it (`None`: the matches without a prior), where there is one.
    fn seeds_under(
        &self,
        track: &mut Track,
        pool: Option<&Workers>,
        reference: &FrameData,
        current: &FrameData,
        hyps: impl IntoIterator<Item = Option<Isometry3<f64>>>,
    ) -> Result<Vec<Isometry3<f64>>> {
        let mp = self.seed_params(1.0);
        let mut seeds = Vec::new();
        for h in hyps {
            let c = match &h {
                None => track.correspondences(pool, reference, current, None, None)?,
                Some(h) => track.correspondences_under(pool, reference, current, h)?,
            };
            if let Ok(e) = estimate_motion(&self.g, &c, &mp, None) {
                seeds.push(e.motion);
            }
        }
        Ok(seeds)
    }

    /// Rough motions when no other hypothesis gave a seed: the descriptor matches under turns
    /// about the rectified vertical axis (y), both ways, spaced by the angle the window of no
    /// prior spans (atan(`temporal.search_radius` / f): every turn within `MAX_TURN_SWEEP_DEG`
    /// lands within half a window of one of them; at most `MAX_TURN_SWEEP_STEPS` each way,
    /// spaced wider for a narrower window), each consensus of `SEED_INLIERS` matches a seed.
    /// A vehicle turning turns the view sideways by more than that window (the paper's rover
    /// fed every 10th frame: 8.9° at its cold start, 25-29° a step in its turn): with no
    /// prediction of it, no descriptor matches in the window around where a point was.
    /// Smallest turn first.
    pub(super) fn turn_seeds(
        &self,
        track: &mut Track,
        pool: Option<&Workers>,
        reference: &FrameData,
        current: &FrameData,
    ) -> Result<Vec<Isometry3<f64>>> {
        let Some(radius) = track.search_radius() else {
            return Ok(Vec::new());
        };
        let widest = MAX_TURN_SWEEP_DEG.to_radians();
        let step = (radius as f64 / self.g.fx)
            .atan()
            .max(widest / MAX_TURN_SWEEP_STEPS as f64);
        if !step.is_finite() {
            return Ok(Vec::new());
        }
        let turns = (widest / step).ceil() as usize;
        let hyps = (1..=turns).flat_map(|k| {
            [1.0, -1.0].map(|sign| {
                Some(Isometry3::rotation(
                    nalgebra::Vector3::y() * (sign * k as f64 * step),
                ))
            })
        });
        self.seeds_under(track, pool, reference, current, hyps)
    }

    /// The motion parameters of a seed's consensus: `SEED_INLIERS` matches, within the seeds'
    /// threshold widened `wider` times more.
    fn seed_params(&self, wider: f64) -> MotionParams {
        let mut mp = self.params;
        mp.min_inliers = mp.min_inliers.min(SEED_INLIERS);
        mp.inlier_threshold *= SEED_THRESHOLD_FACTOR * wider;
        mp
    }

    /// The consensus of the multi-scale matches `corrs` as a seed (see `ScaleSpace`): at
    /// least `SEED_INLIERS` of them agreeing within the seeds' threshold widened by
    /// `SCALE_SEED_THRESHOLD_FACTOR`.
    pub(super) fn seed(&self, corrs: &[Correspondence]) -> Option<Isometry3<f64>> {
        let mp = self.seed_params(SCALE_SEED_THRESHOLD_FACTOR);
        estimate_motion(&self.g, corrs, &mp, None)
            .ok()
            .map(|e| e.motion)
    }

    /// The motion of the tracks alone (`None` with fewer than three times
    /// `motion.min_inliers` of them, twice when `wide`), as [`Estimate::run`] computes it from
    /// them. Tracks from a rough motion (`wide`) are the last measurement of a frame, where
    /// a long step leaves few features in view (car drive fed every 10th frame: 25-45 of
    /// some 480 hold from the true motion), and they still need the support of a seed
    /// tracking to place it (`SelfChecker::seeded`); their inlier test follows the depth
    /// noise carried over the step ([`estimate_motion_from_rough`]).
    pub(super) fn tracks_motion(
        &self,
        corrs: &[Correspondence],
        prior: &Isometry3<f64>,
        wide: bool,
    ) -> Option<Result<MotionEstimate>> {
        let (need, mp) = (
            if wide { 2 } else { 3 } * self.params.min_inliers,
            &self.params,
        );
        (corrs.len() >= need).then(|| match wide {
            true => estimate_motion_from_rough(&self.g, corrs, mp, prior),
            false => estimate_motion(&self.g, corrs, mp, Some(prior)),
        })
    }

    /// Motion between two processed frames, in the rectified left frame, with diagnostics:
    /// from `tracked` when given (the correspondences [`Track::track`] found and their
    /// `estimate_motion`, on the same parameters and prior, so the same result as here), else
    /// from matching the frames' descriptors with `track`. `prepare` converts the result to
    /// the physical left camera.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn run(
        &self,
        prepare: &Prepare,
        track: &mut Track,
        pool: Option<&Workers>,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
        tracked: Option<(Vec<Correspondence>, Result<MotionEstimate>)>,
    ) -> Result<(Option<Isometry3<f64>>, PoseEstimate)> {
        let mp = self.params;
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
        let scale_aware = self.scale_aware;
        let (mut corrs, computed) = match tracked {
            Some((c, m)) => (c, Some(m)),
            None => {
                let scale_motion = if scale_aware { prior } else { None };
                let c = track.correspondences(pool, reference, current, prior, scale_motion)?;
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
            None => estimate_motion(&self.g, &corrs, &mp, prior),
        };
        if prior.is_none() && result.is_err() {
            // Without a prior the descriptors compare patches at the reference's scale, which
            // a large step along the view changes for near points: try steps forward and back
            // that grow (or shrink) the patch at the median depth by 1.25x and 1.6x, and keep
            // the hypothesis whose matches give the most inliers.
            let mut best: Option<(Vec<Correspondence>, MotionEstimate)> = None;
            for h in self.step_hypotheses(reference) {
                let c = track.correspondences_under(pool, reference, current, &h)?;
                if c.len() < mp.min_inliers {
                    continue;
                }
                if let Ok(e) = estimate_motion(&self.g, &c, &mp, None) {
                    if best
                        .as_ref()
                        .is_none_or(|b| e.num_inliers > b.1.num_inliers)
                    {
                        best = Some((c, e));
                    }
                }
            }
            if let Some((c, e)) = best {
                corrs = c;
                result = Ok(e);
            }
        }
        if scale_aware && !was_tracked {
            // Second pass: refine every match again with the scale change the first estimate
            // predicts, then re-estimate from there.
            if let Ok(first) = &result {
                let m = first.motion;
                let again = track.correspondences(pool, reference, current, Some(&m), Some(&m))?;
                if again.len() >= mp.min_inliers {
                    if let Ok(second) = estimate_motion(&self.g, &again, &mp, Some(&m)) {
                        corrs = again;
                        result = Ok(second);
                    }
                }
            }
        }
        match result {
            Ok(est) => {
                let motion = prepare.motion_to_physical(&est.motion);
                let flows = corrs
                    .iter()
                    .zip(&est.inliers)
                    .filter(|(_, &k)| k)
                    .map(|(c, _)| {
                        ((c.cur_obs.u - c.ref_obs.u).powi(2) + (c.cur_obs.v - c.ref_obs.v).powi(2))
                            .sqrt()
                    });
                let mean_flow = flows.sum::<f64>() / est.num_inliers.max(1) as f64;
                // The pose's uncertainty: the points' noise and the errors common to them (the
                // model), plus what the residuals show beyond it.
                let model_covariance = est.covariance.map(|c| {
                    prepare
                        .covariance_to_physical(&(c + est.consider_covariance.unwrap_or_default()))
                });
                let excess = est
                    .excess_covariance
                    .map(|e| prepare.covariance_to_physical(&e));
                let offset_measurement = if self.measure_offset {
                    measure_disparity_offset(&self.g, &corrs, &est, &mp)
                } else {
                    None
                };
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
                    offset_measurement,
                    covariance: model_covariance.map(|m| m + excess.unwrap_or_default()),
                    model_covariance,
                    leave_out: est.leave_out,
                    rival: prior.and_then(|_| self.rival(&corrs, &est)),
                    systematic_factor: est
                        .covariance
                        .map(|_| prepare.factor_to_physical(&self.systematic_factor(&est.motion))),
                    check: SelfCheck::default(),
                    repeated: false,
                    points: corrs
                        .iter()
                        .zip(&est.inliers)
                        .filter(|(_, &k)| k)
                        .map(|(c, _)| {
                            let p = prepare.point_to_physical(&c.p_cur);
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
