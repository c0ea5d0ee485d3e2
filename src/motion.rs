//! Motion from 3-D–3-D correspondences: QUEST on centred point sets inside a seeded RANSAC,
//! refit on the inliers (optionally weighted by triangulation uncertainty), then an optional
//! Gauss-Newton refinement on SE(3) of the stereo reprojection error in both directions
//! (reference points into the current pair and current points into the reference pair), with
//! Huber weights. All of it in the rectified left frame.

use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3, Vector6};

use crate::error::{Error, Result};
use crate::pose::{iso_from_rt, skew, so3_exp};
use crate::quest::quest_matrix;
use crate::rectify::RectifiedStereo;
use crate::triangulate::project_stereo;

/// A stereo observation in a rectified pair: left pixel (u, v) and right column ur.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoObs {
    pub u: f64,
    pub v: f64,
    pub ur: f64,
}

/// One point seen in both the reference and the current stereo pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    pub ref_obs: StereoObs,
    pub cur_obs: StereoObs,
    pub p_ref: Vector3<f64>,
    pub p_cur: Vector3<f64>,
}

/// Motion-estimation parameters.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    serde::Serialize,
    serde::Deserialize,
    documented::DocumentedFields,
)]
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
        }
    }
}

impl MotionParams {
    pub fn validate(&self) -> Result<()> {
        if self.ransac_iterations == 0 {
            return Err(Error::param("motion.ransac_iterations", "must be > 0"));
        }
        if !(self.inlier_threshold > 0.0 && self.inlier_threshold.is_finite()) {
            return Err(Error::param(
                "motion.inlier_threshold",
                format!("must be > 0, got {}", self.inlier_threshold),
            ));
        }
        if self.min_inliers < 3 {
            return Err(Error::param(
                "motion.min_inliers",
                format!("must be >= 3, got {}", self.min_inliers),
            ));
        }
        if !(self.ransac_confidence > 0.0 && self.ransac_confidence < 1.0) {
            return Err(Error::param(
                "motion.ransac_confidence",
                "must be in (0, 1)",
            ));
        }
        if !(self.huber > 0.0) {
            return Err(Error::param("motion.huber", "must be > 0"));
        }
        Ok(())
    }
}

/// Result of motion estimation in the rectified left frame (`T_cur_ref`).
#[derive(Debug, Clone)]
pub struct MotionEstimate {
    pub motion: Isometry3<f64>,
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    /// RMS stereo reprojection error of the inliers (px).
    pub rms_error: f64,
    /// Estimated disparity offset (px) when `estimate_disparity_offset`, else 0.
    pub disparity_offset: f64,
    /// Covariance of the left perturbation ξ = (v, ω) (motion_true = exp(ξ) · motion), from the
    /// bundle adjustment's Gauss-Newton information with the points marginalised and the
    /// residual variance estimated from the inliers; `None` without the structure refinement.
    pub covariance: Option<Matrix6<f64>>,
}

/// A small deterministic generator (SplitMix64) so RANSAC is reproducible from its seed.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// A minimal estimator: a motion from a subset of correspondences.
pub trait MotionSolver {
    fn solve(
        &self,
        corrs: &[Correspondence],
        idx: &[usize],
        weights: Option<&[f64]>,
    ) -> Result<Isometry3<f64>>;
}

/// QUEST on centred 3-D point sets: R from the centred vectors, t = c_cur - R c_ref.
#[derive(Debug, Clone, Copy, Default)]
pub struct QuestSolver;

impl MotionSolver for QuestSolver {
    fn solve(
        &self,
        corrs: &[Correspondence],
        idx: &[usize],
        weights: Option<&[f64]>,
    ) -> Result<Isometry3<f64>> {
        let w = |k: usize| weights.map_or(1.0, |w| w[idx[k]]);
        let total: f64 = (0..idx.len()).map(w).sum();
        if !(total > 0.0) {
            return Err(Error::Estimation("all weights are zero".into()));
        }
        let mut c_ref = Vector3::zeros();
        let mut c_cur = Vector3::zeros();
        for (k, &i) in idx.iter().enumerate() {
            c_ref += w(k) * corrs[i].p_ref;
            c_cur += w(k) * corrs[i].p_cur;
        }
        c_ref /= total;
        c_cur /= total;
        let vr: Vec<Vector3<f64>> = idx.iter().map(|&i| corrs[i].p_ref - c_ref).collect();
        let vc: Vec<Vector3<f64>> = idx.iter().map(|&i| corrs[i].p_cur - c_cur).collect();
        let ws: Vec<f64> = (0..idx.len()).map(w).collect();
        let r = quest_matrix(&vc, &vr, Some(&ws))?;
        Ok(iso_from_rt(&r, &(c_cur - r * c_ref)))
    }
}

