//! The two-view bundle adjustment: motion and every 3-D point together (the points seeded
//! from both triangulations, weighted by their depth uncertainty) minimise the Huber-weighted
//! stereo reprojection error in both pairs. Each point's 3x3 block is eliminated (Schur
//! complement), so an iteration costs O(N). Optionally with a constant disparity offset δ
//! (u_r = f (X - b) / Z + c_x - δ), a residual calibration error that points at different
//! depths make observable from one frame pair. Gives the motion's covariance too.

use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3, Vector6};

use super::refine::{huber_diagonal, residual, stereo_jacobian};
use super::Correspondence;
use crate::geometry::pose::{iso_from_rt, skew, so3_exp};
use crate::geometry::RectifiedStereo;

/// What [`two_view_ba`] gives.
pub(super) struct TwoViewBa {
    pub(super) motion: Isometry3<f64>,
    pub(super) delta: f64,
    /// The convergence's term κ (px; `u_r` less κ·x_r² more, x_r = (X - b) / Z), when
    /// estimated ([`BaSettings::with_convergence`]), else 0.
    pub(super) kappa: f64,
    /// The covariance of (δ, κ) (px²), the motion and the points marginalised, when both are
    /// estimated.
    pub(super) offsets_covariance: Option<nalgebra::Matrix2<f64>>,
    /// How the motion's left perturbation (v, ω) follows the offsets (δ, κ) when they are held
    /// away from their estimate and the rest adjusted again (the regression of the motion on
    /// them, Σ_mo Σ_oo⁻¹), when both are estimated.
    pub(super) offsets_gain: Option<nalgebra::SMatrix<f64, 6, 2>>,
    /// Covariance of the motion's left perturbation (v, ω), δ and the points marginalised.
    pub(super) covariance: Option<Matrix6<f64>>,
    /// What image errors common to the pair's points add to it ([`consider_covariance`]).
    pub(super) consider: Option<Matrix6<f64>>,
    /// What the residuals show beyond `covariance` + `consider` ([`empirical_excess`]).
    pub(super) excess: Option<Matrix6<f64>>,
    /// The step without the [`LEAVE_OUT`] points that inform its translation most
    /// ([`leave_out_translation_sigma`]): the rest's sigma (infinite when they leave it
    /// undetermined) and how far they move it. With the consider pass only.
    pub(super) leave_out: Option<LeaveOut>,
}

/// Points the leave-out ([`LeaveOut`]) leaves out: a translation that rests on this few
/// points is not measured, however well they fit (a wrong match among them has nothing to
/// disagree with).
pub const LEAVE_OUT: usize = 3;

