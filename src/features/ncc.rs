//! Zero-mean normalised cross-correlation (ZNCC) and stereo matching along rectified rows.
//!
//! ZNCC(a, b) = Σ (a-ā)(b-b̄) / sqrt(Σ (a-ā)² Σ (b-b̄)²) is 1 for b = αa + β with α > 0. The row
//! search slides a left patch over the right row for every disparity in range. It reads only the
//! band of 2r+1 rows the candidates cover, converted to f32 once: window means and norms come
//! from the band's column sums (exact integers, so no image-sized summed-area table is built per
//! pair), the cross term is accumulated one patch column at a time as a contiguous multiply-add
//! over all candidate positions, which the compiler vectorises. The best disparity must beat a score threshold and the runner-up (outside ±1 px)
//! by a margin, survive a right-to-left consistency check, and is refined to sub-pixel by a
//! parabola through the three scores around the peak, then optionally by Lucas-Kanade (see
//! [`crate::features::lk`]).

use crate::base::error::{Error, Result};
use crate::base::image::{GrayImage, ImageView};
use crate::base::range::{check_fields, field, FieldRange, Range};
use crate::base::simd::max_or;
use documented::DocumentedFields;
use serde::{Deserialize, Serialize};

/// Zero-mean normalised cross-correlation of two equally long sample vectors; 0 if either is flat.
pub fn zncc(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "zncc of unequal lengths");
    let n = a.len() as f64;
    if a.is_empty() {
        return 0.0;
    }
    let ma = a.iter().map(|&v| v as f64).sum::<f64>() / n;
    let mb = b.iter().map(|&v| v as f64).sum::<f64>() / n;
    let (mut ab, mut aa, mut bb) = (0.0f64, 0.0f64, 0.0f64);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x as f64 - ma, y as f64 - mb);
        ab += x * y;
        aa += x * x;
        bb += y * y;
    }
    if aa <= 1e-12 || bb <= 1e-12 {
        return 0.0;
    }
    (ab / (aa * bb).sqrt()) as f32
}

/// Parameters of the left-right row search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct StereoParams {
    /// Patch half-size: the window is (2r+1)².
    pub radius: usize,
    /// Smallest disparity searched (px): points further than f·b / this are not matched.
    pub min_disparity: usize,
    /// Largest disparity searched (px). Unset (`None`, the default) derives it from the rig: the
    /// disparity of the nearest depth `scene.min_depth_baselines` (f / that many baselines,
    /// at most the image width); a standalone matcher then searches the whole row.
    pub max_disparity: Option<usize>,
    /// Minimum ZNCC of the best match.
    pub min_score: f32,
    /// The best score must exceed the best score outside ±1 px of it by this much.
    pub uniqueness_margin: f32,
    /// Right-to-left consistency tolerance in pixels; negative disables the check.
    pub lr_tolerance: f32,
    /// Patches with a grey-level standard deviation below this are not matched (textureless).
    pub min_patch_std: f32,
    /// Half-width (px) of the right-to-left search around the original pixel; 0 searches the
    /// whole disparity range (the strict check). The forward search's uniqueness margin already
    /// covers the whole range, so a bounded back-search mainly saves time.
    pub lr_search_radius: usize,
    /// In the pipeline, search each new corner first at the disparities of the features
    /// around it (the tracks, or one seed corner per bucket matched first), widened by a
    /// quarter and half a patch; a best score on that span's border searches the whole range.
    /// Off: every corner at the frame-wide span only (the paper's pure method).
    pub local_ranges: bool,
}

impl Default for StereoParams {
    fn default() -> Self {
        Self {
            radius: 5,
            min_disparity: 1,
            max_disparity: None,
            min_score: 0.8,
            uniqueness_margin: 0.01,
            lr_tolerance: 1.0,
            min_patch_std: 2.0,
            lr_search_radius: 0,
            local_ranges: true,
        }
    }
}

