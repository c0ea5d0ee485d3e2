//! Motion from 3-D–3-D correspondences: QUEST on centred point sets inside a seeded RANSAC
//! (`ransac`), refit on the inliers (optionally weighted by triangulation uncertainty), then
//! either a Gauss-Newton refinement on SE(3) of the stereo reprojection error in both
//! directions (`refine`) or the two-view bundle adjustment of motion and points with its
//! covariance (`ba`), with Huber weights. All of it in the rectified left frame.

mod ba;
mod ransac;
mod refine;
pub mod window;

use documented::DocumentedFields;
use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3};
use serde::{Deserialize, Serialize};

use crate::base::error::{Error, EstimationFailure, Result};
use crate::base::range::{check_fields, field, FieldRange, Range};
use crate::geometry::triangulate::project_stereo;
use crate::geometry::{Correspondence, RectifiedStereo, StereoObs};
use ba::{two_view_ba, BaSettings};
pub use ba::{LeaveOut, LEAVE_OUT};
use ransac::ransac_gained;
pub use ransac::{ransac, MotionSolver, QuestSolver};
use refine::{adaptive_threshold, refine_motion};

/// Motion-estimation parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct MotionParams {
    /// RANSAC hypotheses drawn at most.
    pub ransac_iterations: usize,
    /// RANSAC stops early once this confidence of having drawn an all-inlier sample is reached.
    pub ransac_confidence: f64,
    /// Inlier threshold on the stereo reprojection error, in pixels.
    pub inlier_threshold: f64,
    /// Fewer inliers than this and the estimate is rejected.
    pub min_inliers: usize,
    /// Seed of RANSAC's random sampling: the same seed gives the same result.
    pub seed: u64,
    /// Weight QUEST by each point's triangulation uncertainty (depth variance ∝ Z⁴).
    pub uncertainty_weighting: bool,
    /// Refine on reprojection error after QUEST; off reproduces the paper's pure QUEST result.
    pub refine: bool,
    /// Gauss-Newton iterations of the refinement at most.
    pub refine_iterations: usize,
    /// Huber threshold of the refinement, in pixels.
    pub huber: f64,
    /// Refine each 3-D point together with the motion (two-view bundle adjustment, Schur
    /// complement) instead of holding the triangulated points fixed: removes the scale bias that
    /// noisy far-point depths otherwise cause.
    pub refine_structure: bool,
    /// Also estimate a constant disparity offset (residual calibration error) in the two-view
    /// bundle adjustment; reported per frame, not applied to later frames.
    pub estimate_disparity_offset: bool,
    /// After the first refinement pass, keep for the second only the correspondences within
    /// three times the median residual (capped at twice `inlier_threshold`): the cut follows
    /// the data's own noise (about 3.2 sigma for Gaussian errors) instead of a fixed pixel
    /// count, so slightly wrong matches (occlusion edges, drifting tracks) stop pulling the
    /// solution where the noise is low.
    pub adaptive_threshold: bool,
    /// Spread (px) of an error of the rectified principal point common to both cameras, a
    /// systematic calibration error: every motion is then seen turned by the same rotation
    /// (its size over the focal length), so a chain of motions drifts sideways with the
    /// distance travelled. One frame's share is within its noise; it enters only
    /// `PoseEstimate::systematic_factor`, which the odometry chain sums.
    pub principal_point_sigma: f64,
    /// Relative spread of the baseline, a systematic calibration error too: it scales every
    /// motion's translation alike (`PoseEstimate::systematic_factor`).
    pub baseline_sigma: f64,
    /// Relative spread of an error of every rotation's size common to all frames
    /// (`PoseEstimate::systematic_factor`). The renderer's rigs show one that the principal
    /// point and the baseline do not explain: the wide rig's yaw, turning 0.3° a frame before
    /// scenery 40-70 m away, comes out 0.6 % short in the mean (docs/accuracy.md).
    pub rotation_sigma: f64,
    /// Spread of a rotation drift common to all frames, in rad per baseline travelled, about
    /// each axis (`PoseEstimate::systematic_factor`): visual odometry's heading and attitude
    /// drift with the distance (KITTI ranks it in degrees per 100 m). 1.5e-5 is 0.16° per
    /// 100 m on KITTI's 0.54 m baseline; on the renderer's 650-frame car drive the pitch
    /// drifts by 2.2e-5 rad a frame (1 m) in the mean (docs/accuracy.md).
    pub rotation_drift_sigma: f64,
}

impl Default for MotionParams {
    fn default() -> Self {
        Self {
            ransac_iterations: 300,
            ransac_confidence: 0.9999,
            inlier_threshold: 1.5,
            min_inliers: 12,
            seed: 0x5eed,
            uncertainty_weighting: true,
            refine: true,
            refine_iterations: 20,
            huber: 0.7,
            refine_structure: true,
            estimate_disparity_offset: false,
            adaptive_threshold: true,
            principal_point_sigma: 0.5,
            baseline_sigma: 5e-4,
            rotation_sigma: 3e-3,
            rotation_drift_sigma: 1.5e-5,
        }
    }
}