/// How [`two_view_ba`] runs.
#[derive(Debug, Clone, Copy)]
pub(super) struct BaSettings {
    /// Gauss-Newton iterations at most.
    pub(super) iterations: usize,
    /// Huber threshold (px).
    pub(super) huber: f64,
    /// The disparity offset's start, when it is estimated.
    pub(super) delta0: Option<f64>,
    /// Whether to estimate, with δ, the convergence's term κ (u_r = f x_r + c_x - δ - κ x_r²,
    /// x_r = (X - b) / Z): a right camera turned by ψ about its vertical axis moves its
    /// columns by f ψ (1 + x_r²), which a constant δ alone cannot follow.
    pub(super) with_convergence: bool,
    /// Whether to give the consider covariance and the empirical excess (the pass whose
    /// covariance is kept).
    pub(super) with_consider: bool,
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
    settings: BaSettings,
) -> TwoViewBa {
    let BaSettings {
        iterations,
        huber,
        delta0,
        with_convergence,
        with_consider,
    } = settings;
    type M7 = nalgebra::SMatrix<f64, 7, 7>;
    type M8 = nalgebra::SMatrix<f64, 8, 8>;
    type V8 = nalgebra::SVector<f64, 8>;
    type M83 = nalgebra::SMatrix<f64, 8, 3>;
    // κ only with δ: the unknowns are the motion, then δ, then κ.
    let with_kappa = with_convergence && delta0.is_some();
    let unknowns = 6 + usize::from(delta0.is_some()) + usize::from(with_kappa);
    let mut r: Matrix3<f64> = init.rotation.to_rotation_matrix().into_inner();
    let mut t: Vector3<f64> = init.translation.vector;
    let mut delta = delta0.unwrap_or(0.0);
    let mut kappa = 0.0;
    let idx: Vec<usize> = (0..corrs.len()).filter(|&i| use_it[i]).collect();
    // Points for a determined problem with some redundancy: 3 for the motion alone, 8 with δ,
    // 12 with κ too.
    let min_points = match unknowns {
        8 => 12,
        7 => 8,
        _ => 3,
    };
    if idx.len() < min_points {
        return TwoViewBa {
            motion: *init,
            delta,
            kappa,
            offsets_covariance: None,
            offsets_gain: None,
            covariance: None,
            consider: None,
            excess: None,
            leave_out: None,
        };
    }
    // Reduced information and residual variance of the last linearisation, and the sum of
    // the outer products of the points' reduced gradients there (upper triangle).
    let mut information: Option<(M8, f64, usize)> = None;
    let mut meat = [[0.0f64; 8]; 8];
    // Each used point's share of the motion's reduced information (consider pass only).
    let mut shares: Vec<(Matrix6<f64>, Vector6<f64>)> = Vec::new();
    let mut gradient = Vector6::zeros();
    let mut pts: Vec<Vector3<f64>> = idx
        .iter()
        .map(|&i| {
            let c = &corrs[i];
            let back = r.transpose() * (c.p_cur - t);
            let (wa, wb) = (1.0 / c.p_ref.z.powi(4), 1.0 / c.p_cur.z.powi(4));
            (c.p_ref * wa + back * wb) / (wa + wb)
        })
        .collect();
    // Per point: its motion-point coupling, inverse point block and point gradient, kept for
    // the back-substitution.
    type PointBlock = (M83, Matrix3<f64>, Vector3<f64>);
    let mut blocks: Vec<Option<PointBlock>> = Vec::with_capacity(idx.len());
    for _ in 0..iterations {
        // Upper triangle of the reduced information, mirrored after the sum.
        let mut h = [[0.0f64; 8]; 8];
        let mut b = [0.0f64; 8];
        let (mut ssr, mut used) = (0.0, 0usize);
        blocks.clear();
        meat = [[0.0f64; 8]; 8];
        shares.clear();
        for (k, &i) in idx.iter().enumerate() {
            let c = &corrs[i];
            let x = pts[k];
            let p = r * x + t;
            let (Some(rr), Some(rc)) = (residual(g, &x, &c.ref_obs), residual(g, &p, &c.cur_obs))
            else {
                blocks.push(None);
                continue;
            };
            // The right columns' x_r², by which κ moves them (0 unless κ is estimated).
            let (xr2, xc2) = if with_kappa {
                let xr = (x.x - g.baseline) / x.z;
                let xc = (p.x - g.baseline) / p.z;
                (xr * xr, xc * xc)
            } else {
                (0.0, 0.0)
            };
            let (rr, rc) = if with_kappa {
                (
                    rr - Vector3::new(0.0, 0.0, delta + kappa * xr2),
                    rc - Vector3::new(0.0, 0.0, delta + kappa * xc2),
                )
            } else {
                (
                    rr - Vector3::new(0.0, 0.0, delta),
                    rc - Vector3::new(0.0, 0.0, delta),
                )
            };
            ssr += rr.norm_squared() + rc.norm_squared();
            used += 1;
            let (wr, wc) = (huber_diagonal(&rr, huber), huber_diagonal(&rc, huber));
            let jr = stereo_jacobian(g, &x);
            let jp = stereo_jacobian(g, &p);
            // Current residual by the point (jp R) and by the motion and δ: the rows of
            // [jp, -jp [p]x, d, k] with d = ∂/∂δ = (0, 0, -1), k = ∂/∂κ = (0, 0, -x_c²). The
            // reference residual depends on the motion not at all and on δ and κ through its
            // right column only.
            let jcx = jp * r;
            let jrot = -(jp * skew(&p));
            // This point's share of the reduced gradient b.
            let mut bk = [0.0f64; 8];
            let mut a = [[0.0f64; 8]; 3];
            for (row, ar) in a.iter_mut().enumerate() {
                for col in 0..3 {
                    ar[col] = jp[(row, col)];
                    ar[3 + col] = jrot[(row, col)];
                }
            }
            a[2][6] = -1.0;
            a[2][7] = -xc2;
            for row in 0..8 {
                for col in row..8 {
                    h[row][col] += wc[0] * a[0][row] * a[0][col]
                        + wc[1] * a[1][row] * a[1][col]
                        + wc[2] * a[2][row] * a[2][col];
                }
                bk[row] = a[0][row] * (wc[0] * rc[0])
                    + a[1][row] * (wc[1] * rc[1])
                    + a[2][row] * (wc[2] * rc[2]);
                b[row] += bk[row];
            }
            h[6][6] += wr[2];
            b[6] -= wr[2] * rr[2];
            bk[6] -= wr[2] * rr[2];
            h[6][7] += wr[2] * xr2;
            h[7][7] += wr[2] * xr2 * xr2;
            b[7] -= wr[2] * xr2 * rr[2];
            bk[7] -= wr[2] * xr2 * rr[2];
            // The weighted point Jacobians W J.
            let wjr = Matrix3::from_fn(|row, col| wr[row] * jr[(row, col)]);
            let wjc = Matrix3::from_fn(|row, col| wc[row] * jcx[(row, col)]);
            let hxx = jr.transpose() * wjr + jcx.transpose() * wjc;
            let bx = wjr.transpose() * rr + wjc.transpose() * rc;
            let mut htx = M83::from_fn(|row, col| {
                a[0][row] * wjc[(0, col)] + a[1][row] * wjc[(1, col)] + a[2][row] * wjc[(2, col)]
            });
            for col in 0..3 {
                htx[(6, col)] -= wjr[(2, col)];
                htx[(7, col)] -= xr2 * wjr[(2, col)];
            }
            let Some(hinv) = hxx.try_inverse() else {
                blocks.push(None);
                continue;
            };
            // Schur complement: h -= htx hinv htxᵀ, b -= htx hinv bx.
            let gk: M83 = htx * hinv;
            for row in 0..8 {
                for col in row..8 {
                    h[row][col] -= gk[(row, 0)] * htx[(col, 0)]
                        + gk[(row, 1)] * htx[(col, 1)]
                        + gk[(row, 2)] * htx[(col, 2)];
                }
                let gbx = gk[(row, 0)] * bx[0] + gk[(row, 1)] * bx[1] + gk[(row, 2)] * bx[2];
                b[row] -= gbx;
                bk[row] -= gbx;
            }
            if with_consider {
                for row in 0..8 {
                    for col in row..8 {
                        meat[row][col] += bk[row] * bk[col];
                    }
                }
                let hk = Matrix6::from_fn(|row, col| {
                    wc[0] * a[0][row] * a[0][col]
                        + wc[1] * a[1][row] * a[1][col]
                        + wc[2] * a[2][row] * a[2][col]
                        - (gk[(row, 0)] * htx[(col, 0)]
                            + gk[(row, 1)] * htx[(col, 1)]
                            + gk[(row, 2)] * htx[(col, 2)])
                });
                shares.push((hk, Vector6::from_fn(|row, _| bk[row])));
            }
            blocks.push(Some((htx, hinv, bx)));
        }
        let h = M8::from_fn(|row, col| h[row.min(col)][row.max(col)]);
        let b = V8::from_fn(|row, _| b[row]);
        gradient = b.fixed_rows::<6>(0).into_owned();
        let dof = (3 * used).saturating_sub(unknowns);
        information = Some((h, ssr / dof.max(1) as f64, used));
        // The unknowns' block alone: the rows and columns of what is held are exact zeros.
        let d = match unknowns {
            8 => h.cholesky().map(|c| c.solve(&(-b))),
            7 => solve_leading::<7>(&h, &b),
            _ => solve_leading::<6>(&h, &b),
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
        kappa += d[7];
        // Converged when the step is far below any measurable motion: 1e-7 rad, and 1e-7 of
        // the rig's scale in translation (units are the calibration's).
        let scale = t.norm() + g.baseline;
        if Vector3::new(d[3], d[4], d[5]).norm() < 1e-7
            && Vector3::new(d[0], d[1], d[2]).norm() < 1e-7 * scale
            && d[6].abs() < 1e-6
            && d[7].abs() < 1e-6
        {
            break;
        }
    }
    // The information of the unknowns alone (with δ alone, its 7x7 block, as the solve).
    let information7 =
        information.map(|(h, s2, n)| (h.fixed_view::<7, 7>(0, 0).into_owned(), s2, n));
    let (covariance, offsets_covariance, offsets_gain) = match unknowns {
        8 => {
            let hi = information.and_then(|(h, s2, _)| h.try_inverse().map(|hi| hi * s2));
            let offsets = hi
                .map(|hi| hi.fixed_view::<2, 2>(6, 6).into_owned())
                .filter(|c| c.iter().all(|v| v.is_finite()));
            let gain = hi
                .zip(offsets.and_then(|c| c.try_inverse()))
                .map(|(hi, oi)| hi.fixed_view::<6, 2>(0, 6).into_owned() * oi);
            (
                hi.map(|hi| hi.fixed_view::<6, 6>(0, 0).into_owned()),
                offsets,
                gain.filter(|k| k.iter().all(|v| v.is_finite())),
            )
        }
        7 => (
            information7.and_then(|(h, s2, _)| {
                h.try_inverse()
                    .map(|hi| hi.fixed_view::<6, 6>(0, 0).into_owned() * s2)
            }),
            None,
            None,
        ),
        _ => (
            information7.and_then(|(h, s2, _)| {
                let h6 = h.fixed_view::<6, 6>(0, 0).into_owned();
                h6.try_inverse().map(|hi| hi * s2)
            }),
            None,
            None,
        ),
    };
    let covariance = covariance.filter(|c| c.iter().all(|v| v.is_finite()));
    let ctx = ConsiderCtx {
        g,
        corrs,
        idx: &idx,
        r: &r,
        t: &t,
        pts: &pts,
        delta,
        huber,
    };
    let consider = covariance
        .filter(|_| with_consider && !with_kappa)
        .and_then(|_| consider_covariance(&ctx, delta0.is_some()))
        .filter(|c| c.iter().all(|v| v.is_finite()));
    // The consider and excess terms serve the motion's covariance, with δ at most.
    let excess = match (covariance, information7) {
        (Some(c), Some((h, _, used))) if with_consider && !with_kappa => {
            let meat = M7::from_fn(|row, col| meat[row.min(col)][row.max(col)]);
            empirical_excess(
                &(c + consider.unwrap_or_default()),
                &h,
                &meat,
                used,
                delta0.is_some(),
            )
        }
        _ => None,
    };
    let leave_out = match (covariance, information) {
        (Some(c), Some((_, s2, _))) if with_consider && s2 > 0.0 => Some(
            leave_out_translation_sigma(&(c / s2), &shares, &gradient, s2),
        ),
        _ => None,
    };
    TwoViewBa {
        motion: iso_from_rt(&r, &t),
        delta,
        kappa,
        offsets_covariance,
        offsets_gain,
        covariance,
        consider,
        excess,
        leave_out,
    }
}

/// The translation's sigma (RMS over its axes) with the [`LEAVE_OUT`] points that inform it
/// most left out, and where the rest put the motion: `c` the motion's unscaled covariance
/// (the inverse of the information the `shares` sum to; with δ estimated, its coupling to
/// the points is left out of their shares), `shares` each point's (H_k, b_k) of the
/// last linearisation, `gradient` their sum b, `s2` the residual variance. A point's weight
/// on the translation is the variance it takes off it, tr[(C H_k C)_tt]; the information
/// without the heaviest ones, H - Σ H_k, gives the sigma (infinite when it is no longer
/// positive definite), and one Gauss-Newton step of the rest, -(H - Σ H_k)⁻¹ (b - Σ b_k),
/// against the whole's, -C b, the shift. Where the near points that measure a step are few,
/// among many far ones that fix only the rotation, the sigma is large however small the
/// full covariance is: the leverage of the few (Baarda's reliability, in its simplest form).
fn leave_out_translation_sigma(
    c: &Matrix6<f64>,
    shares: &[(Matrix6<f64>, Vector6<f64>)],
    gradient: &Vector6<f64>,
    s2: f64,
) -> LeaveOut {
    let none = LeaveOut {
        sigma: f64::INFINITY,
        shift: f64::INFINITY,
        moved: f64::INFINITY,
    };
    let Some(h) = c.try_inverse() else {
        return none;
    };
    // The LEAVE_OUT heaviest, by insertion into a short sorted list (no allocation).
    let mut top = [(0.0f64, usize::MAX); LEAVE_OUT];
    for (k, (sk, _)) in shares.iter().enumerate() {
        let w = (c * sk * c).fixed_view::<3, 3>(0, 0).trace();
        if let Some(pos) = top.iter().position(|t| w > t.0) {
            top.copy_within(pos..LEAVE_OUT - 1, pos + 1);
            top[pos] = (w, k);
        }
    }
    let (mut rest, mut g_rest) = (h, *gradient);
    for &(_, k) in &top {
        if let Some((sk, bk)) = shares.get(k) {
            rest -= sk;
            g_rest -= bk;
        }
    }
    let Some(ch) = rest.cholesky() else {
        return none;
    };
    let cov = ch.inverse();
    let v = s2 * cov.fixed_view::<3, 3>(0, 0).trace() / 3.0;
    // Where the rest alone would move the motion, against where all of it does.
    let d = -(ch.solve(&g_rest)) + c * gradient;
    let shift = (d.transpose() * rest * d)[(0, 0)] / s2;
    if !(v.is_finite() && v >= 0.0 && shift.is_finite()) {
        return none;
    }
    LeaveOut {
        sigma: v.sqrt(),
        shift,
        moved: d.fixed_rows::<3>(0).norm(),
    }
}

/// The translation without the [`LEAVE_OUT`] inliers that inform it most (their reduced
/// information and gradient taken off the two-view bundle adjustment's last linearisation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaveOut {
    /// The translation's sigma without the points (RMS over its axes, calibration units).
    pub sigma: f64,
    /// How far the motion of the rest lies from the motion of all, in the rest's sigmas
    /// (squared Mahalanobis distance, 6 degrees of freedom).
    pub shift: f64,
    /// How far the translation of the rest lies from that of all (calibration units).
    pub moved: f64,
}