impl StereoParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field("stereo.radius", Range::int(1, 20), "px"),
        field(
            "stereo.min_disparity",
            Range::int(0, 16_384),
            "px, below max_disparity",
        ),
        field(
            "stereo.max_disparity",
            Range::int(1, 16_384),
            "px; unset derives it from the rig",
        ),
        field("stereo.min_score", Range::above(-1.0, 1.0), "ZNCC"),
        field("stereo.uniqueness_margin", Range::closed(0.0, 2.0), "ZNCC"),
        field(
            "stereo.lr_tolerance",
            Range::closed(-1000.0, 1000.0),
            "px; < 0 disables the check",
        ),
        field(
            "stereo.min_patch_std",
            Range::closed(0.0, 128.0),
            "grey levels",
        ),
        field(
            "stereo.lr_search_radius",
            Range::int(0, 16_384),
            "px; 0 searches the whole range",
        ),
        field("stereo.local_ranges", Range::Bool, ""),
    ];

    /// Checks every field against its range (and the fields against each other); the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)?;
        if let Some(d) = self.max_disparity {
            if d <= self.min_disparity {
                return Err(Error::param(
                    "stereo.max_disparity",
                    format!("must exceed min_disparity ({d} <= {})", self.min_disparity),
                ));
            }
        }
        Ok(())
    }
}

/// Outcome of one row search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowMatch {
    /// Sub-pixel disparity (left x - right x).
    pub disparity: f32,
    /// ZNCC of the best match.
    pub score: f32,
}

/// Reusable left-right matcher: the pair and scratch buffers.
#[derive(Debug, Clone, Default)]
pub struct StereoMatcher {
    params: StereoParams,
    /// Packed copies of the pair (a search reads only the band of rows around its point).
    left: GrayImage,
    right: GrayImage,
    scratch: MatchScratch,
}

/// Per-thread scratch buffers of the row search.
#[derive(Debug, Clone, Default)]
pub struct MatchScratch {
    patch: Vec<f32>,
    scores: Vec<f32>,
    /// The searched band of the other image as f32, (2r+1) rows of the candidates' columns.
    band: Vec<f32>,
    /// Per band column: the sum of its 2r+1 values and of their squares.
    col_sum: Vec<u32>,
    col_sq: Vec<u32>,
    /// Per candidate: its window's sum and sum of squares.
    win_sum: Vec<u32>,
    win_sq: Vec<u32>,
}

impl StereoMatcher {
    /// A matcher with validated `params`.
    pub fn new(params: StereoParams) -> Result<Self> {
        params.validate()?;
        Ok(Self::with_valid(params))
    }

    /// A matcher with `params` already validated (the pipeline validates its parameters once,
    /// in `Params::validate`).
    pub(crate) fn with_valid(params: StereoParams) -> Self {
        Self {
            params,
            ..Default::default()
        }
    }

    /// The matcher's parameters.
    pub fn params(&self) -> &StereoParams {
        &self.params
    }

    /// Takes a new rectified pair (copied into reused buffers).
    pub fn set_images(&mut self, left: &ImageView<'_>, right: &ImageView<'_>) {
        left.copy_into(&mut self.left);
        right.copy_into(&mut self.right);
    }

    /// Matches the left pixel (x, y) along row y of the right image of the pair last given to
    /// `set_images`. Returns `None` when no match passes the checks.
    pub fn match_point(&mut self, x: usize, y: usize) -> Option<RowMatch> {
        let mut scratch = std::mem::take(&mut self.scratch);
        let m = self.match_point_with(&mut scratch, x, y);
        self.scratch = scratch;
        m
    }

    /// As [`StereoMatcher::match_point`] with caller-owned scratch space, so that several threads
    /// can match against one prepared pair.
    pub fn match_point_with(
        &self,
        scratch: &mut MatchScratch,
        x: usize,
        y: usize,
    ) -> Option<RowMatch> {
        self.match_point_in(scratch, x, y, None)
    }