/// Symmetric stereo reprojection error (max over both directions and both images), in px.
pub fn reprojection_error(g: &RectifiedStereo, m: &Isometry3<f64>, c: &Correspondence) -> f64 {
    let fwd = m.transform_point(&c.p_ref.into()).coords;
    let bwd = m.inverse_transform_point(&c.p_cur.into()).coords;
    let (Some(a), Some(b)) = (project_stereo(g, &fwd), project_stereo(g, &bwd)) else {
        return f64::INFINITY;
    };
    let ef = ((a[0] - c.cur_obs.u).powi(2) + (a[1] - c.cur_obs.v).powi(2))
        .max((a[2] - c.cur_obs.ur).powi(2));
    let eb = ((b[0] - c.ref_obs.u).powi(2) + (b[1] - c.ref_obs.v).powi(2))
        .max((b[2] - c.ref_obs.ur).powi(2));
    ef.max(eb).sqrt()
}

/// Per-point QUEST weights from triangulation uncertainty: 1 / (Z_ref⁴ + Z_cur⁴), normalised.
pub fn uncertainty_weights(corrs: &[Correspondence]) -> Vec<f64> {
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

fn classify(
    g: &RectifiedStereo,
    m: &Isometry3<f64>,
    corrs: &[Correspondence],
    thr: f64,
    inl: &mut [bool],
) -> (usize, f64) {
    let mut n = 0;
    let mut sum = 0.0;
    for (c, f) in corrs.iter().zip(inl.iter_mut()) {
        let e = reprojection_error(g, m, c);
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
    let n = corrs.len();
    if n < params.min_inliers.max(3) {
        return Err(Error::Estimation(format!(
            "only {n} correspondences (need {})",
            params.min_inliers
        )));
    }
    let solver = QuestSolver;
    let mut rng = SplitMix64::new(params.seed);
    let mut inl = vec![false; n];
    let mut best: Option<(Isometry3<f64>, usize, f64)> = None;
    let consider =
        |m: Isometry3<f64>, inl: &mut [bool], best: &mut Option<(Isometry3<f64>, usize, f64)>| {
            let (k, s) = classify(g, &m, corrs, params.inlier_threshold, inl);
            let better = match best {
                None => true,
                Some((_, bk, bs)) => k > *bk || (k == *bk && s < *bs),
            };
            if better {
                *best = Some((m, k, s));
            }
            k
        };
    if let Some(p) = prior {
        consider(*p, &mut inl, &mut best);
    }
    let mut needed = params.ransac_iterations;
    let mut it = 0;
    while it < needed.min(params.ransac_iterations) {
        it += 1;
        let i0 = rng.below(n);
        let mut i1 = rng.below(n);
        let mut i2 = rng.below(n);
        if i1 == i0 {
            i1 = (i1 + 1) % n;
        }
        while i2 == i0 || i2 == i1 {
            i2 = (i2 + 1) % n;
        }
        let (a, b, c) = (corrs[i0].p_ref, corrs[i1].p_ref, corrs[i2].p_ref);
        let area = (b - a).cross(&(c - a)).norm();
        let scale = (b - a).norm().max((c - a).norm()).max(1e-12);
        if area < 1e-3 * scale * scale {
            continue; // nearly collinear sample
        }
        let Ok(m) = solver.solve(corrs, &[i0, i1, i2], None) else {
            continue;
        };
        let k = consider(m, &mut inl, &mut best);
        if k >= 3 {
            let w = k as f64 / n as f64;
            let denom = (1.0 - w.powi(3)).max(1e-12).ln();
            if denom < 0.0 {
                let est = ((1.0 - params.ransac_confidence).ln() / denom).ceil();
                if est.is_finite() && est >= 0.0 {
                    needed = needed.min((est as usize).max(20));
                }
            }
        }
    }
    let Some((mut m, mut k, _)) = best else {
        return Err(Error::Estimation(
            "RANSAC found no valid hypothesis (degenerate point set)".into(),
        ));
    };
    if k < params.min_inliers {
        return Err(Error::Estimation(format!(
            "only {k} inliers of {n} (need {})",
            params.min_inliers
        )));
    }
    let weights = if params.uncertainty_weighting {
        Some(uncertainty_weights(corrs))
    } else {
        None
    };
    // Refit on inliers, re-classify, refit once more.
    for _ in 0..2 {
        classify(g, &m, corrs, params.inlier_threshold, &mut inl);
        let idx: Vec<usize> = (0..n).filter(|&i| inl[i]).collect();
        if idx.len() < 3 {
            break;
        }
        if let Ok(m2) = solver.solve(corrs, &idx, weights.as_deref()) {
            let mut tmp = vec![false; n];
            let (k2, _) = classify(g, &m2, corrs, params.inlier_threshold, &mut tmp);
            if k2 >= k.saturating_sub(k / 20) {
                m = m2;
            }
        }
    }
    let mut offset = 0.0;
    let mut covariance = None;
    if params.refine {
        let mut thr = params.inlier_threshold * 2.0;
        for pass in 0..2 {
            if pass == 1 && params.adaptive_threshold {
                thr = adaptive_threshold(g, &m, corrs, &inl, thr, params.min_inliers);
            }
            classify(g, &m, corrs, thr, &mut inl);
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
                let ba = two_view_ba(g, corrs, &inl, &m, iterations, params.huber, delta0);
                offset = ba.delta;
                covariance = ba.covariance;
                ba.motion
            } else {
                refine_motion(g, corrs, &inl, &m, iterations, params.huber)
            };
        }
    }
    let (k2, sum) = classify(g, &m, corrs, params.inlier_threshold, &mut inl);
    k = k2;
    if k < params.min_inliers {
        return Err(Error::Estimation(format!(
            "only {k} inliers of {n} after refinement"
        )));
    }
    Ok(MotionEstimate {
        motion: m,
        inliers: inl,
        num_inliers: k,
        rms_error: (sum / k as f64).sqrt(),
        disparity_offset: offset,
        covariance,
    })
}

/// Three times the median reprojection error of the flagged correspondences under `m`, at most
/// `cap`; `cap` when that would keep fewer than `min_inliers` or half of them.
fn adaptive_threshold(
    g: &RectifiedStereo,
    m: &Isometry3<f64>,
    corrs: &[Correspondence],
    inl: &[bool],
    cap: f64,
    min_inliers: usize,
) -> f64 {
    let mut e: Vec<f64> = corrs
        .iter()
        .zip(inl)
        .filter(|(_, &f)| f)
        .map(|(c, _)| reprojection_error(g, m, c))
        .collect();
    if e.len() < min_inliers.max(3) {
        return cap;
    }
    let mid = e.len() / 2;
    let (_, &mut med, _) = e.select_nth_unstable_by(mid, f64::total_cmp);
    let thr = (3.0 * med).min(cap);
    let kept = e.iter().filter(|&&v| v < thr).count();
    if kept < min_inliers || 2 * kept < e.len() {
        cap
    } else {
        thr
    }
}

/// d(exp(ξ) P)/dξ at ξ = 0 for ξ = (v, ω): [I, -[P]x].
#[inline]
fn d_point_d_xi(p: &Vector3<f64>) -> nalgebra::Matrix3x6<f64> {
    let mut d = nalgebra::Matrix3x6::<f64>::zeros();
    d.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    d.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(p)));
    d
}