impl MotionParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field(
            "motion.ransac_iterations",
            Range::int(1, 100_000),
            "bounds a frame's work",
        ),
        field("motion.ransac_confidence", Range::open(0.0, 1.0), ""),
        field("motion.inlier_threshold", Range::above(0.0, 100.0), "px"),
        field("motion.min_inliers", Range::int(3, 100_000), ""),
        field(
            "motion.seed",
            Range::int(0, i64::MAX as u64),
            "a TOML integer",
        ),
        field("motion.uncertainty_weighting", Range::Bool, ""),
        field("motion.refine", Range::Bool, ""),
        field(
            "motion.refine_iterations",
            Range::int(0, 1000),
            "bounds a frame's work",
        ),
        field("motion.huber", Range::above(0.0, 100.0), "px"),
        field("motion.refine_structure", Range::Bool, ""),
        field("motion.estimate_disparity_offset", Range::Bool, ""),
        field("motion.adaptive_threshold", Range::Bool, ""),
        field(
            "motion.principal_point_sigma",
            Range::closed(0.0, 100.0),
            "px",
        ),
        field(
            "motion.baseline_sigma",
            Range::closed(0.0, 1.0),
            "a fraction of the baseline",
        ),
        field(
            "motion.rotation_sigma",
            Range::closed(0.0, 1.0),
            "a fraction of the rotation",
        ),
        field(
            "motion.rotation_drift_sigma",
            Range::closed(0.0, 0.1),
            "rad per baseline",
        ),
    ];

    /// Checks every field against its range (and the fields against each other); the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

/// Result of motion estimation in the rectified left frame (`T_cur_ref`).
#[derive(Debug, Clone)]
pub struct MotionEstimate {
    /// `T_cur_ref`: maps reference-frame points into the current frame.
    pub motion: Isometry3<f64>,
    /// Which correspondences are inliers.
    pub inliers: Vec<bool>,
    /// How many are.
    pub num_inliers: usize,
    /// RMS stereo reprojection error of the inliers (px).
    pub rms_error: f64,
    /// Estimated disparity offset (px) when `estimate_disparity_offset`, else 0.
    pub disparity_offset: f64,
    /// Covariance of the left perturbation ξ = (v, ω) (motion_true = exp(ξ) · motion), from the
    /// bundle adjustment's Gauss-Newton information with the points marginalised and the
    /// residual variance estimated from the inliers; `None` without the structure refinement.
    pub covariance: Option<Matrix6<f64>>,
    /// What image errors common to every point of the pair (a disparity offset, a shift of
    /// the current image) add to `covariance`, which leaves them out (same perturbation).
    pub consider_covariance: Option<Matrix6<f64>>,
    /// What the inliers' residuals show beyond `covariance` + `consider_covariance` (errors of
    /// unequal spread: the positive part of the sandwich estimate over them, same
    /// perturbation).
    pub excess_covariance: Option<Matrix6<f64>>,
    /// The step without the three inliers that inform its translation most ([`LeaveOut`]:
    /// the rest's translation sigma, RMS over its axes in calibration units, infinite when
    /// they leave it undetermined, and how far they move the motion): how far the step
    /// rests on a few points; `None` without the structure refinement.
    pub leave_out: Option<LeaveOut>,
}

/// One pair's measurement of the disparity offset δ and its growth across the image κ left in
/// the geometry it was measured with (px, on top of `RectifiedStereo::disparity_offset` and
/// `disparity_curvature`), from [`measure_disparity_offset`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetMeasurement {
    /// δ (px).
    pub delta: f64,
    /// Its standard deviation (px): large when the pair cannot tell δ from the motion's
    /// scale (a pure rotation, every point at one depth).
    pub sigma: f64,
    /// κ (px): the disparity offset grows by κ·x_r² towards the image's sides.
    pub curvature: f64,
    /// Its standard deviation (px).
    pub curvature_sigma: f64,
    /// The covariance of (δ, κ) (px²).
    pub covariance: nalgebra::Matrix2<f64>,
    /// Correspondences used.
    pub used: usize,
    /// The motion adjusted with δ and κ free (reference to current, in the geometry's
    /// frame): the pair's step with the offsets it shows.
    pub motion: Isometry3<f64>,
    /// How that motion's left perturbation (v, ω) follows (δ, κ) held elsewhere, the rest
    /// adjusted again (first order; see [`OffsetMeasurement::motion_at`]).
    pub motion_gain: nalgebra::SMatrix<f64, 6, 2>,
}

impl OffsetMeasurement {
    /// The pair's motion with the offsets held at `offsets` (δ, κ, px, on top of the geometry
    /// it was measured with) and the motion and points adjusted again: the adjustment's
    /// motion moved along [`OffsetMeasurement::motion_gain`] by the offsets' difference from
    /// the measured ones. First order: the depths' dependence on δ is smooth over the pixel
    /// or so the offsets differ by.
    pub fn motion_at(&self, offsets: &nalgebra::Vector2<f64>) -> Isometry3<f64> {
        let d = self.motion_gain * (offsets - nalgebra::Vector2::new(self.delta, self.curvature));
        crate::geometry::pose::left_perturbed(&self.motion, d.as_slice())
    }
}