    /// As [`StereoMatcher::match_point_with`], searching only the disparities `range`
    /// (inclusive, clipped to the full range) when given. A best score on the border of a
    /// bounded range means the peak may lie outside it: the whole range is searched then, so
    /// a bound narrows the work, not what can be found.
    pub fn match_point_in(
        &self,
        scratch: &mut MatchScratch,
        x: usize,
        y: usize,
        range: Option<(usize, usize)>,
    ) -> Option<RowMatch> {
        self.match_point_on([&self.left, &self.right], scratch, x, y, range)
    }

    /// As [`StereoMatcher::match_point_in`] on the rectified pair `pair` (left, right; equally
    /// sized) instead of the one given to `set_images`: no copy of the images is made.
    pub fn match_point_on(
        &self,
        pair: [&GrayImage; 2],
        scratch: &mut MatchScratch,
        x: usize,
        y: usize,
        range: Option<(usize, usize)>,
    ) -> Option<RowMatch> {
        let p = self.params;
        let r = p.radius;
        let (w, h) = (pair[0].width(), pair[0].height());
        if pair[1].width() != w || pair[1].height() != h {
            return None;
        }
        if w == 0 || x < r || y < r || x + r >= w || y + r >= h || x < r + p.min_disparity {
            return None;
        }
        let full = (
            p.min_disparity,
            p.max_disparity.unwrap_or(usize::MAX).min(x - r),
        );
        if full.1 < full.0 + 2 {
            return None;
        }
        if let Some((lo, hi)) = range {
            let b = (lo.max(full.0), hi.min(full.1));
            if b != full && b.1 >= b.0 + 2 {
                match self.search_pair(pair, scratch, x, y, b) {
                    Err(Miss::Border) => {}
                    res => return res.ok(),
                }
            }
        }
        self.search_pair(pair, scratch, x, y, full).ok()
    }

    /// Forward search over disparities `(d_lo, d_hi)` and the left-right check.
    fn search_pair(
        &self,
        [left, right]: [&GrayImage; 2],
        scratch: &mut MatchScratch,
        x: usize,
        y: usize,
        (d_lo, d_hi): (usize, usize),
    ) -> std::result::Result<RowMatch, Miss> {
        let p = self.params;
        let (r, w) = (p.radius, left.width());
        // Forward: left patch against right positions xr = x - d for d in [d_lo, d_hi].
        let (best_xr, score, sub) = search_row(
            scratch,
            (left.as_slice(), right.as_slice(), w),
            (x, y),
            y,
            x - d_hi,
            x - d_lo,
            &p,
        )?;
        let disparity = (x as f32) - (best_xr as f32 + sub);
        if p.lr_tolerance >= 0.0 {
            // Backward: the right patch at best_xr against left positions xr + d.
            let (mut lo, mut hi) = (best_xr + d_lo, (best_xr + d_hi).min(w - 1 - r));
            if p.lr_search_radius > 0 {
                lo = lo.max(x.saturating_sub(p.lr_search_radius));
                hi = hi.min(x + p.lr_search_radius);
            }
            if hi < lo + 2 {
                return Err(Miss::Weak);
            }
            let (bx, _, bsub) = search_row(
                scratch,
                (right.as_slice(), left.as_slice(), w),
                (best_xr, y),
                y,
                lo,
                hi,
                &p,
            )
            .map_err(|_| Miss::Weak)?;
            if ((bx as f32 + bsub) - x as f32).abs() > p.lr_tolerance {
                return Err(Miss::Weak);
            }
        }
        Ok(RowMatch { disparity, score })
    }

    /// Disparity of the best match of the left pixel (x, y) over shifts of either sign (the
    /// right image searched from x - `max_shift` to x + `max_shift`), without the left-right
    /// check: the sign of the disparities tells whether the two images are in the right order
    /// (a left/right swap makes them negative).
    pub fn signed_disparity_with(
        &self,
        scratch: &mut MatchScratch,
        x: usize,
        y: usize,
        max_shift: usize,
    ) -> Option<f32> {
        self.signed_disparity_on([&self.left, &self.right], scratch, x, y, max_shift)
    }

