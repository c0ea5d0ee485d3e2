//! Sub-pixel refinement of a correspondence by inverse-compositional Lucas-Kanade
//! (Baker & Matthews 2004) with a translational warp and gain/bias normalisation: find p such
//! that B(p + w) ≈ α T(w) + β over the window, starting from an integer-accurate guess. NCC's
//! parabola fit is biased towards integer positions ("pixel locking"); this removes it, which is
//! what makes the depth, and so the motion, accurate.

use crate::base::error::Result;
use crate::base::image::{sample_affine_patch, sample_patch, sample_scaled_patch, ImageView};
use crate::base::range::{check_fields, field, FieldRange, Range};
use documented::DocumentedFields;
use nalgebra::{Matrix2, Matrix6, Vector2, Vector6};
use serde::{Deserialize, Serialize};

/// Refinement settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct LkParams {
    /// Window half-size.
    pub radius: usize,
    /// Gauss-Newton iterations at most per refinement.
    pub max_iterations: usize,
    /// Stop when the update is smaller than this (px). 0.01 px is well below the matching
    /// noise (~0.1 px); 0.001 gave the same KITTI trajectory (drift 0.892 % vs 0.894 %) for 6 %
    /// more instructions per frame.
    pub epsilon: f32,
    /// Reject if the solution moved further than this from the start (px).
    pub max_shift: f32,
}

impl LkParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field("lk.radius", Range::int(1, 20), "px"),
        field(
            "lk.max_iterations",
            Range::int(1, 1000),
            "bounds a refinement's work",
        ),
        field(
            "lk.epsilon",
            Range::closed(0.0, 1.0),
            "px; 0 always runs max_iterations",
        ),
        field("lk.max_shift", Range::above(0.0, 100.0), "px"),
    ];

    /// Checks every field against its range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

impl Default for LkParams {
    fn default() -> Self {
        Self {
            radius: 5,
            max_iterations: 12,
            epsilon: 0.01,
            max_shift: 2.0,
        }
    }
}

/// Reusable template and warped-patch buffers.
#[derive(Debug, Clone, Default)]
pub struct LkRefiner {
    params: LkParams,
    tmpl: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    warped: Vec<f32>,
    raw: Vec<f32>,
    /// Constants of the template: raw mean, Σt², Σt (≈ 0), Σgx, Σgy, Σgx·t, Σgy·t.
    t_mean: f32,
    t_energy: f32,
    t_sum: f32,
    g_sum: (f32, f32),
    gt_sum: (f32, f32),
    /// Σgx², Σgx·gy, Σgy² (the inverse-compositional Hessian).
    hessian: (f32, f32, f32),
    /// The affine refinement's steepest-descent images, one plane a parameter, and its
    /// residual.
    sd: [Vec<f32>; 6],
    resid: Vec<f32>,
}

/// The inner `inner`² template of a `side`² sample block (one-pixel margin) and its central
/// differences, written row by row with slices so the loops vectorise.
fn template_rows(
    raw: &[f32],
    side: usize,
    inner: usize,
    tmpl: &mut Vec<f32>,
    gx: &mut Vec<f32>,
    gy: &mut Vec<f32>,
) {
    let n = inner * inner;
    for v in [&mut *tmpl, &mut *gx, &mut *gy] {
        v.resize(n, 0.0);
    }
    for y in 0..inner {
        let (up, mid, down) = (
            &raw[y * side..(y + 1) * side],
            &raw[(y + 1) * side..(y + 2) * side],
            &raw[(y + 2) * side..(y + 3) * side],
        );
        let o = y * inner..(y + 1) * inner;
        let (t, hx, hy) = (&mut tmpl[o.clone()], &mut gx[o.clone()], &mut gy[o]);
        let (c, l, r, u, d) = (
            &mid[1..=inner],
            &mid[..inner],
            &mid[2..inner + 2],
            &up[1..=inner],
            &down[1..=inner],
        );
        for x in 0..inner {
            t[x] = c[x];
            hx[x] = 0.5 * (r[x] - l[x]);
            hy[x] = 0.5 * (d[x] - u[x]);
        }
    }
}

