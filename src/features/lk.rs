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

/// The growth of a patch from A to B from which [`LkRefiner::refine_pyramid`] fits it at full
/// resolution from B's half-resolution image ([`LkRefiner::refine_across_scale`]).
pub const HALF_RES_GROWTH: f32 = 1.5;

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

    /// As [`LkRefiner::refine_scaled`] for a patch that grows by `scale` ≥ 1.5 from A to B,
    /// with `b_half` B's half-resolution image ([`downsample2_into`]): the fit runs first on
    /// `b_half`, the template shrunk to its pixels (step 2 / `scale` in A), so that both
    /// patches hold the same detail: at full resolution B shows detail the template, zoomed
    /// from A's coarser view, does not have, which pulls its ZNCC under the matching
    /// threshold and shrinks the basin (a point 15 m ahead after an 8 m step grows 2×). A
    /// half-resolution pixel is two of B's, so the same `max_shift` reaches twice as far,
    /// as the prediction's error does for near points after a long step. The full-resolution
    /// fit, started from there, gives the position when it stays within a pixel of it (its
    /// score the better of the two); else the half-resolution one does.
    ///
    /// [`downsample2_into`]: crate::features::harris::downsample2_into
    #[allow(clippy::too_many_arguments)]
    pub fn refine_across_scale(
        &mut self,
        a: &ImageView<'_>,
        ax: f32,
        ay: f32,
        scale: f32,
        b: &ImageView<'_>,
        b_half: &ImageView<'_>,
        bx: f32,
        by: f32,
    ) -> Option<LkResult> {
        // Half-resolution pixel (x, y) averages B's pixels 2x..2x+1: its centre is 2x + 0.5.
        let (hx, hy) = ((bx - 0.5) / 2.0, (by - 0.5) / 2.0);
        let c = self.refine_scaled(a, ax, ay, scale / 2.0, b_half, hx, hy, false)?;
        let coarse = LkResult {
            x: 2.0 * c.x + 0.5,
            y: 2.0 * c.y + 0.5,
            zncc: c.zncc,
        };
        match self.refine_scaled(a, ax, ay, scale, b, coarse.x, coarse.y, false) {
            Some(f) if (f.x - coarse.x).abs() <= 1.0 && (f.y - coarse.y).abs() <= 1.0 => {
                Some(LkResult {
                    zncc: f.zncc.max(coarse.zncc),
                    ..f
                })
            }
            _ => Some(coarse),
        }
    }

    /// Coarse-to-fine [`LkRefiner::refine_scaled`] (Bouguet 2000): `a_levels` and `b_levels`
    /// are A and B at full, half and quarter resolution ([`downsample2_into`] applied again
    /// and again). The fit runs from (bx, by) on the coarsest level, each solution starting
    /// the next finer one; `max_shift` holds at each level in its own pixels, so the
    /// full-resolution start may be some 7 `max_shift` off. A coarse level that fails (the
    /// patch, four times larger at quarter resolution, covers another surface too) passes
    /// its start on unchanged. The full-resolution fit is [`LkRefiner::refine_across_scale`]
    /// for a growth of [`HALF_RES_GROWTH`] or more, [`LkRefiner::refine_scaled`] otherwise; its `max_shift`
    /// holds from the start it is given.
    ///
    /// [`downsample2_into`]: crate::features::harris::downsample2_into
    #[allow(clippy::too_many_arguments)]
    pub fn refine_pyramid(
        &mut self,
        a_levels: &[ImageView<'_>; 3],
        ax: f32,
        ay: f32,
        scale: f32,
        b_levels: &[ImageView<'_>; 3],
        bx: f32,
        by: f32,
    ) -> Option<LkResult> {
        // Level l's pixel x covers 2^l pixels of level 0 from 2^l·x: its centre is at
        // 2^l·x + (2^l - 1) / 2.
        let to_level = |x: f32, l: i32| {
            let k = (1 << l) as f32;
            (x - (k - 1.0) / 2.0) / k
        };
        let (mut x, mut y) = (bx, by);
        for l in (1..3).rev() {
            let k = (1 << l) as f32;
            let (la, lb) = (&a_levels[l as usize], &b_levels[l as usize]);
            let (sx, sy) = (to_level(x, l), to_level(y, l));
            let (tx, ty) = (to_level(ax, l), to_level(ay, l));
            if let Some(r) = self.refine_scaled(la, tx, ty, scale, lb, sx, sy, false) {
                (x, y) = (k * r.x + (k - 1.0) / 2.0, k * r.y + (k - 1.0) / 2.0);
            }
        }
        let (a, b) = (&a_levels[0], &b_levels[0]);
        if scale >= HALF_RES_GROWTH {
            self.refine_across_scale(a, ax, ay, scale, b, &b_levels[1], x, y)
        } else {
            self.refine_scaled(a, ax, ay, scale, b, x, y, false)
        }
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

    /// `img` at half and quarter resolution, with it: the levels of `refine_pyramid`.
    fn levels(img: &GrayImage) -> [GrayImage; 3] {
        let (mut h, mut q) = (GrayImage::default(), GrayImage::default());
        crate::features::harris::downsample2_into(&img.view().unwrap(), &mut h);
        crate::features::harris::downsample2_into(&h.view().unwrap(), &mut q);
        [img.clone(), h, q]
    }

    #[test]
    fn pyramid_reaches_past_the_full_resolution_basin() {
        // Started 12 px off: beyond max_shift (5 px) at full resolution, 3 px at quarter.
        // A texture coarse enough to survive two halvings (periods of 60-150 px).
        let coarse = |ox: f32, oy: f32| {
            let mut img = GrayImage::new(160, 160);
            for y in 0..160 {
                for x in 0..160 {
                    let (u, v) = (x as f32 - ox, y as f32 - oy);
                    let val = 128.0
                        + 50.0 * (u * 0.07).sin() * (v * 0.05).cos()
                        + 40.0 * ((u + 2.0 * v) * 0.04).sin();
                    img.set(x, y, val.round() as u8);
                }
            }
            img
        };
        let (a, b) = (coarse(0.0, 0.0), coarse(12.4, -9.3));
        let (al, bl) = (levels(&a), levels(&b));
        let av = [
            al[0].view().unwrap(),
            al[1].view().unwrap(),
            al[2].view().unwrap(),
        ];
        let bv = [
            bl[0].view().unwrap(),
            bl[1].view().unwrap(),
            bl[2].view().unwrap(),
        ];
        let mut lk = LkRefiner::new(LkParams {
            max_shift: 5.0,
            ..LkParams::default()
        });
        // Full resolution alone fails, or settles on another fold of the texture.
        let full = lk.refine(&av[0], 80.0, 80.0, &bv[0], 80.0, 80.0, false);
        assert!(
            full.is_none_or(|f| (f.x - 92.4).abs() + (f.y - 70.7).abs() > 1.0),
            "{full:?}"
        );
        let r = lk
            .refine_pyramid(&av, 80.0, 80.0, 1.0, &bv, 80.0, 80.0)
            .unwrap();
        // Within 0.2 px (measured 0.09, 0.14): over an 11 px window this texture's gradients
        // are shallow, and its 8-bit rounding weighs.
        assert!(
            (r.x - 92.4).abs() < 0.2 && (r.y - 70.7).abs() < 0.2,
            "{r:?}"
        );
        assert!(r.zncc > 0.99, "{r:?}");
    }

    #[test]
    fn a_doubled_patch_is_found_at_half_resolution() {
        // B is A zoomed 2x about (60, 60): A's (52, 56) is at (44, 52) in B.
        let a = zoomed(140, 140, 1.0, 60.0, 60.0);
        let b = zoomed(140, 140, 2.0, 60.0, 60.0);
        let (al, bl) = (levels(&a), levels(&b));
        let (av, bv, bh) = (
            al[0].view().unwrap(),
            bl[0].view().unwrap(),
            bl[1].view().unwrap(),
        );
        let mut lk = LkRefiner::new(LkParams::default());
        let r = lk
            .refine_across_scale(&av, 52.0, 56.0, 2.0, &bv, &bh, 45.0, 53.0)
            .unwrap();
        assert!(
            (r.x - 44.0).abs() < 0.1 && (r.y - 52.0).abs() < 0.1,
            "{r:?}"
        );
        assert!(r.zncc > 0.95, "{r:?}");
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