    /// As [`StereoMatcher::signed_disparity_with`] on the pair `pair` (left, right; equally
    /// sized) instead of the one given to `set_images`.
    pub fn signed_disparity_on(
        &self,
        [left, right]: [&GrayImage; 2],
        scratch: &mut MatchScratch,
        x: usize,
        y: usize,
        max_shift: usize,
    ) -> Option<f32> {
        let r = self.params.radius;
        let (w, h) = (left.width(), left.height());
        if right.width() != w || right.height() != h {
            return None;
        }
        if w == 0 || x < r || y < r || x + r >= w || y + r >= h {
            return None;
        }
        let lo = x.saturating_sub(max_shift).max(r);
        let hi = (x + max_shift).min(w - 1 - r);
        if hi < lo + 2 {
            return None;
        }
        let (xr, _, sub) = search_row(
            scratch,
            (left.as_slice(), right.as_slice(), w),
            (x, y),
            y,
            lo,
            hi,
            &self.params,
        )
        .ok()?;
        Some(x as f32 - (xr as f32 + sub))
    }

    /// The best match of the left pixel (x, y) on the pair `pair` over the right image's rows
    /// y - `band` ..= y + `band` and the disparities `min_disparity` ..= `max_disparity`,
    /// without the left-right check: how a pair whose rows disagree by a few pixels is
    /// matched at all (each row's peak must be unique on its row; the best-scoring row wins).
    pub fn band_match_on(
        &self,
        [left, right]: [&GrayImage; 2],
        scratch: &mut MatchScratch,
        (x, y): (usize, usize),
        band: usize,
        (min_disparity, max_disparity): (usize, usize),
    ) -> Option<BandMatch> {
        let r = self.params.radius;
        let (w, h) = (left.width(), left.height());
        if right.width() != w || right.height() != h || w == 0 {
            return None;
        }
        if x < r + min_disparity || y < r || x + r >= w || y + r >= h {
            return None;
        }
        let (lo, hi) = ((x - max_disparity.min(x - r)).max(r), x - min_disparity);
        if hi < lo + 2 {
            return None;
        }
        let mut best: Option<BandMatch> = None;
        for yb in y.saturating_sub(band).max(r)..=(y + band).min(h - 1 - r) {
            let Ok((xr, score, sub)) = search_row(
                scratch,
                (left.as_slice(), right.as_slice(), w),
                (x, y),
                yb,
                lo,
                hi,
                &self.params,
            ) else {
                continue;
            };
            if best.is_none_or(|b| score > b.score) {
                best = Some(BandMatch {
                    disparity: x as f32 - (xr as f32 + sub),
                    row_offset: yb as i32 - y as i32,
                    score,
                });
            }
        }
        best
    }
}

/// Outcome of a search across rows ([`StereoMatcher::band_match_on`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandMatch {
    /// Sub-pixel disparity (left x - right x) on the best row.
    pub disparity: f32,
    /// The best row of the right image less the left pixel's row.
    pub row_offset: i32,
    /// ZNCC of the best match.
    pub score: f32,
}

/// Why a row search found no match.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Miss {
    /// The patch is textureless, the best score is too low, not unique, or fails the
    /// left-right check.
    Weak,
    /// The best score lies on the border of the searched range.
    Border,
}

crate::base::simd::avx2_dispatch! {
    /// ZNCC of the patch of `a` at `at` = (x, y) against row `yb` of `b` at positions
    /// [lo, hi] (both images packed, `w` wide; `yb` is `y` but in a search across rows).
    /// Returns the best position, its score and the parabola sub-pixel offset.
    fn search_row(
        scratch: &mut MatchScratch,
        imgs: (&[u8], &[u8], usize),
        at: (usize, usize),
        yb: usize,
        lo: usize,
        hi: usize,
        p: &StereoParams,
    ) -> std::result::Result<(usize, f32, f32), Miss> => search_row_impl
}