crate::base::simd::avx2_dispatch! {
    /// Centres `w` on `c` in place and returns Σw, Σw², Σw·t, Σw·gx, Σw·gy.
    fn patch_sums(w: &mut [f32], t: &[f32], gx: &[f32], gy: &[f32], c: f32) -> [f32; 5] => patch_sums_impl
}

#[inline(always)]
fn patch_sums_impl(w: &mut [f32], t: &[f32], gx: &[f32], gy: &[f32], c: f32) -> [f32; 5] {
    w.iter_mut().for_each(|v| *v -= c);
    let w = &*w;
    [
        dot8(w, None),
        dot8(w, Some(w)),
        dot8(w, Some(t)),
        dot8(w, Some(gx)),
        dot8(w, Some(gy)),
    ]
}

/// Σ a·b (Σ a without `b`) in eight independent lanes combined in a fixed order: one simple
/// reduction per call vectorises cleanly, and every build (SSE2 or AVX2) adds in the same
/// order, so results do not depend on the CPU.
#[inline(always)]
fn dot8(a: &[f32], b: Option<&[f32]>) -> f32 {
    const L: usize = 8;
    let mut acc = [0.0f32; L];
    let (ac, a_tail) = a.as_chunks::<L>();
    let mut total = 0.0;
    match b {
        Some(b) => {
            let (bc, b_tail) = b.as_chunks::<L>();
            for (x, y) in ac.iter().zip(bc) {
                for l in 0..L {
                    acc[l] += x[l] * y[l];
                }
            }
            total += a_tail.iter().zip(b_tail).map(|(x, y)| x * y).sum::<f32>();
        }
        None => {
            for x in ac {
                for l in 0..L {
                    acc[l] += x[l];
                }
            }
            total += a_tail.iter().sum::<f32>();
        }
    }
    acc.iter().sum::<f32>() + total
}

/// Result of a refinement: the position in B and the final normalised residual correlation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LkResult {
    /// Refined column in the target image.
    pub x: f32,
    /// Refined row in the target image.
    pub y: f32,
    /// ZNCC between the template and the target patch at the solution.
    pub zncc: f32,
}

impl LkRefiner {
    /// A refiner with its reusable buffers.
    pub fn new(params: LkParams) -> Self {
        Self {
            params,
            ..Default::default()
        }
    }

    /// Samples the template of A around (ax, ay) with a one-pixel margin, zero-mean, and its
    /// central-difference gradients. Returns false if it does not fit or is flat.
    fn load_template(&mut self, a: &ImageView<'_>, ax: f32, ay: f32, scale: f32) -> bool {
        let r = self.params.radius as isize;
        let side = (2 * r + 3) as usize;
        // Template pixel w of B's frame shows A at ax + w / scale (B sees the patch `scale` times
        // larger). A zoom that moves the outermost sample by under 0.001 px is no zoom.
        let ok = if (scale - 1.0).abs() * (r + 1) as f32 <= 1e-3 {
            sample_patch(a, ax, ay, (r + 1) as usize, &mut self.raw)
        } else {
            sample_scaled_patch(a, ax, ay, (r + 1) as usize, 1.0 / scale, &mut self.raw)
        };
        if !ok {
            return false;
        }
        let inner = (2 * r + 1) as usize;
        template_rows(
            &self.raw,
            side,
            inner,
            &mut self.tmpl,
            &mut self.gx,
            &mut self.gy,
        );
        let n = self.tmpl.len() as f32;
        let mean = dot8(&self.tmpl, None) / n;
        self.tmpl.iter_mut().for_each(|t| *t -= mean);
        let (t, gx, gy) = (&self.tmpl, &self.gx, &self.gy);
        let var = dot8(t, Some(t));
        self.t_mean = mean;
        self.t_energy = var;
        self.t_sum = dot8(t, None);
        self.g_sum = (dot8(gx, None), dot8(gy, None));
        self.gt_sum = (dot8(gx, Some(t)), dot8(gy, Some(t)));
        self.hessian = (dot8(gx, Some(gx)), dot8(gx, Some(gy)), dot8(gy, Some(gy)));
        var / n > 1.0
    }

