//! The two-view bundle adjustment: motion and every 3-D point together (the points seeded
//! from both triangulations, weighted by their depth uncertainty) minimise the Huber-weighted
//! stereo reprojection error in both pairs. Each point's 3x3 block is eliminated (Schur
//! complement), so an iteration costs O(N). Optionally with a constant disparity offset δ
//! (u_r = f (X - b) / Z + c_x - δ), a residual calibration error that points at different
//! depths make observable from one frame pair. Gives the motion's covariance too.

use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3};

use super::refine::{d_point_d_xi, huber_weights, residual, stereo_jacobian};
use super::Correspondence;
use crate::pose::{iso_from_rt, so3_exp};
use crate::rectify::RectifiedStereo;

/// What [`two_view_ba`] gives.
pub(super) struct TwoViewBa {
    pub(super) motion: Isometry3<f64>,
    pub(super) delta: f64,
    /// Covariance of the motion's left perturbation (v, ω), δ and the points marginalised.
    pub(super) covariance: Option<Matrix6<f64>>,
}

/// The two-view bundle adjustment: `delta0 = None` keeps δ = 0 and solves only the
/// motion block (the δ row and column are then exact zeros, so this is the plain 6-DoF solve).
/// The covariance is σ² H⁻¹ of the last linearisation, H the reduced (Schur) information of the
/// motion (and δ), σ² the residual sum of squares over its degrees of freedom, 3N - 6 (- 1).
pub(super) fn two_view_ba(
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