#[inline(always)]
fn search_row_impl(
    scratch: &mut MatchScratch,
    (a, b, w): (&[u8], &[u8], usize),
    (x, y): (usize, usize),
    yb: usize,
    lo: usize,
    hi: usize,
    p: &StereoParams,
) -> std::result::Result<(usize, f32, f32), Miss> {
    let r = p.radius;
    let side = 2 * r + 1;
    let n = (side * side) as f64;
    // Window sums as exact integers (41 x 41 windows of 255² stay below 2³¹).
    let (mut sa, mut qa) = (0u32, 0u32);
    for yy in y - r..=y + r {
        for &v in &a[yy * w + x - r..=yy * w + x + r] {
            sa += v as u32;
            qa += v as u32 * v as u32;
        }
    }
    let (sa, qa) = (sa as f64, qa as f64);
    let var_a = qa - sa * sa / n;
    if var_a <= (p.min_patch_std as f64).powi(2) * n {
        return Err(Miss::Weak);
    }
    let mean_a = (sa / n) as f32;
    let MatchScratch {
        patch,
        scores,
        band,
        col_sum,
        col_sq,
        win_sum,
        win_sq,
    } = scratch;
    patch.clear();
    for yy in y - r..=y + r {
        patch.extend(
            a[yy * w + x - r..=yy * w + x + r]
                .iter()
                .map(|&v| v as f32 - mean_a),
        );
    }
    let m = hi - lo + 1;
    // The band of `b` the candidates' windows cover, as f32, and its column sums: one pass
    // over the (2r+1) rows, so that no image-sized table is needed.
    let bw = m + side - 1;
    band.resize(side * bw, 0.0);
    col_sum.clear();
    col_sum.resize(bw, 0);
    col_sq.clear();
    col_sq.resize(bw, 0);
    for dy in 0..side {
        let start = (yb - r + dy) * w + lo - r;
        let src = &b[start..start + bw];
        let dst = &mut band[dy * bw..(dy + 1) * bw];
        let (cs, cq) = (&mut col_sum[..bw], &mut col_sq[..bw]);
        for c in 0..bw {
            let v = src[c];
            dst[c] = v as f32;
            cs[c] += v as u32;
            cq[c] += v as u32 * v as u32;
        }
    }
    win_sum.clear();
    win_sum.resize(m, 0);
    win_sq.clear();
    win_sq.resize(m, 0);
    for k in 0..side {
        let (cs, cq) = (&col_sum[k..k + m], &col_sq[k..k + m]);
        let (ws, wq) = (&mut win_sum[..m], &mut win_sq[..m]);
        for i in 0..m {
            ws[i] += cs[i];
            wq[i] += cq[i];
        }
    }
    // Every entry is overwritten below: cross terms, BLK candidates at a time.
    scores.resize(m, 0.0);
    let mut i0 = 0;
    while i0 + BLK <= m {
        cross_block(patch, band, bw, side, i0, &mut scores[i0..i0 + BLK]);
        i0 += BLK;
    }
    if i0 < m && m >= BLK {
        // The tail as one block overlapping the previous: each candidate's sum is computed in
        // the same order, so the overlap rewrites identical values.
        cross_block(patch, band, bw, side, m - BLK, &mut scores[m - BLK..]);
        i0 = m;
    }
    for (i, sc) in scores.iter_mut().enumerate().skip(i0) {
        let mut acc = 0.0f32;
        for dy in 0..side {
            let base = dy * bw + i;
            for (dx, &pv) in patch[dy * side..(dy + 1) * side].iter().enumerate() {
                acc += pv * band[base + dx];
            }
        }
        *sc = acc;
    }
    let inv_na = 1.0 / var_a.sqrt();
    let min_var_b = (p.min_patch_std as f64).powi(2) * n;
    let scores = &mut scores[..m];
    let (ws, wq) = (&win_sum[..m], &win_sq[..m]);
    for i in 0..m {
        let sb = ws[i] as i32 as f64; // < 2³¹: signed converts vectorise
        let qb = wq[i] as i32 as f64;
        let var_b = qb - sb * sb / n;
        let v = (scores[i] as f64 * inv_na / var_b.sqrt()) as f32;
        scores[i] = if var_b <= min_var_b { -1.0 } else { v };
    }
    // Scores are never NaN (flat windows score -1), so plain comparisons give the first
    // maximum, as a scan would.
    let best = max_or(scores, f32::NEG_INFINITY);
    let bi = scores.iter().position(|&v| v == best).ok_or(Miss::Weak)?;
    // A peak on the border of the range is not a peak (the true one may lie beyond, however
    // low the border's own score).
    if bi == 0 || bi + 1 == m {
        return Err(Miss::Border);
    }
    if best < p.min_score {
        return Err(Miss::Weak);
    }
    let second = max_or(&scores[..bi.saturating_sub(1)], f32::NEG_INFINITY)
        .max(max_or(&scores[(bi + 2).min(m)..], f32::NEG_INFINITY))
        .max(-1.0);
    if best - second < p.uniqueness_margin {
        return Err(Miss::Weak);
    }
    let sub = parabola_peak(scores[bi - 1], best, scores[bi + 1]);
    Ok((lo + bi, best, sub))
}

