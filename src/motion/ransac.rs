//! RANSAC for a motion from 3-D–3-D correspondences, generic over the minimal solver
//! (`MotionSolver`; QUEST, Shuster & Oh 1981, is the one the pipeline uses), with a
//! deterministic generator so that a seed gives the same result on every machine.

use nalgebra::{Isometry3, Vector3};

use super::{classify, Correspondence, MotionParams};
use crate::base::error::{Error, EstimationFailure, Result};
use crate::base::rng::SplitMix64;
use crate::geometry::pose::iso_from_rt;
use crate::geometry::quest::quest_matrix;
use crate::geometry::RectifiedStereo;

/// A minimal estimator: a motion from a subset of correspondences.
pub trait MotionSolver {
    /// A motion from the correspondences `idx` of `corrs`, weighted by `weights[i]` when
    /// given.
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
            return Err(Error::Estimation(EstimationFailure::ZeroWeights));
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

/// Seeded RANSAC over minimal samples of three correspondences, each solved by `solver` and
/// scored by its reprojection error against `params.inlier_threshold`: the hypothesis with
/// the most inliers (then the smallest squared error), `prior` scored first as one more
/// hypothesis. The sample count adapts to the inlier ratio for `params.ransac_confidence`
/// (at least 20, at most `params.ransac_iterations`). `None` when no sample gave a motion.
pub fn ransac<S: MotionSolver>(
    solver: &S,
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    params: &MotionParams,
    prior: Option<&Isometry3<f64>>,
    inl: &mut [bool],
) -> Option<(Isometry3<f64>, usize)> {
    ransac_gained(solver, g, corrs, params, prior, inl, None)
}

/// [`ransac`] with each correspondence's errors divided by its depth-noise gains
/// (`depth_noise_gains`), when given.
pub(crate) fn ransac_gained<S: MotionSolver>(
    solver: &S,
    g: &RectifiedStereo,
    corrs: &[Correspondence],
    params: &MotionParams,
    prior: Option<&Isometry3<f64>>,
    inl: &mut [bool],
    gains: Option<&[[f64; 2]]>,
) -> Option<(Isometry3<f64>, usize)> {
    let n = corrs.len();
    let mut rng = SplitMix64::new(params.seed);
    let mut best: Option<(Isometry3<f64>, usize, f64)> = None;
    let consider =
        |m: Isometry3<f64>, inl: &mut [bool], best: &mut Option<(Isometry3<f64>, usize, f64)>| {
            let (k, s) = classify(g, &m, corrs, params.inlier_threshold, inl, gains);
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
        consider(*p, inl, &mut best);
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
        let k = consider(m, inl, &mut best);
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
    best.map(|(m, k, _)| (m, k))
}