/// Gauss-Newton on SE(3) (left perturbation T ← exp(ξ) T, ξ = (v, ω)) of the stereo reprojection
/// error in both directions, Huber-weighted, over the flagged correspondences.
pub fn refine_motion(
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    use_it: &[bool],
    init: &Isometry3<f64>,
    iterations: usize,
    huber: f64,
) -> Isometry3<f64> {
    let mut r: Matrix3<f64> = init.rotation.to_rotation_matrix().into_inner();
    let mut t: Vector3<f64> = init.translation.vector;
    for _ in 0..iterations {
        let mut h = Matrix6::<f64>::zeros();
        let mut grad = Vector6::<f64>::zeros();
        let mut count = 0;
        for (c, &u) in corrs.iter().zip(use_it) {
            if !u {
                continue;
            }
            // Forward: P = R X_ref + t, dP/dξ = [I, -[P]x].
            let p = r * c.p_ref + t;
            // Backward: Q = Rᵀ (X_cur - t), dQ/dξ = Rᵀ [-I, [X_cur]x].
            let q = r.transpose() * (c.p_cur - t);
            if p.z <= 1e-9 || q.z <= 1e-9 {
                continue;
            }
            count += 1;
            let dp = d_point_d_xi(&p);
            let mut dq = nalgebra::Matrix3x6::<f64>::zeros();
            dq.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-r.transpose()));
            dq.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&(r.transpose() * skew(&c.p_cur)));
            for (pt, d, obs) in [(p, dp, c.cur_obs), (q, dq, c.ref_obs)] {
                let Some(res) = residual(g, &pt, &obs) else {
                    continue;
                };
                let j = stereo_jacobian(g, &pt) * d;
                let w = huber_weights(&res, huber);
                h += j.transpose() * w * j;
                grad += j.transpose() * w * res;
            }
        }
        if count < 3 {
            break;
        }
        let Some(delta) = h.cholesky().map(|c| c.solve(&(-grad))) else {
            break;
        };
        if delta.iter().any(|v| !v.is_finite()) {
            break;
        }
        let dr = so3_exp(&Vector3::new(delta[3], delta[4], delta[5]));
        let dt = Vector3::new(delta[0], delta[1], delta[2]);
        r = dr * r;
        t = dr * t + dt;
        if delta.norm() < 1e-10 {
            break;
        }
    }
    // Re-orthonormalise through the quaternion.
    iso_from_rt(&r, &t)
}