/// Register block of the row search: candidates processed together.
const BLK: usize = 32;

/// Cross terms Σ patch·b of BLK consecutive candidates whose windows start at `start` in `b`:
/// they accumulate across all patch pixels before one store, per candidate in the same order
/// (dy outer, dx inner) as a plain loop.
#[inline(always)]
fn cross_block(patch: &[f32], b: &[f32], w: usize, side: usize, start: usize, out: &mut [f32]) {
    let mut acc = [0.0f32; BLK];
    for dy in 0..side {
        let base = start + dy * w;
        let row = &b[base..base + side - 1 + BLK];
        for (dx, &pv) in patch[dy * side..(dy + 1) * side].iter().enumerate() {
            let src = &row[dx..dx + BLK];
            for l in 0..BLK {
                acc[l] += pv * src[l];
            }
        }
    }
    out[..BLK].copy_from_slice(&acc);
}

/// Offset in (-0.5, 0.5) of the vertex of the parabola through (-1, a), (0, b), (1, c).
#[inline]
pub fn parabola_peak(a: f32, b: f32, c: f32) -> f32 {
    let den = a - 2.0 * b + c;
    if den >= 0.0 {
        return 0.0;
    }
    (0.5 * (a - c) / den).clamp(-0.5, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::image::GrayImage;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn zncc_of_affine_copy_is_one(v in proptest::collection::vec(0f32..255.0, 25), a in 0.05f32..10.0, b in -100f32..100.0) {
            let spread = v.iter().cloned().fold(f32::MIN, f32::max) - v.iter().cloned().fold(f32::MAX, f32::min);
            prop_assume!(spread > 1.0);
            let w: Vec<f32> = v.iter().map(|x| a * x + b).collect();
            prop_assert!((zncc(&v, &w) - 1.0).abs() < 1e-5);
            let neg: Vec<f32> = v.iter().map(|x| -a * x + b).collect();
            prop_assert!((zncc(&v, &neg) + 1.0).abs() < 1e-5);
        }
    }

    fn noise_image(w: usize, h: usize, seed: u64) -> GrayImage {
        let mut s = seed;
        let data = (0..w * h)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 56) as u8
            })
            .collect();
        GrayImage::from_vec(data, w, h).unwrap()
    }

    #[test]
    fn row_scores_equal_the_direct_zncc() {
        // The band's window sums and cross terms against `zncc` on the patches themselves,
        // with the largest radius (41 x 41 windows of bright noise: the square sums are
        // largest) and a small one; every candidate of the range is checked.
        for (r, seed) in [(20usize, 5u64), (2, 9)] {
            let (w, h) = (160, 2 * r + 7);
            let mut left = noise_image(w, h, seed);
            for v in left.as_mut_slice() {
                *v = v.saturating_add(100);
            }
            let right = noise_image(w, h, seed + 1);
            let p = StereoParams {
                radius: r,
                min_score: -1.0,
                uniqueness_margin: -2.0,
                ..Default::default()
            };
            let mut s = MatchScratch::default();
            let (x, y, lo, hi) = (w - r - 3, h / 2, r + 1, w - r - 40);
            let res = search_row(
                &mut s,
                (left.as_slice(), right.as_slice(), w),
                (x, y),
                y,
                lo,
                hi,
                &p,
            );
            assert!(res.is_ok() || res == Err(Miss::Border));
            let side = 2 * r + 1;
            let patch = |img: &GrayImage, cx: usize| -> Vec<f32> {
                (y - r..=y + r)
                    .flat_map(|yy| (cx - r..=cx + r).map(move |xx| (xx, yy)))
                    .map(|(xx, yy)| img.get(xx, yy) as f32)
                    .collect()
            };
            let a = patch(&left, x);
            assert_eq!(s.scores.len(), hi - lo + 1);
            for (i, &sc) in s.scores.iter().enumerate() {
                let direct = zncc(&a, &patch(&right, lo + i));
                // f32 cross terms against f64: measured within 3e-7 (r = 20 and 2).
                assert!(
                    (sc - direct).abs() < 1e-5,
                    "r {r} candidate {i}: {sc} vs {direct}"
                );
            }
            assert_eq!(a.len(), side * side);
        }
    }

    #[test]
    fn finds_integer_shift() {
        let (w, h) = (200, 40);
        let left = noise_image(w, h, 1);
        // right(x) = left(x + 17): disparity 17.
        let mut right = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w - 17 {
                right.set(x, y, left.get(x + 17, y));
            }
        }
        let (lv, rv) = (left.view().unwrap(), right.view().unwrap());
        let mut m = StereoMatcher::new(StereoParams {
            max_disparity: Some(60),
            ..Default::default()
        })
        .unwrap();
        m.set_images(&lv, &rv);
        let mut found = 0;
        for x in (80..180).step_by(10) {
            if let Some(rm) = m.match_point(x, 20) {
                assert!((rm.disparity - 17.0).abs() < 0.05, "{rm:?}");
                assert!(rm.score > 0.99);
                found += 1;
            }
        }
        assert!(found >= 9);
    }

    #[test]
    fn flat_patch_is_not_matched() {
        let img = GrayImage::from_vec(vec![100; 100 * 30], 100, 30).unwrap();
        let v = img.view().unwrap();
        let mut m = StereoMatcher::new(StereoParams::default()).unwrap();
        m.set_images(&v, &v);
        assert!(m.match_point(60, 15).is_none());
    }

    #[test]
    fn parabola_vertex() {
        // y = -(x - 0.3)^2 sampled at -1, 0, 1.
        let f = |x: f32| -(x - 0.3) * (x - 0.3);
        assert!((parabola_peak(f(-1.0), f(0.0), f(1.0)) - 0.3).abs() < 1e-6);
    }

    #[test]
    fn a_band_search_finds_the_row_and_the_disparity() {
        // The right image is the left moved 7 px left and 3 rows down: the match is on the
        // row 3 below, at disparity 7, with a ZNCC of one; without the band it is not found
        // on the left pixel's own row at that score.
        let (w, h) = (120, 60);
        let left = noise_image(w, h, 11);
        let mut right = GrayImage::new(w, h);
        for y in 3..h {
            for x in 0..w - 7 {
                right.as_mut_slice()[y * w + x] = left.get(x + 7, y - 3);
            }
        }
        let m = StereoMatcher::new(StereoParams::default()).unwrap();
        let mut s = MatchScratch::default();
        let got = m
            .band_match_on([&left, &right], &mut s, (60, 30), 5, (1, 30))
            .unwrap();
        assert_eq!(got.row_offset, 3, "{got:?}");
        assert!((got.disparity - 7.0).abs() < 0.05, "{got:?}");
        assert!(got.score > 0.999, "{got:?}");
        let own_row = m.band_match_on([&left, &right], &mut s, (60, 30), 0, (1, 30));
        assert!(own_row.is_none_or(|b| b.score < 0.5), "{own_row:?}");
        // Outside the image, or a range that leaves no candidates: none.
        assert!(m
            .band_match_on([&left, &right], &mut s, (2, 30), 5, (1, 30))
            .is_none());
        assert!(m
            .band_match_on([&left, &right], &mut s, (60, 30), 5, (59, 60))
            .is_none());
    }
}
