//! Gauss-Newton refinement of a motion on SE(3) (left perturbation T <- exp(ξ) T) of the
//! stereo reprojection error in both directions, Huber-weighted, with the triangulated points
//! held fixed; and the adaptive inlier cut of the second refinement pass.

use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3, Vector6};

use super::{reprojection_error, Correspondence, RigidMatrix, StereoObs};
use crate::geometry::pose::{iso_from_rt, skew, so3_exp};
use crate::geometry::triangulate::project_stereo;
use crate::geometry::RectifiedStereo;

/// Three times the median reprojection error (divided by `gains`, when given) of the flagged
/// correspondences under `m`, at most
/// `cap`; `cap` when that would keep fewer than `min_inliers` or half of them.
pub(super) fn adaptive_threshold(
    g: &RectifiedStereo,
    m: &Isometry3<f64>,
    corrs: &[Correspondence],
    inl: &[bool],
    cap: f64,
    min_inliers: usize,
    gains: Option<&[[f64; 2]]>,
) -> f64 {
    let rm = RigidMatrix::new(m);
    let mut e: Vec<f64> = corrs
        .iter()
        .zip(inl)
        .enumerate()
        .filter(|(_, (_, &f))| f)
        .map(|(i, (c, _))| reprojection_error(g, &rm, c, gains.map_or([1.0; 2], |k| k[i])))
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
pub(super) fn d_point_d_xi(p: &Vector3<f64>) -> nalgebra::Matrix3x6<f64> {
    let mut d = nalgebra::Matrix3x6::<f64>::zeros();
    d.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    d.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(p)));
    d
}

/// Gauss-Newton on SE(3) (left perturbation T ← exp(ξ) T, ξ = (v, ω)) of the stereo reprojection
/// error in both directions, Huber-weighted, over the flagged correspondences.
pub(super) fn refine_motion(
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
pub(super) fn stereo_jacobian(g: &RectifiedStereo, p: &Vector3<f64>) -> Matrix3<f64> {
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
pub(super) fn residual(
    g: &RectifiedStereo,
    p: &Vector3<f64>,
    o: &StereoObs,
) -> Option<Vector3<f64>> {
    let pr = project_stereo(g, p)?;
    Some(Vector3::new(pr[0] - o.u, pr[1] - o.v, pr[2] - o.ur))
}

/// Huber weight of each residual component (the diagonal of [`huber_weights`]).
#[inline]
pub(super) fn huber_diagonal(r: &Vector3<f64>, k: f64) -> Vector3<f64> {
    r.map(|e| if e.abs() <= k { 1.0 } else { k / e.abs() })
}

#[inline]
pub(super) fn huber_weights(r: &Vector3<f64>, k: f64) -> Matrix3<f64> {
    Matrix3::from_diagonal(&huber_diagonal(r, k))
}