    /// [`LkRefiner::load_template`] for a sane zoom only (the && short-circuits).
    fn load_scaled_template(&mut self, a: &ImageView<'_>, ax: f32, ay: f32, scale: f32) -> bool {
        scale.is_finite() && scale > 0.25 && scale < 4.0 && self.load_template(a, ax, ay, scale)
    }

    /// Samples B around (bx, by) and compares it with the template, gain and offset removed
    /// (the patch scaled to the template's energy, as ZNCC does). Returns the ZNCC and the
    /// gradient-weighted residual (Σ gx·e, Σ gy·e) with e = s·(w - w̄) - t, from one pass of
    /// sums over the raw samples (w centred on the template mean for precision).
    fn compare(&mut self, b: &ImageView<'_>, bx: f32, by: f32) -> Option<(f32, f32, f32)> {
        if !sample_patch(b, bx, by, self.params.radius, &mut self.warped) {
            return None;
        }
        let n = self.warped.len() as f32;
        let [s1, s2, swt, sgx, sgy] = patch_sums(
            &mut self.warped,
            &self.tmpl,
            &self.gx,
            &self.gy,
            self.t_mean,
        );
        let mean = s1 / n;
        let vb = s2 - s1 * mean;
        if vb <= 1e-6 {
            return None;
        }
        let vt = self.t_energy;
        let s = (vt / vb).sqrt();
        let cross = swt - mean * self.t_sum;
        let ex = s * (sgx - mean * self.g_sum.0) - self.gt_sum.0;
        let ey = s * (sgy - mean * self.g_sum.1) - self.gt_sum.1;
        Some((cross / (vb * vt).sqrt(), ex, ey))
    }

    /// Refines the position in B of the point (ax, ay) of A, starting from (bx, by). With
    /// `horizontal_only` the search is 1-D along the row (rectified stereo).
    #[allow(clippy::too_many_arguments)]
    pub fn refine(
        &mut self,
        a: &ImageView<'_>,
        ax: f32,
        ay: f32,
        b: &ImageView<'_>,
        bx: f32,
        by: f32,
        horizontal_only: bool,
    ) -> Option<LkResult> {
        self.refine_scaled(a, ax, ay, 1.0, b, bx, by, horizontal_only)
    }

    /// As [`LkRefiner::refine`] for a patch that appears `scale` times larger in B than in A
    /// (forward motion: scale = Z_A / Z_B). Warping the template by the predicted scale removes
    /// the bias a translation-only fit has on an expanding patch.
    #[allow(clippy::too_many_arguments)]
    pub fn refine_scaled(
        &mut self,
        a: &ImageView<'_>,
        ax: f32,
        ay: f32,
        scale: f32,
        b: &ImageView<'_>,
        bx: f32,
        by: f32,
        horizontal_only: bool,
    ) -> Option<LkResult> {
        if !self.load_scaled_template(a, ax, ay, scale) {
            return None;
        }
        // Hessian of the template (constant: inverse compositional).
        let (hxx, hxy, hyy) = self.hessian;
        let det = hxx * hyy - hxy * hxy;
        if hxx <= 1e-6 || (!horizontal_only && det <= 1e-6 * (hxx + hyy).powi(2)) {
            return None;
        }
        let (x0, y0) = (bx, by);
        let (mut x, mut y) = (bx, by);
        let mut score = 0.0;
        for _ in 0..self.params.max_iterations {
            let (zncc, ex, ey) = self.compare(b, x, y)?;
            score = zncc;
            let (dx, dy) = if horizontal_only {
                (ex / hxx, 0.0)
            } else {
                ((hyy * ex - hxy * ey) / det, (hxx * ey - hxy * ex) / det)
            };
            x -= dx;
            y -= dy;
            if (x - x0).abs() > self.params.max_shift || (y - y0).abs() > self.params.max_shift {
                return None;
            }
            // Converged: the score is the one just computed, less than epsilon away (a ZNCC
            // that close differs in the fourth decimal). Sampling once more for it was one
            // comparison in four (KITTI: 3.3 a refinement without it); the drift moved
            // 0.7807 -> 0.7811 %.
            if dx.abs() < self.params.epsilon && dy.abs() < self.params.epsilon {
                break;
            }
        }
        Some(LkResult { x, y, zncc: score })
    }