/// Measures the disparity offset the inliers of a motion estimate show: the two-view bundle
/// adjustment of `estimate`'s motion and points with δ and κ free (u_r = f x_r + c_x - δ -
/// κ x_r², x_r = (X - b) / Z), started from `estimate`, on its inliers. A near and a far point
/// moved by one rigid motion agree only at the right δ, which makes it observable from one
/// pair with depth contrast; a point seen at two columns, or points at one depth across the
/// image, make κ so. `None` with too few inliers or a singular problem.
pub fn measure_disparity_offset(
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    estimate: &MotionEstimate,
    params: &MotionParams,
) -> Option<OffsetMeasurement> {
    if estimate.inliers.len() != corrs.len() {
        return None;
    }
    let ba = two_view_ba(
        g,
        corrs,
        &estimate.inliers,
        &estimate.motion,
        BaSettings {
            // Started at the converged motion, only δ and the points move: a few steps do.
            iterations: params.refine_iterations.min(5),
            huber: params.huber,
            delta0: Some(0.0),
            with_convergence: true,
            with_consider: false,
        },
    );
    let covariance = ba.offsets_covariance?;
    let motion_gain = ba.offsets_gain?;
    (ba.delta.is_finite() && ba.kappa.is_finite()).then_some(OffsetMeasurement {
        delta: ba.delta,
        sigma: covariance[(0, 0)].sqrt(),
        curvature: ba.kappa,
        curvature_sigma: covariance[(1, 1)].sqrt(),
        covariance,
        used: estimate.num_inliers,
        motion: ba.motion,
        motion_gain,
    })
}

/// A motion as its rotation matrix and translation: scoring many points against one motion
/// rotates each by 9 products instead of the quaternion's some 30.
pub(crate) struct RigidMatrix {
    r: Matrix3<f64>,
    t: Vector3<f64>,
}

impl RigidMatrix {
    pub(crate) fn new(m: &Isometry3<f64>) -> Self {
        Self {
            r: m.rotation.to_rotation_matrix().into_inner(),
            t: m.translation.vector,
        }
    }
}

/// Symmetric stereo reprojection error (max over both directions and both images), in px,
/// each direction's error divided by its `gain` ([`depth_noise_gains`]; 1 for the plain
/// error).
#[inline]
pub(crate) fn reprojection_error(
    g: &RectifiedStereo,
    m: &RigidMatrix,
    c: &Correspondence,
    [gf, gb]: [f64; 2],
) -> f64 {
    let fwd = m.r * c.p_ref + m.t;
    let bwd = m.r.tr_mul(&(c.p_cur - m.t));
    let (Some(a), Some(b)) = (project_stereo(g, &fwd), project_stereo(g, &bwd)) else {
        return f64::INFINITY;
    };
    let ef = ((a[0] - c.cur_obs.u).powi(2) + (a[1] - c.cur_obs.v).powi(2))
        .max((a[2] - c.cur_obs.ur).powi(2));
    let eb = ((b[0] - c.ref_obs.u).powi(2) + (b[1] - c.ref_obs.v).powi(2))
        .max((b[2] - c.ref_obs.ur).powi(2));
    (ef / (gf * gf)).max(eb / (gb * gb)).sqrt()
}

/// The depth-noise gains of `c` under the motion `m` ([`depth_noise_gain`]), forward and
/// backward (1 where a point does not project).
pub(crate) fn depth_noise_gains(
    g: &RectifiedStereo,
    m: &RigidMatrix,
    c: &Correspondence,
) -> [f64; 2] {
    let fwd = m.r * c.p_ref + m.t;
    let bwd = m.r.tr_mul(&(c.p_cur - m.t));
    let (Some(a), Some(b)) = (project_stereo(g, &fwd), project_stereo(g, &bwd)) else {
        return [1.0; 2];
    };
    [
        depth_noise_gain(g, &c.p_ref, &fwd, &(m.r * c.p_ref), &a, &c.ref_obs),
        depth_noise_gain(g, &c.p_cur, &bwd, &m.r.tr_mul(&c.p_cur), &b, &c.cur_obs),
    ]
}

/// The amplification J of a point's depth noise that `motion.inlier_threshold` is taken to
/// tolerate: a point seen alike in both frames has J = 1, and the threshold was set on steps
/// of 1-5 m, where all but the nearest points stay within J = 2.
const TOLERATED_GAIN: f64 = 2.0;

/// How much the depth noise of point `p` (observed as `obs`) grows in its projection into the
/// other frame under the motion: `moved` is it there, `turned` it under the rotation alone,
/// `proj` the projection of `moved`. One pixel of `obs`'s disparity error moves the
/// projection by J = max(g², F·g / d) pixels, with g = Z / Z_moved the point's growth and d
/// its disparity: the disparity by g², the image position by the translation's share of
/// the point's predicted image motion (F, from `turned` to `proj`), which scales with its
/// inverse depth. The gain is the factor by which that projection's residual may exceed a
/// point that J = [`TOLERATED_GAIN`] moves, √((1 + J²) / (1 + J₀²)), at least 1: 1 at
/// KITTI's 1 m steps; about 6 for a point 15 m ahead and 3 m aside after an 8 m step.
/// Only the point's own measurement and the motion enter, never where its match lies, so a
/// wrong match gains nothing.
#[inline]
fn depth_noise_gain(
    g: &RectifiedStereo,
    p: &Vector3<f64>,
    moved: &Vector3<f64>,
    turned: &Vector3<f64>,
    proj: &[f64; 3],
    obs: &StereoObs,
) -> f64 {
    let d = obs.u - obs.ur;
    if !(d > 0.0 && moved.z > 0.0 && turned.z > 0.0) {
        return 1.0;
    }
    let (u, v) = (
        g.fx * turned.x / turned.z + g.cx,
        g.fy * turned.y / turned.z + g.cy,
    );
    let flow = (proj[0] - u).hypot(proj[1] - v);
    let grow = p.z / moved.z;
    let j = (grow * grow).max(flow * grow / d);
    ((1.0 + j * j) / (1.0 + TOLERATED_GAIN * TOLERATED_GAIN))
        .sqrt()
        .max(1.0)
}