/// Jacobian of the rectified stereo projection (u, v, u_r) with respect to the point.
#[inline]
fn stereo_jacobian(g: &RectifiedStereo, p: &Vector3<f64>) -> Matrix3<f64> {
    let iz = 1.0 / p.z;
    Matrix3::new(
        g.fx * iz,
        0.0,
        -g.fx * p.x * iz * iz,
        0.0,
        g.fy * iz,
        -g.fy * p.y * iz * iz,
        g.fx * iz,
        0.0,
        -g.fx * (p.x - g.baseline) * iz * iz,
    )
}

#[inline]
fn residual(g: &RectifiedStereo, p: &Vector3<f64>, o: &StereoObs) -> Option<Vector3<f64>> {
    let pr = project_stereo(g, p)?;
    Some(Vector3::new(pr[0] - o.u, pr[1] - o.v, pr[2] - o.ur))
}

#[inline]
fn huber_weights(r: &Vector3<f64>, k: f64) -> Matrix3<f64> {
    Matrix3::from_diagonal(&r.map(|e| if e.abs() <= k { 1.0 } else { k / e.abs() }))
}

/// Two-view bundle adjustment: motion ξ (left perturbation) and every flagged point X_i (in the
/// reference frame) minimise the Huber-weighted stereo reprojection error in both pairs. Each
/// point's 3x3 block is eliminated (Schur complement), so an iteration costs O(N).
pub fn refine_two_view(
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    use_it: &[bool],
    init: &Isometry3<f64>,
    iterations: usize,
    huber: f64,
) -> Isometry3<f64> {
    two_view_ba(g, corrs, use_it, init, iterations, huber, None).motion
}

/// As [`refine_two_view`] with one more unknown: a constant offset δ of every right-image
/// column (predicted u_r = f (X - b) / Z + c_x - δ), i.e. a disparity bias from residual
/// calibration error. Points at different depths disagree on the motion unless δ is right,
/// which makes it observable from one frame pair. Returns the motion and δ (px).
pub fn refine_two_view_offset(
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    use_it: &[bool],
    init: &Isometry3<f64>,
    iterations: usize,
    huber: f64,
    delta0: f64,
) -> (Isometry3<f64>, f64) {
    let ba = two_view_ba(g, corrs, use_it, init, iterations, huber, Some(delta0));
    (ba.motion, ba.delta)
}

/// What [`two_view_ba`] gives.
struct TwoViewBa {
    motion: Isometry3<f64>,
    delta: f64,
    /// Covariance of the motion's left perturbation (v, ω), δ and the points marginalised.
    covariance: Option<Matrix6<f64>>,
}