    /// As [`LkRefiner::refine_scaled`], with an affine warp: the template (zoomed by `scale`,
    /// the predicted growth) is fitted to B under B(c + M·w) ≈ α T(w) + β, M a free 2×2
    /// matrix started at the identity (inverse compositional, 6 parameters; Baker & Matthews
    /// 2004, section 3.2). A patch of a slanted surface, seen from two places far apart,
    /// deforms by more than a zoom (a ground patch is foreshortened vertically by the square
    /// of its growth): a translation fitted to such a patch is biased, the affine fit is not.
    /// `None` where the refinement fails or the warp leaves [1/2, 2] in area.
    #[allow(clippy::too_many_arguments)]
    pub fn refine_affine(
        &mut self,
        a: &ImageView<'_>,
        ax: f32,
        ay: f32,
        scale: f32,
        b: &ImageView<'_>,
        bx: f32,
        by: f32,
    ) -> Option<LkResult> {
        if !self.load_scaled_template(a, ax, ay, scale) {
            return None;
        }
        let r = self.params.radius;
        let inner = 2 * r + 1;
        let n = self.tmpl.len();
        // Steepest-descent images as six planes (each a row of the Jacobian over the
        // template), so that every sum below is one vectorised dot product.
        for (p, sd) in self.sd.iter_mut().enumerate() {
            sd.resize(n, 0.0);
            let g = if p < 2 || p == 4 { &self.gx } else { &self.gy };
            let rows = sd.chunks_exact_mut(inner).zip(g.chunks_exact(inner));
            for (y, (row, g)) in rows.enumerate() {
                let wy = y as f32 - r as f32;
                match p {
                    0 | 2 => {
                        for (x, (v, &g)) in row.iter_mut().zip(g).enumerate() {
                            *v = g * (x as f32 - r as f32);
                        }
                    }
                    1 | 3 => row.iter_mut().zip(g).for_each(|(v, &g)| *v = g * wy),
                    _ => row.copy_from_slice(g),
                }
            }
        }
        // Gain and offset are removed from the residual, so the steepest-descent images are
        // projected off them as well (off 1 and T, which are orthogonal: T is zero-mean);
        // left in, they couple the warp to the brightness and slow the convergence (a test
        // patch took 27 iterations instead of 3-4).
        let vt = self.t_energy;
        for sd in &mut self.sd {
            let (mean, along_t) = (dot8(sd, None) / n as f32, dot8(sd, Some(&self.tmpl)) / vt);
            for (v, &t) in sd.iter_mut().zip(&self.tmpl) {
                *v -= mean + along_t * t;
            }
        }
        let mut h = Matrix6::<f64>::zeros();
        for p in 0..6 {
            for q in p..6 {
                let v = dot8(&self.sd[p], Some(&self.sd[q])) as f64;
                h[(p, q)] = v;
                h[(q, p)] = v;
            }
        }
        let chol = h.cholesky()?;
        let vt = vt as f64;
        let c0 = Vector2::new(bx as f64, by as f64);
        let (mut c, mut m) = (c0, Matrix2::<f64>::identity());
        let mut score = 0.0;
        let eps = self.params.epsilon as f64;
        for _ in 0..self.params.max_iterations {
            let mf = [m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]].map(|v| v as f32);
            if !sample_affine_patch(b, c.x as f32, c.y as f32, r, mf, &mut self.warped) {
                return None;
            }
            let mean = dot8(&self.warped, None) / n as f32;
            self.warped.iter_mut().for_each(|w| *w -= mean);
            let w = &self.warped;
            let (vb, cross) = (dot8(w, Some(w)) as f64, dot8(w, Some(&self.tmpl)) as f64);
            if vb <= 1e-6 {
                return None;
            }
            score = (cross / (vb * vt).sqrt()) as f32;
            let s = (vt / vb).sqrt() as f32;
            self.resid.clear();
            self.resid
                .extend(w.iter().zip(&self.tmpl).map(|(&w, &t)| s * w - t));
            let g = Vector6::from_fn(|p, _| dot8(&self.sd[p], Some(&self.resid)) as f64);
            let dp = chol.solve(&g);
            let dm = Matrix2::new(1.0 + dp[0], dp[1], dp[2], 1.0 + dp[3]);
            let d = Vector2::new(dp[4], dp[5]);
            // W ← W ∘ W(Δp)⁻¹: w ↦ c + M·(I + D)⁻¹·(w − d).
            m *= dm.try_inverse()?;
            c -= m * d;
            let det = m.determinant();
            if (c - c0).amax() > self.params.max_shift as f64 || !(0.5..2.0).contains(&det) {
                return None;
            }
            let corner = (dp[0].abs() + dp[1].abs()).max(dp[2].abs() + dp[3].abs()) * r as f64;
            if d.amax() < eps && corner < eps {
                break;
            }
        }
        Some(LkResult {
            x: c.x as f32,
            y: c.y as f32,
            zncc: score,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::image::GrayImage;

    /// A smooth texture sampled at a continuous offset, so shifts are exact.
    fn smooth(w: usize, h: usize, ox: f32, oy: f32) -> GrayImage {
        let mut img = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f32 - ox, y as f32 - oy);
                let val = 128.0
                    + 50.0 * (u * 0.31).sin() * (v * 0.23).cos()
                    + 40.0 * ((u + 2.0 * v) * 0.17).sin();
                img.set(x, y, val.round() as u8);
            }
        }
        img
    }

    #[test]
    fn recovers_subpixel_shift() {
        let a = smooth(80, 80, 0.0, 0.0);
        let b = smooth(80, 80, 3.37, -1.62);
        let (av, bv) = (a.view().unwrap(), b.view().unwrap());
        let mut lk = LkRefiner::new(LkParams::default());
        let res = lk.refine(&av, 40.0, 40.0, &bv, 43.0, 38.0, false).unwrap();
        assert!(
            (res.x - 43.37).abs() < 0.03 && (res.y - 38.38).abs() < 0.03,
            "{res:?}"
        );
        assert!(res.zncc > 0.99);
    }

    /// A smooth texture zoomed by `s` about (cx, cy).
    fn zoomed(w: usize, h: usize, s: f32, cx: f32, cy: f32) -> GrayImage {
        warped(w, h, [s, 0.0, 0.0, s], cx, cy)
    }

    #[test]
    fn scaled_template_removes_zoom_bias() {
        // B is A zoomed by 1.25 about (45, 38): the point (40, 40) of A moves to (38.75, 40.5).
        let a = zoomed(90, 90, 1.0, 45.0, 38.0);
        let b = zoomed(90, 90, 1.25, 45.0, 38.0);
        let (av, bv) = (a.view().unwrap(), b.view().unwrap());
        let (tx, ty): (f32, f32) = (45.0 + (40.0 - 45.0) * 1.25, 38.0 + (40.0 - 38.0) * 1.25);
        let mut lk = LkRefiner::new(LkParams::default());
        let scaled = lk
            .refine_scaled(&av, 40.0, 40.0, 1.25, &bv, tx.round(), ty.round(), false)
            .unwrap();
        let err = |r: &LkResult| ((r.x - tx).powi(2) + (r.y - ty).powi(2)).sqrt();
        assert!(err(&scaled) < 0.03, "scaled {scaled:?}");
        // A translation-only fit of the unscaled template is off (or does not converge at all).
        if let Some(plain) = lk.refine(&av, 40.0, 40.0, &bv, tx.round(), ty.round(), false) {
            assert!(
                err(&scaled) < err(&plain),
                "plain {} scaled {}",
                err(&plain),
                err(&scaled)
            );
        }
    }

    /// A smooth texture seen through x' = c + A·(x − c).
    fn warped(w: usize, h: usize, m: [f32; 4], cx: f32, cy: f32) -> GrayImage {
        let det = m[0] * m[3] - m[1] * m[2];
        let inv = [m[3] / det, -m[1] / det, -m[2] / det, m[0] / det];
        let mut img = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                let (u, v) = (
                    cx + inv[0] * dx + inv[1] * dy,
                    cy + inv[2] * dx + inv[3] * dy,
                );
                let val = 128.0
                    + 60.0 * (u * 0.35).sin() * (v * 0.21).cos()
                    + 45.0 * ((u * 0.5 - v) * 0.19).sin();
                img.set(x, y, val.round().clamp(0.0, 255.0) as u8);
            }
        }
        img
    }

    #[test]
    fn affine_fit_removes_foreshortening_bias() {
        // B foreshortens A as a ground patch does when the camera comes closer: 1.1× across,
        // 1.21× down, about (45, 30); the point (40, 40) of A moves to (39.5, 42.1).
        let m = [1.1, 0.0, 0.0, 1.21];
        let a = warped(90, 90, [1.0, 0.0, 0.0, 1.0], 45.0, 30.0);
        let b = warped(90, 90, m, 45.0, 30.0);
        let (av, bv) = (a.view().unwrap(), b.view().unwrap());
        let (tx, ty): (f32, f32) = (45.0 - 5.0 * 1.1, 30.0 + 10.0 * 1.21);
        let mut lk = LkRefiner::new(LkParams::default());
        let err = |r: &LkResult| ((r.x - tx).powi(2) + (r.y - ty).powi(2)).sqrt();
        let affine = lk
            .refine_affine(&av, 40.0, 40.0, 1.1, &bv, tx.round(), ty.round())
            .unwrap();
        assert!(err(&affine) < 0.03, "affine {affine:?}");
        assert!(affine.zncc > 0.99, "{affine:?}");
        let scaled = lk
            .refine_scaled(&av, 40.0, 40.0, 1.1, &bv, tx.round(), ty.round(), false)
            .unwrap();
        assert!(err(&affine) < err(&scaled), "scaled {scaled:?}");
        // An identical patch stays put.
        let same = lk
            .refine_affine(&av, 40.0, 40.0, 1.0, &av, 40.4, 39.7)
            .unwrap();
        assert!(
            (same.x - 40.0).abs() < 0.02 && (same.y - 40.0).abs() < 0.02,
            "{same:?}"
        );
    }

    #[test]
    fn horizontal_only_keeps_row() {
        let a = smooth(80, 80, 0.0, 0.0);
        let b = smooth(80, 80, -5.6, 0.0);
        let (av, bv) = (a.view().unwrap(), b.view().unwrap());
        let mut lk = LkRefiner::new(LkParams::default());
        let res = lk.refine(&av, 40.0, 30.0, &bv, 35.0, 30.0, true).unwrap();
        assert_eq!(res.y, 30.0);
        assert!((res.x - 34.4).abs() < 0.03, "{res:?}");
    }
}