/// Per-point QUEST weights from triangulation uncertainty: 1 / (Z_ref⁴ + Z_cur⁴), normalised.
pub(crate) fn uncertainty_weights(corrs: &[Correspondence]) -> Vec<f64> {
    let mut w: Vec<f64> = corrs
        .iter()
        .map(|c| 1.0 / (c.p_ref.z.powi(4) + c.p_cur.z.powi(4)))
        .collect();
    let m = w.iter().cloned().fold(0.0, f64::max);
    if m > 0.0 {
        w.iter_mut().for_each(|v| *v /= m);
    }
    w
}

/// Flags the correspondences whose reprojection error under `m` is below `thr`; the count
/// and the sum of their squared errors.
pub(crate) fn classify(
    g: &RectifiedStereo,
    m: &Isometry3<f64>,
    corrs: &[Correspondence],
    thr: f64,
    inl: &mut [bool],
    gains: Option<&[[f64; 2]]>,
) -> (usize, f64) {
    let mut n = 0;
    let mut sum = 0.0;
    let rm = RigidMatrix::new(m);
    for (i, (c, f)) in corrs.iter().zip(inl.iter_mut()).enumerate() {
        let e = reprojection_error(g, &rm, c, gains.map_or([1.0; 2], |k| k[i]));
        *f = e < thr;
        if *f {
            n += 1;
            sum += e * e;
        }
    }
    (n, sum)
}

/// Robust motion from correspondences (rectified left frame). `prior` (e.g. the previous
/// motion) is scored as an extra hypothesis.
pub fn estimate_motion(
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    params: &MotionParams,
    prior: Option<&Isometry3<f64>>,
) -> Result<MotionEstimate> {
    params.validate()?;
    estimate_motion_valid(g, corrs, params, prior)
}

/// [`estimate_motion`] with `params` already validated (the pipeline validates its
/// parameters once, in `Params::validate`).
pub(crate) fn estimate_motion_valid(
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    params: &MotionParams,
    prior: Option<&Isometry3<f64>>,
) -> Result<MotionEstimate> {
    estimate_motion_gained(g, corrs, params, prior, false)
}

/// [`estimate_motion_valid`] of correspondences tracked from `rough`, a rough motion over a
/// long step: each correspondence's inlier test follows the growth of its points' depth
/// noise under `rough` ([`depth_noise_gains`]). Where the reference's points are carried
/// far, a correct match of a near point lands a few pixels from where the true motion puts
/// it; at ordinary steps the gains change the inliers of a few near points, and the car
/// drive fed every frame drifted 0.195 % with them in every estimate against 0.167 %
/// without (docs/accuracy.md, "Long steps").
pub(crate) fn estimate_motion_from_rough(
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    params: &MotionParams,
    rough: &Isometry3<f64>,
) -> Result<MotionEstimate> {
    estimate_motion_gained(g, corrs, params, Some(rough), true)
}