/// The two-view bundle adjustment behind both: `delta0 = None` keeps δ = 0 and solves only the
/// motion block (the δ row and column are then exact zeros, so this is the plain 6-DoF solve).
/// The covariance is σ² H⁻¹ of the last linearisation, H the reduced (Schur) information of the
/// motion (and δ), σ² the residual sum of squares over its degrees of freedom, 3N - 6 (- 1).
fn two_view_ba(
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    use_it: &[bool],
    init: &Isometry3<f64>,
    iterations: usize,
    huber: f64,
    delta0: Option<f64>,
) -> TwoViewBa {
    type M7 = nalgebra::SMatrix<f64, 7, 7>;
    type V7 = nalgebra::SVector<f64, 7>;
    type M73 = nalgebra::SMatrix<f64, 7, 3>;
    let mut r: Matrix3<f64> = init.rotation.to_rotation_matrix().into_inner();
    let mut t: Vector3<f64> = init.translation.vector;
    let mut delta = delta0.unwrap_or(0.0);
    let idx: Vec<usize> = (0..corrs.len()).filter(|&i| use_it[i]).collect();
    if idx.len() < if delta0.is_some() { 8 } else { 3 } {
        return TwoViewBa {
            motion: *init,
            delta,
            covariance: None,
        };
    }
    // Reduced information and residual variance of the last linearisation.
    let mut information: Option<(M7, f64)> = None;
    let mut pts: Vec<Vector3<f64>> = idx
        .iter()
        .map(|&i| {
            let c = &corrs[i];
            let back = r.transpose() * (c.p_cur - t);
            let (wa, wb) = (1.0 / c.p_ref.z.powi(4), 1.0 / c.p_cur.z.powi(4));
            (c.p_ref * wa + back * wb) / (wa + wb)
        })
        .collect();
    let jd = Vector3::new(0.0, 0.0, -1.0);
    // Per point: its motion-point coupling, inverse point block and point gradient, kept for
    // the back-substitution.
    type PointBlock = (M73, Matrix3<f64>, Vector3<f64>);
    let mut blocks: Vec<Option<PointBlock>> = Vec::with_capacity(idx.len());
    for _ in 0..iterations {
        let mut h = M7::zeros();
        let mut b = V7::zeros();
        let (mut ssr, mut used) = (0.0, 0usize);
        blocks.clear();
        for (k, &i) in idx.iter().enumerate() {
            let c = &corrs[i];
            let x = pts[k];
            let p = r * x + t;
            let (Some(rr), Some(rc)) = (residual(g, &x, &c.ref_obs), residual(g, &p, &c.cur_obs))
            else {
                blocks.push(None);
                continue;
            };
            let (rr, rc) = (
                rr - Vector3::new(0.0, 0.0, delta),
                rc - Vector3::new(0.0, 0.0, delta),
            );
            let jr = stereo_jacobian(g, &x);
            let jp = stereo_jacobian(g, &p);
            let jcx = jp * r;
            let mut jct = nalgebra::SMatrix::<f64, 3, 7>::zeros();
            jct.fixed_view_mut::<3, 6>(0, 0)
                .copy_from(&(jp * d_point_d_xi(&p)));
            jct.set_column(6, &jd);
            let mut jrt = nalgebra::SMatrix::<f64, 3, 7>::zeros();
            jrt.set_column(6, &jd);
            let (wr, wc) = (huber_weights(&rr, huber), huber_weights(&rc, huber));
            ssr += rr.norm_squared() + rc.norm_squared();
            used += 1;
            let hxx = jr.transpose() * wr * jr + jcx.transpose() * wc * jcx;
            let htx: M73 = jct.transpose() * wc * jcx + jrt.transpose() * wr * jr;
            let bx = jr.transpose() * wr * rr + jcx.transpose() * wc * rc;
            h += jct.transpose() * wc * jct + jrt.transpose() * wr * jrt;
            b += jct.transpose() * wc * rc + jrt.transpose() * wr * rr;
            let Some(hinv) = hxx.try_inverse() else {
                blocks.push(None);
                continue;
            };
            h -= htx * hinv * htx.transpose();
            b -= htx * hinv * bx;
            blocks.push(Some((htx, hinv, bx)));
        }
        let unknowns = if delta0.is_some() { 7 } else { 6 };
        let dof = (3 * used).saturating_sub(unknowns);
        information = Some((h, ssr / dof.max(1) as f64));
        let d = if delta0.is_some() {
            h.cholesky().map(|c| c.solve(&(-b)))
        } else {
            let (h6, b6) = (
                h.fixed_view::<6, 6>(0, 0).into_owned(),
                b.fixed_rows::<6>(0).into_owned(),
            );
            h6.cholesky().map(|c| {
                let d6 = c.solve(&(-b6));
                V7::from_fn(|i, _| if i < 6 { d6[i] } else { 0.0 })
            })
        };
        let Some(d) = d else { break };
        if d.iter().any(|v| !v.is_finite()) {
            break;
        }
        for (k, blk) in blocks.iter().enumerate() {
            if let Some((htx, hinv, bx)) = blk {
                let dx = -(hinv * (bx + htx.transpose() * d));
                if dx.iter().all(|v| v.is_finite()) {
                    pts[k] += dx;
                }
            }
        }
        let dr = so3_exp(&Vector3::new(d[3], d[4], d[5]));
        r = dr * r;
        t = dr * t + Vector3::new(d[0], d[1], d[2]);
        delta += d[6];
        // Converged when the step is far below any measurable motion: 1e-7 rad, and 1e-7 of
        // the rig's scale in translation (units are the calibration's).
        let scale = t.norm() + g.baseline;
        if Vector3::new(d[3], d[4], d[5]).norm() < 1e-7
            && Vector3::new(d[0], d[1], d[2]).norm() < 1e-7 * scale
            && d[6].abs() < 1e-6
        {
            break;
        }
    }
    let covariance = information
        .and_then(|(h, sigma2)| {
            if delta0.is_some() {
                h.try_inverse()
                    .map(|hi| hi.fixed_view::<6, 6>(0, 0).into_owned() * sigma2)
            } else {
                let h6 = h.fixed_view::<6, 6>(0, 0).into_owned();
                h6.try_inverse().map(|hi| hi * sigma2)
            }
        })
        .filter(|c| c.iter().all(|v| v.is_finite()));
    TwoViewBa {
        motion: iso_from_rt(&r, &t),
        delta,
        covariance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::rotation_angle_deg;

    fn geom() -> RectifiedStereo {
        RectifiedStereo {
            fx: 700.0,
            fy: 700.0,
            cx: 600.0,
            cy: 185.0,
            baseline: 0.54,
            width: 1226,
            height: 370,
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
            let tri =
                |o: &StereoObs| crate::triangulate::triangulate(&g, o.u, o.v, o.u - o.ur).unwrap();
            out.push(Correspondence {
                ref_obs: ro,
                cur_obs: co,
                p_ref: tri(&ro),
                p_cur: tri(&co),
            });
        }
        out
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

    /// Mean normalised error ξᵀ Σ⁻¹ ξ over `draws` noisy scenes of one motion.
    fn mean_nees(params: &MotionParams, draws: u64) -> f64 {
        let truth = iso_from_rt(
            &so3_exp(&Vector3::new(0.004, -0.02, 0.002)),
            &Vector3::new(0.05, -0.02, -1.2),
        );
        let mut sum = 0.0;
        for seed in 0..draws {
            let corrs = synthetic_seeded(150, &truth, 10, 0.6, 100 + seed);
            let est = estimate_motion(&geom(), &corrs, params, None).unwrap();
            let cov = est
                .covariance
                .expect("the bundle adjustment gives a covariance");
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
        let m = mean_nees(&fixed, 500);
        assert!((5.4..6.6).contains(&m), "fixed cut: mean NEES {m}");
        let m = mean_nees(&MotionParams::default(), 500);
        assert!((6.0..7.4).contains(&m), "adaptive cut: mean NEES {m}");
        // No covariance without the bundle adjustment.
        let truth = iso_from_rt(&Matrix3::identity(), &Vector3::new(0.0, 0.0, -1.0));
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
    fn recovers_a_disparity_offset() {
        // Every right column observed 0.3 px too far left (u_r,obs = u_r - 0.3): disparities
        // 0.3 px too large, depths too short, the motion's scale biased.
        let truth = iso_from_rt(
            &so3_exp(&Vector3::new(0.002, 0.01, 0.0)),
            &Vector3::new(0.05, 0.0, -1.2),
        );
        let mut corrs = synthetic(300, &truth, 0, 0.05);
        let g = geom();
        for c in corrs.iter_mut() {
            c.ref_obs.ur -= 0.3;
            c.cur_obs.ur -= 0.3;
            c.p_ref = crate::triangulate::triangulate(
                &g,
                c.ref_obs.u,
                c.ref_obs.v,
                c.ref_obs.u - c.ref_obs.ur,
            )
            .unwrap();
            c.p_cur = crate::triangulate::triangulate(
                &g,
                c.cur_obs.u,
                c.cur_obs.v,
                c.cur_obs.u - c.cur_obs.ur,
            )
            .unwrap();
        }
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