/// The solution of the leading N x N block of `h d = -b`, the rest of `d` 0; `None` when the
/// block is not positive definite.
fn solve_leading<const N: usize>(
    h: &nalgebra::SMatrix<f64, 8, 8>,
    b: &nalgebra::SVector<f64, 8>,
) -> Option<nalgebra::SVector<f64, 8>> {
    let (hn, bn) = (
        h.fixed_view::<N, N>(0, 0).into_owned(),
        b.fixed_rows::<N>(0).into_owned(),
    );
    hn.cholesky().map(|c| {
        let dn = c.solve(&(-bn));
        nalgebra::SVector::<f64, 8>::from_fn(|i, _| if i < N { dn[i] } else { 0.0 })
    })
}

/// What the residuals show beyond the model's covariance `c` (σ² H⁻¹ plus the consider term).
/// σ² H⁻¹ takes every point's error to be of the same spread, whereas the errors of points far
/// away, on a grazing surface or on a repeated texture are larger and pull along directions of
/// their own (on the renderer's rigs the lateral translation and the yaw, 2-5x their sigmas). The
/// sandwich (Huber-White) estimate H⁻¹ (Σ g_k g_kᵀ) H⁻¹ · n / (n - p), with g_k the point's
/// share of the reduced gradient at the last linearisation, follows the errors as they are.
/// The excess is its positive part over `c`, direction by direction: `c` plus the excess is the
/// larger of the two along every direction (White 1980; MacKinnon & White 1985 for n/(n-p)).
fn empirical_excess(
    c: &Matrix6<f64>,
    h: &nalgebra::SMatrix<f64, 7, 7>,
    meat: &nalgebra::SMatrix<f64, 7, 7>,
    used: usize,
    with_delta: bool,
) -> Option<Matrix6<f64>> {
    let p = if with_delta { 7 } else { 6 };
    if used <= p {
        return None;
    }
    let scale = used as f64 / (used - p) as f64;
    let sandwich = if with_delta {
        let hi = h.try_inverse()?;
        (hi * meat * hi).fixed_view::<6, 6>(0, 0).into_owned()
    } else {
        let hi = h.fixed_view::<6, 6>(0, 0).into_owned().try_inverse()?;
        hi * meat.fixed_view::<6, 6>(0, 0) * hi
    } * scale;
    let d = (sandwich - c).symmetric_eigen();
    let pos = Matrix6::from_diagonal(&d.eigenvalues.map(|v| v.max(0.0)));
    let e = d.eigenvectors * pos * d.eigenvectors.transpose();
    e.iter().all(|v| v.is_finite()).then_some(e)
}