fn estimate_motion_gained(
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    params: &MotionParams,
    prior: Option<&Isometry3<f64>>,
    gained: bool,
) -> Result<MotionEstimate> {
    let n = corrs.len();
    if n < params.min_inliers.max(3) {
        return Err(Error::Estimation(EstimationFailure::FewCorrespondences {
            found: n,
            need: params.min_inliers.max(3),
        }));
    }
    let solver = QuestSolver;
    let mut inl = vec![false; n];
    // Under the prior, not under each hypothesis: a hypothesis's gains grow with its
    // translation, so a wild one (40 m for a 10 m step) would find every match within its
    // widened thresholds.
    let gains: Option<Vec<[f64; 2]>> = prior.filter(|_| gained).map(|p| {
        let rm = RigidMatrix::new(p);
        corrs.iter().map(|c| depth_noise_gains(g, &rm, c)).collect()
    });
    let gains = gains.as_deref();
    let Some((mut m, mut k)) = ransac_gained(&solver, g, corrs, params, prior, &mut inl, gains)
    else {
        return Err(Error::Estimation(EstimationFailure::NoHypothesis));
    };
    if k < params.min_inliers {
        return Err(Error::Estimation(EstimationFailure::FewInliers {
            inliers: k,
            matches: n,
            need: params.min_inliers,
        }));
    }
    let weights = if params.uncertainty_weighting {
        Some(uncertainty_weights(corrs))
    } else {
        None
    };
    // Refit on inliers, re-classify, refit once more.
    for _ in 0..2 {
        classify(g, &m, corrs, params.inlier_threshold, &mut inl, gains);
        let idx: Vec<usize> = (0..n).filter(|&i| inl[i]).collect();
        if idx.len() < 3 {
            break;
        }
        if let Ok(m2) = solver.solve(corrs, &idx, weights.as_deref()) {
            let mut tmp = vec![false; n];
            let (k2, _) = classify(g, &m2, corrs, params.inlier_threshold, &mut tmp, gains);
            if k2 >= k.saturating_sub(k / 20) {
                m = m2;
            }
        }
    }
    let mut offset = 0.0;
    let mut covariance = None;
    let mut consider_covariance = None;
    let mut excess_covariance = None;
    let mut leave_out = None;
    if params.refine {
        let mut thr = params.inlier_threshold * 2.0;
        for pass in 0..2 {
            if pass == 1 && params.adaptive_threshold {
                thr = adaptive_threshold(g, &m, corrs, &inl, thr, params.min_inliers, gains);
            }
            classify(g, &m, corrs, thr, &mut inl, gains);
            // The first pass only has to bring the residuals down to the noise so that the
            // second one can choose its inliers: three Gauss-Newton steps do (measured on
            // KITTI: same trajectory to 0.001 %, 3 % less time per frame).
            let iterations = if pass == 0 && params.adaptive_threshold {
                params.refine_iterations.min(3)
            } else {
                params.refine_iterations
            };
            m = if params.refine_structure {
                let delta0 = params.estimate_disparity_offset.then_some(offset);
                // The consider term only for the pass whose covariance is kept.
                let last = pass == 1;
                let settings = BaSettings {
                    iterations,
                    huber: params.huber,
                    delta0,
                    with_convergence: false,
                    with_consider: last,
                };
                let ba = two_view_ba(g, corrs, &inl, &m, settings);
                offset = ba.delta;
                covariance = ba.covariance;
                consider_covariance = ba.consider;
                excess_covariance = ba.excess;
                leave_out = ba.leave_out;
                ba.motion
            } else {
                refine_motion(g, corrs, &inl, &m, iterations, params.huber)
            };
        }
    }
    let (k2, sum) = classify(g, &m, corrs, params.inlier_threshold, &mut inl, gains);
    k = k2;
    if k < params.min_inliers {
        return Err(Error::Estimation(
            EstimationFailure::FewInliersAfterRefinement {
                inliers: k,
                matches: n,
                need: params.min_inliers,
            },
        ));
    }
    Ok(MotionEstimate {
        motion: m,
        inliers: inl,
        num_inliers: k,
        rms_error: (sum / k as f64).sqrt(),
        disparity_offset: offset,
        covariance,
        consider_covariance,
        excess_covariance,
        leave_out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::rng::SplitMix64;
    use crate::geometry::pose::{iso_from_rt, rotation_angle_deg, so3_exp};
    use nalgebra::{Matrix3, Vector6};

    fn geom() -> RectifiedStereo {
        RectifiedStereo {
            fx: 700.0,
            fy: 700.0,
            cx: 600.0,
            cy: 185.0,
            baseline: 0.54,
            width: 1226,
            height: 370,
            disparity_offset: 0.0,
            disparity_curvature: 0.0,
        }
    }

    fn synthetic(n: usize, m: &Isometry3<f64>, outliers: usize, noise: f64) -> Vec<Correspondence> {
        synthetic_seeded(n, m, outliers, noise, 3)
    }

    /// `n` random points seen in both pairs, every observation with uniform noise of width
    /// `noise` px, the first `outliers` current observations 25 px off.
    fn synthetic_seeded(
        n: usize,
        m: &Isometry3<f64>,
        outliers: usize,
        noise: f64,
        seed: u64,
    ) -> Vec<Correspondence> {
        let g = geom();
        let mut rng = SplitMix64::new(seed);
        let mut u = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let mut out = Vec::new();
        for i in 0..n {
            let p = Vector3::new((u() - 0.5) * 30.0, (u() - 0.5) * 6.0, 5.0 + u() * 40.0);
            let q = m.transform_point(&p.into()).coords;
            let (Some(a), Some(b)) = (project_stereo(&g, &p), project_stereo(&g, &q)) else {
                continue;
            };
            let mut obs = |x: [f64; 3], extra: f64| StereoObs {
                u: x[0] + noise * (u() - 0.5) + extra,
                v: x[1] + noise * (u() - 0.5),
                ur: x[2] + noise * (u() - 0.5),
            };
            let ro = obs(a, 0.0);
            let co = obs(b, if i < outliers { 25.0 } else { 0.0 });
            let tri = |o: &StereoObs| {
                crate::geometry::triangulate::triangulate(&g, o.u, o.v, o.u - o.ur).unwrap()
            };
            out.push(Correspondence {
                ref_obs: ro,
                cur_obs: co,
                p_ref: tri(&ro),
                p_cur: tri(&co),
            });
        }
        out
    }

    /// The correspondence of the point `p` (reference frame) under the motion `m`, observed
    /// exactly.
    fn exact(g: &RectifiedStereo, p: Vector3<f64>, m: &Isometry3<f64>) -> Correspondence {
        let q = m.transform_point(&p.into()).coords;
        let (a, b) = (
            project_stereo(g, &p).unwrap(),
            project_stereo(g, &q).unwrap(),
        );
        let obs = |o: [f64; 3]| StereoObs {
            u: o[0],
            v: o[1],
            ur: o[2],
        };
        Correspondence {
            ref_obs: obs(a),
            cur_obs: obs(b),
            p_ref: p,
            p_cur: q,
        }
    }

    /// Correspondences of a 1 m step: `far` points 100-300 m away, `near` ones 6-9 m away and
    /// `close` ones 2.5-3 m away, every observation with uniform noise of 0.3 px; the close
    /// ones' current columns moved by `close_shift` px in both images (a wrong match that
    /// keeps its disparity).
    fn far_and_near(
        far: usize,
        near: usize,
        close: usize,
        close_shift: f64,
    ) -> (Vec<Correspondence>, Isometry3<f64>) {
        let g = geom();
        let m = iso_from_rt(
            &so3_exp(&Vector3::new(0.0, 0.01, 0.0)),
            &Vector3::new(0.02, 0.0, -1.0),
        );
        let mut rng = SplitMix64::new(11);
        let mut u = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let mut out = Vec::new();
        while out.len() < far + near + close {
            let k = out.len();
            let z = if k < far {
                100.0 + 200.0 * u()
            } else if k < far + near {
                6.0 + 3.0 * u()
            } else {
                2.5 + 0.5 * u()
            };
            let p = Vector3::new((u() - 0.5) * 0.8 * z, (u() - 0.5) * 0.4 * z, z);
            let q = m.transform_point(&p.into()).coords;
            if project_stereo(&g, &p).is_none() || project_stereo(&g, &q).is_none() {
                continue;
            }
            let mut c = exact(&g, p, &m);
            for o in [&mut c.ref_obs, &mut c.cur_obs] {
                o.u += 0.3 * (u() - 0.5);
                o.v += 0.3 * (u() - 0.5);
                o.ur += 0.3 * (u() - 0.5);
            }
            if k >= far + near {
                c.cur_obs.u += close_shift;
                c.cur_obs.ur += close_shift;
            }
            let tri = |o: &StereoObs| {
                crate::geometry::triangulate::triangulate(&g, o.u, o.v, o.u - o.ur).unwrap()
            };
            (c.p_ref, c.p_cur) = (tri(&c.ref_obs), tri(&c.cur_obs));
            out.push(c);
        }
        (out, m)
    }

    /// The two-view bundle adjustment of every correspondence, started at the truth.
    fn adjusted(corrs: &[Correspondence], m: &Isometry3<f64>) -> ba::TwoViewBa {
        let settings = BaSettings {
            iterations: 20,
            huber: 0.7,
            delta0: None,
            with_convergence: false,
            with_consider: true,
        };
        two_view_ba(&geom(), corrs, &vec![true; corrs.len()], m, settings)
    }

    #[test]
    fn a_step_that_rests_on_three_near_points_says_so() {
        let run = |far, near, close, shift| {
            let (corrs, m) = far_and_near(far, near, close, shift);
            let ba = adjusted(&corrs, &m);
            let c = ba.covariance.expect("a covariance");
            let full = (c.fixed_view::<3, 3>(0, 0).trace() / 3.0).sqrt();
            let err = (ba.motion.inverse() * m).translation.vector.norm();
            (full, ba.leave_out.expect("the leave-out"), err)
        };
        // Three near points among 60 far ones: the full sigma is 1.5 mm, without the three
        // 13 mm (measured 8.7 times).
        let (full, lo, _) = run(60, 3, 0, 0.0);
        assert!(lo.sigma > 5.0 * full && lo.sigma > 0.01, "{full} {lo:?}");
        // Twenty near ones: any three are a small part (measured 1.17 times).
        let (full, lo, _) = run(60, 20, 0, 0.0);
        assert!(lo.sigma < 1.5 * full, "{full} {lo:?}");
        // Three close ones that inform the step most, matched right: the rest agree (shift
        // measured 0.41); matched 2 px wrong, still inliers: the rest put the motion 3.4 mm
        // away (the error is 3.6 mm), 94 in the rest's squared sigmas.
        let (_, lo, _) = run(60, 20, 3, 0.0);
        assert!(lo.shift < 5.0, "{lo:?}");
        let (_, lo, err) = run(60, 20, 3, 2.0);
        assert!(lo.shift > 40.0, "{lo:?}");
        assert!((lo.moved - err).abs() < 0.3 * err, "{lo:?} against {err}");
    }

    #[test]
    fn depth_noise_gains_grow_with_the_step_not_at_ordinary_ones() {
        let g = geom();
        let p = Vector3::new(3.0, 1.0, 15.0);
        let gains = |tz: f64| {
            let m = Isometry3::translation(0.0, 0.0, -tz);
            depth_noise_gains(&g, &RigidMatrix::new(&m), &exact(&g, p, &m))
        };
        // A 1 m step (KITTI's): the threshold as it is, both ways.
        assert_eq!(gains(1.0), [1.0, 1.0]);
        // An 8 m step: the point grows by g = 15 / 7; the translation moves it 169 px, so
        // one pixel of its 25 px reference disparity moves its forward projection by
        // J = 169 g / 25 = 14 px (13.2 px moving the point along its ray by that pixel's
        // 0.6 m), its gain sqrt((1 + J^2) / 5) = 6.4; backward the current point shrinks,
        // gain 1.
        let [f, b] = gains(8.0);
        assert!((5.5..7.5).contains(&f), "{f}");
        assert_eq!(b, 1.0);
        // A wrong match gains nothing from the error it makes: the gain is the point's.
        let m = Isometry3::translation(0.0, 0.0, -8.0);
        let mut c = exact(&g, p, &m);
        c.cur_obs.u += 40.0;
        c.cur_obs.ur += 40.0;
        let [f2, _] = depth_noise_gains(&g, &RigidMatrix::new(&m), &c);
        assert_eq!(f2, f);
    }

    #[test]
    fn recovers_motion_with_outliers() {
        let truth = iso_from_rt(
            &so3_exp(&Vector3::new(0.01, -0.03, 0.005)),
            &Vector3::new(0.1, -0.02, -1.2),
        );
        let corrs = synthetic(300, &truth, 60, 0.2);
        for refine in [false, true] {
            let p = MotionParams {
                refine,
                ..Default::default()
            };
            let est = estimate_motion(&geom(), &corrs, &p, None).unwrap();
            let d = est.motion.inverse() * truth;
            let terr = d.translation.vector.norm();
            let rerr = rotation_angle_deg(&d.rotation.to_rotation_matrix().into_inner());
            assert!(
                est.num_inliers >= 230 && est.num_inliers <= 242,
                "inliers {}",
                est.num_inliers
            );
            // Measured: refine=true ~3 mm / 0.01 deg; pure QUEST a few cm.
            let (tt, rt) = if refine { (0.01, 0.03) } else { (0.08, 0.2) };
            assert!(
                terr < tt && rerr < rt,
                "refine={refine}: {terr} m, {rerr} deg"
            );
        }
    }

    /// Mean normalised error ξᵀ Σ⁻¹ ξ over `draws` noisy scenes of one motion; with `excess`,
    /// of the covariance with the residuals' excess added.
    fn mean_nees(params: &MotionParams, draws: u64, excess: bool) -> f64 {
        let truth = iso_from_rt(
            &so3_exp(&Vector3::new(0.004, -0.02, 0.002)),
            &Vector3::new(0.05, -0.02, -1.2),
        );
        let mut sum = 0.0;
        for seed in 0..draws {
            let corrs = synthetic_seeded(150, &truth, 10, 0.6, 100 + seed);
            let est = estimate_motion(&geom(), &corrs, params, None).unwrap();
            let mut cov = est
                .covariance
                .expect("the bundle adjustment gives a covariance");
            if excess {
                let e = est
                    .excess_covariance
                    .expect("the last pass gives the excess");
                assert!((e - e.transpose()).abs().max() < 1e-12 * e.abs().max().max(1e-300));
                assert!(e.symmetric_eigenvalues().min() > -1e-12 * cov.abs().max());
                cov += e;
            }
            // motion_true = exp(ξ) motion_est  =>  ξ ≈ (translation, rotation vector) of
            // truth · est⁻¹.
            let d = truth * est.motion.inverse();
            let w = d.rotation.scaled_axis();
            let t = d.translation.vector;
            let xi = Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z);
            sum += (xi.transpose() * cov.try_inverse().unwrap() * xi)[0];
        }
        sum / draws as f64
    }

    #[test]
    fn covariance_matches_the_actual_errors() {
        // A consistent covariance gives a mean normalised error of 6 (χ² with 6 degrees of
        // freedom; standard error of a mean of 500: 0.15). Measured with the fixed inlier
        // cut: 5.82 (5.99 over 1000 draws). The adaptive cut drops the largest residuals, so
        // the noise it estimates from the rest is a little low: measured 6.50 (6.70 over 1000;
        // about 5 % optimistic in sigma). A covariance off by 1.3x in sigma lands outside.
        let fixed = MotionParams {
            adaptive_threshold: false,
            ..Default::default()
        };
        let m = mean_nees(&fixed, 500, false);
        assert!((5.4..6.6).contains(&m), "fixed cut: mean NEES {m}");
        let m = mean_nees(&MotionParams::default(), 500, false);
        assert!((6.0..7.4).contains(&m), "adaptive cut: mean NEES {m}");
        // Where every point's error has the same spread the model is nearly right, and the
        // sandwich estimate adds little: measured 5.81 with it (6.50 without; the adaptive
        // cut's slight optimism is what it takes up).
        let m = mean_nees(&MotionParams::default(), 500, true);
        assert!((5.2..6.4).contains(&m), "with the excess: mean NEES {m}");
        // The errors common to all points add a symmetric positive semi-definite term, which
        // grows the forward translation's variance (a disparity offset scales the depths).
        let truth = iso_from_rt(&Matrix3::identity(), &Vector3::new(0.0, 0.0, -1.0));
        let est = estimate_motion(
            &geom(),
            &synthetic(100, &truth, 0, 0.2),
            &MotionParams::default(),
            None,
        )
        .unwrap();
        let c = est.consider_covariance.unwrap();
        assert!((c - c.transpose()).abs().max() < 1e-15);
        assert!(c.symmetric_eigenvalues().min() > -1e-15 && c[(2, 2)] > 0.0);
        // No covariance without the bundle adjustment.
        let quest_only = MotionParams {
            refine: false,
            ..Default::default()
        };
        let est = estimate_motion(&geom(), &synthetic(100, &truth, 0, 0.2), &quest_only, None);
        assert!(est.unwrap().covariance.is_none());
    }

    #[test]
    fn exact_data_gives_exact_motion() {
        let truth = iso_from_rt(
            &so3_exp(&Vector3::new(0.2, 0.1, -0.3)),
            &Vector3::new(0.5, 0.3, -0.8),
        );
        let corrs = synthetic(50, &truth, 0, 0.0);
        let est = estimate_motion(&geom(), &corrs, &MotionParams::default(), None).unwrap();
        let d = est.motion.inverse() * truth;
        assert!(d.translation.vector.norm() < 1e-9);
        assert!(est.rms_error < 1e-6);
    }

    #[test]
    fn the_offsets_gain_moves_the_motion_to_the_offsets_it_is_held_at() {
        // Right columns 0.3 px too far left (`offset_by_0_3_px`): the pair's
        // adjustment with δ and κ free reads the offset, and held back at none its motion
        // must return to the one fitted with none (the plain estimate), and held at the
        // offsets it read stay where it is.
        let (_, corrs) = offset_by_0_3_px();
        let g = geom();
        let p = MotionParams::default();
        let plain = estimate_motion(&g, &corrs, &p, None).unwrap();
        let m = measure_disparity_offset(&g, &corrs, &plain, &p).unwrap();
        assert!((m.delta - 0.3).abs() < 0.02, "offset {}", m.delta);
        let apart = |a: &Isometry3<f64>, b: &Isometry3<f64>| {
            let d = a.inverse() * b;
            d.translation.vector.norm() + d.rotation.angle()
        };
        // The same adjustment with the offsets held at none.
        let none = two_view_ba(
            &g,
            &corrs,
            &plain.inliers,
            &m.motion,
            BaSettings {
                iterations: 20,
                huber: p.huber,
                delta0: None,
                with_convergence: false,
                with_consider: false,
            },
        )
        .motion;
        let moved = apart(&m.motion, &none);
        let at_none = m.motion_at(&nalgebra::Vector2::zeros());
        let at_read = m.motion_at(&nalgebra::Vector2::new(m.delta, m.curvature));
        assert!(apart(&at_read, &m.motion) < 1e-15);
        // Measured: 0.65 % of the move (5.6e-5 of 8.6e-3), the first order's error.
        assert!(
            apart(&at_none, &none) < 0.02 * moved,
            "held at none {:.2e} from the motion adjusted at none, which the offset moved \
             {moved:.2e}",
            apart(&at_none, &none)
        );
    }

    /// A step whose right columns are all observed 0.3 px too far left (u_r,obs = u_r - 0.3):
    /// disparities 0.3 px too large, depths too short, the motion's scale biased. The true
    /// motion and the correspondences.
    fn offset_by_0_3_px() -> (Isometry3<f64>, Vec<Correspondence>) {
        let truth = iso_from_rt(
            &so3_exp(&Vector3::new(0.002, 0.01, 0.0)),
            &Vector3::new(0.05, 0.0, -1.2),
        );
        let mut corrs = synthetic(300, &truth, 0, 0.05);
        let g = geom();
        for c in corrs.iter_mut() {
            c.ref_obs.ur -= 0.3;
            c.cur_obs.ur -= 0.3;
            let tri = |o: &StereoObs| {
                crate::geometry::triangulate::triangulate(&g, o.u, o.v, o.u - o.ur).unwrap()
            };
            (c.p_ref, c.p_cur) = (tri(&c.ref_obs), tri(&c.cur_obs));
        }
        (truth, corrs)
    }

    #[test]
    fn recovers_a_disparity_offset() {
        let (truth, corrs) = offset_by_0_3_px();
        let g = geom();
        let terr = |m: &Isometry3<f64>| (m.inverse() * truth).translation.vector.norm();
        let plain = estimate_motion(&g, &corrs, &MotionParams::default(), None).unwrap();
        let p = MotionParams {
            estimate_disparity_offset: true,
            ..Default::default()
        };
        let with = estimate_motion(&g, &corrs, &p, None).unwrap();
        // Model: predicted u_r = f (X - b) / Z + c_x - δ, so the injected shift is δ = +0.3.
        assert!(
            (with.disparity_offset - 0.3).abs() < 0.02,
            "offset {}",
            with.disparity_offset
        );
        assert!(
            terr(&with.motion) < 0.2 * terr(&plain.motion),
            "{} vs {}",
            terr(&with.motion),
            terr(&plain.motion)
        );
    }

    #[test]
    fn too_few_is_an_error() {
        let corrs = synthetic(5, &Isometry3::identity(), 0, 0.0);
        assert!(estimate_motion(&geom(), &corrs, &MotionParams::default(), None).is_err());
    }
}