/// What [`consider_covariance`] linearises at: the final motion, points and δ.
struct ConsiderCtx<'a> {
    g: &'a RectifiedStereo,
    corrs: &'a [Correspondence],
    idx: &'a [usize],
    r: &'a Matrix3<f64>,
    t: &'a Vector3<f64>,
    pts: &'a [Vector3<f64>],
    delta: f64,
    huber: f64,
}

/// Spread (px) of a disparity offset common to a frame pair's points (when δ is not
/// estimated), and of a shift of the current image in u and in v common to its points.
/// Measured on the renderer's rigs (examples/nees, docs/accuracy.md): with them the mean
/// NEES of the paper rover, the car and the handheld rig comes to 5-7 (from 14-16).
const CONSIDER_DISPARITY_PX: f64 = 0.05;
const CONSIDER_SHIFT_PX: f64 = 0.05;

/// Image errors common to every point of a frame pair do not average down with the number of
/// points, so σ² H⁻¹ leaves them out: a disparity offset (when δ is not estimated) and a shift
/// of the current image in u and in v. They are "consider" parameters of known spread
/// (Schmidt): with the points eliminated, the motion moves by S b for biases b,
/// S = -H_yy⁻¹ H_yb, so its covariance gains S Σ_b Sᵀ.
fn consider_covariance(c: &ConsiderCtx<'_>, with_delta: bool) -> Option<Matrix6<f64>> {
    use nalgebra::{DMatrix, DVector, SMatrix};
    type M9 = SMatrix<f64, 9, 9>;
    type A = SMatrix<f64, 3, 9>;
    // z = (motion 6, δ, s_u, s_v); the points are eliminated from H_zz.
    let mut hzz = M9::zeros();
    for (k, &i) in c.idx.iter().enumerate() {
        let corr = &c.corrs[i];
        let x = c.pts[k];
        let p = c.r * x + c.t;
        let (Some(rr), Some(rc)) = (
            residual(c.g, &x, &corr.ref_obs),
            residual(c.g, &p, &corr.cur_obs),
        ) else {
            continue;
        };
        let d3 = Vector3::new(0.0, 0.0, c.delta);
        let wr = Matrix3::from_diagonal(&huber_diagonal(&(rr - d3), c.huber));
        let wc = Matrix3::from_diagonal(&huber_diagonal(&(rc - d3), c.huber));
        let jr = stereo_jacobian(c.g, &x);
        let jp = stereo_jacobian(c.g, &p);
        let jcx = jp * c.r;
        let jrot = -(jp * skew(&p));
        let mut ac = A::zeros();
        ac.fixed_view_mut::<3, 3>(0, 0).copy_from(&jp);
        ac.fixed_view_mut::<3, 3>(0, 3).copy_from(&jrot);
        ac[(2, 6)] = -1.0;
        ac[(0, 7)] = 1.0;
        ac[(2, 7)] = 1.0;
        ac[(1, 8)] = 1.0;
        let mut ar = A::zeros();
        ar[(2, 6)] = -1.0;
        let hxx = jr.transpose() * wr * jr + jcx.transpose() * wc * jcx;
        let Some(hxi) = hxx.try_inverse() else {
            continue;
        };
        let hzx = ac.transpose() * wc * jcx + ar.transpose() * wr * jr;
        hzz += ac.transpose() * wc * ac + ar.transpose() * wr * ar - hzx * hxi * hzx.transpose();
    }
    // The state: the motion (and δ when estimated); the rest are biases.
    let ny = if with_delta { 7 } else { 6 };
    let sig = [CONSIDER_DISPARITY_PX, CONSIDER_SHIFT_PX, CONSIDER_SHIFT_PX];
    let bias: Vec<usize> = (ny..9).collect();
    let hyy = DMatrix::from_fn(ny, ny, |r, col| hzz[(r, col)]);
    let hyb = DMatrix::from_fn(ny, bias.len(), |r, col| hzz[(r, bias[col])]);
    let s = hyy.cholesky()?.solve(&hyb);
    let sb = DMatrix::from_diagonal(&DVector::from_iterator(
        bias.len(),
        bias.iter().map(|&b| sig[b - 6] * sig[b - 6]),
    ));
    let cy = &s * sb * s.transpose();
    Some(Matrix6::from_fn(|r, col| cy[(r, col)]))
}
