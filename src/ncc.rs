//! Zero-mean normalised cross-correlation (ZNCC) and stereo matching along rectified rows.
//!
//! ZNCC(a, b) = Σ (a-ā)(b-b̄) / sqrt(Σ (a-ā)² Σ (b-b̄)²) is 1 for b = αa + β with α > 0. The row
//! search slides a left patch over the right row for every disparity in range: window means and
//! norms come from integral images (four look-ups each), the cross term is accumulated one patch
//! column at a time as a contiguous multiply-add over all candidate positions, which the compiler
//! vectorises. The best disparity must beat a score threshold and the runner-up (outside ±1 px)
//! by a margin, survive a right-to-left consistency check, and is refined to sub-pixel by a
//! parabola through the three scores around the peak, then optionally by Lucas-Kanade (see
//! [`crate::lk`]).

use crate::error::{Error, Result};
use crate::image::ImageView;
use crate::simd::max_or;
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

/// Summed-area tables of an image and of its squares (one extra leading row and column of 0).
#[derive(Debug, Clone, Default)]
pub struct IntegralImage {
    pub(crate) width: usize,
    pub(crate) height: usize,
    sum: Vec<u32>,
    /// Wrapping sums of squares: a window's value is exact from wrapping differences as long as
    /// it stays below 2³² (41 x 41 windows of 255² = 1.1e8), and u32 keeps the row loads narrow.
    sq: Vec<u32>,
}

impl IntegralImage {
    /// Computes the integral images of `img` into the reused buffers.
    pub fn compute_into(&mut self, img: &ImageView<'_>) {
        let (w, h) = (img.width(), img.height());
        self.width = w;
        self.height = h;
        let s = w + 1;
        // Every entry is written below except row 0 and column 0, which are zeroed explicitly:
        // no full memset per frame.
        self.sum.resize(s * (h + 1), 0);
        self.sq.resize(s * (h + 1), 0);
        self.sum[..s].fill(0);
        self.sq[..s].fill(0);
        for y in 0..h {
            let (done, rest) = self.sum.split_at_mut((y + 1) * s);
            let (qdone, qrest) = self.sq.split_at_mut((y + 1) * s);
            integral_row(
                img.row(y),
                &done[y * s..],
                &mut rest[..s],
                &qdone[y * s..],
                &mut qrest[..s],
            );
        }
    }

    /// Sum and sum of squares over the window [x0, x1) x [y0, y1) (windows up to 41 x 41).
    #[inline]
    pub fn window(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> (f64, f64) {
        let s = self.width + 1;
        let box_sum = |t: &[u32]| {
            t[y1 * s + x1]
                .wrapping_sub(t[y0 * s + x1])
                .wrapping_sub(t[y1 * s + x0])
                .wrapping_add(t[y0 * s + x0])
        };
        (box_sum(&self.sum) as f64, box_sum(&self.sq) as f64)
    }
}

/// One integral-image row: running sums of `row` plus the previous row, for the values and
/// their squares. Wrapping arithmetic, see [`IntegralImage`]; integer sums, so the AVX2 path
/// (eight pixels at a time) gives the same tables as the scalar one.
fn integral_row(row: &[u8], prev: &[u32], cur: &mut [u32], qprev: &[u32], qcur: &mut [u32]) {
    #[cfg(target_arch = "x86_64")]
    {
        let n = row.len();
        if std::arch::is_x86_feature_detected!("avx2")
            && prev.len() > n
            && cur.len() > n
            && qprev.len() > n
            && qcur.len() > n
        {
            // SAFETY: AVX2 is present and every slice holds at least n + 1 entries.
            unsafe { integral_row_avx2(row, prev, cur, qprev, qcur) };
            return;
        }
    }
    integral_row_impl(row, prev, cur, qprev, qcur)
}

/// [`integral_row_impl`] eight pixels at a time: an in-register prefix sum (two shifts within
/// each 128-bit half, then the lower half's total added to the upper), the running total
/// broadcast from the last lane, and the previous row added, all in wrapping 32-bit lanes.
///
/// # Safety
/// The CPU must support AVX2, and `prev`, `cur`, `qprev`, `qcur` must hold `row.len() + 1`
/// entries or more.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn integral_row_avx2(
    row: &[u8],
    prev: &[u32],
    cur: &mut [u32],
    qprev: &[u32],
    qcur: &mut [u32],
) {
    use std::arch::x86_64::*;
    let n = row.len();
    cur[0] = 0;
    qcur[0] = 0;
    let zero = _mm256_setzero_si256();
    let last = _mm256_set1_epi32(7);
    let low_total = _mm256_setr_epi32(0, 0, 0, 0, 3, 3, 3, 3);
    let prefix = |x: __m256i| {
        let x = _mm256_add_epi32(x, _mm256_slli_si256::<4>(x));
        let x = _mm256_add_epi32(x, _mm256_slli_si256::<8>(x));
        let t = _mm256_blend_epi32::<0b1111_0000>(zero, _mm256_permutevar8x32_epi32(x, low_total));
        _mm256_add_epi32(x, t)
    };
    let (mut cs, mut cq) = (zero, zero);
    let mut i = 0;
    while i + 8 <= n {
        // SAFETY: i + 8 <= n bytes of `row`; entries i + 1 ..= i + 8 <= n of the tables.
        unsafe {
            let v = _mm256_cvtepu8_epi32(_mm_loadl_epi64(row.as_ptr().add(i) as *const __m128i));
            let q = _mm256_mullo_epi32(v, v);
            let s = _mm256_add_epi32(prefix(v), cs);
            let sq = _mm256_add_epi32(prefix(q), cq);
            cs = _mm256_permutevar8x32_epi32(s, last);
            cq = _mm256_permutevar8x32_epi32(sq, last);
            let p = _mm256_loadu_si256(prev.as_ptr().add(i + 1) as *const __m256i);
            let pq = _mm256_loadu_si256(qprev.as_ptr().add(i + 1) as *const __m256i);
            _mm256_storeu_si256(
                cur.as_mut_ptr().add(i + 1) as *mut __m256i,
                _mm256_add_epi32(s, p),
            );
            _mm256_storeu_si256(
                qcur.as_mut_ptr().add(i + 1) as *mut __m256i,
                _mm256_add_epi32(sq, pq),
            );
        }
        i += 8;
    }
    let (mut rs, mut rq) = (
        _mm256_cvtsi256_si32(cs) as u32,
        _mm256_cvtsi256_si32(cq) as u32,
    );
    for k in i..n {
        let v = row[k] as u32;
        rs = rs.wrapping_add(v);
        rq = rq.wrapping_add(v * v);
        cur[k + 1] = rs.wrapping_add(prev[k + 1]);
        qcur[k + 1] = rq.wrapping_add(qprev[k + 1]);
    }
}

#[inline(always)]
fn integral_row_impl(row: &[u8], prev: &[u32], cur: &mut [u32], qprev: &[u32], qcur: &mut [u32]) {
    let n = row.len();
    let (cur, qcur) = (&mut cur[..n + 1], &mut qcur[..n + 1]);
    cur[0] = 0;
    qcur[0] = 0;
    let (mut rs, mut rq) = (0u32, 0u32);
    for ((c, q), &v) in cur[1..].iter_mut().zip(qcur[1..].iter_mut()).zip(row) {
        let v = v as u32;
        rs = rs.wrapping_add(v);
        rq = rq.wrapping_add(v * v);
        *c = rs;
        *q = rq;
    }
    for (c, &p) in cur[1..].iter_mut().zip(&prev[1..n + 1]) {
        *c = c.wrapping_add(p);
    }
    for (q, &p) in qcur[1..].iter_mut().zip(&qprev[1..n + 1]) {
        *q = q.wrapping_add(p);
    }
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
        }
    }
}

impl StereoParams {
    /// Checks the values; the error names the offending field.
    pub fn validate(&self) -> Result<()> {
        if self.radius == 0 || self.radius > 20 {
            return Err(Error::param(
                "stereo.radius",
                format!("must be in 1..=20, got {}", self.radius),
            ));
        }
        if let Some(d) = self.max_disparity {
            if d <= self.min_disparity {
                return Err(Error::param(
                    "stereo.max_disparity",
                    format!("must exceed min_disparity ({d} <= {})", self.min_disparity),
                ));
            }
        }
        if !(self.min_score > -1.0 && self.min_score <= 1.0) {
            return Err(Error::param(
                "stereo.min_score",
                format!("must be in (-1, 1], got {}", self.min_score),
            ));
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

/// Reusable left-right matcher: integral images of both images and scratch buffers.
#[derive(Debug, Clone, Default)]
pub struct StereoMatcher {
    params: StereoParams,
    int_left: IntegralImage,
    int_right: IntegralImage,
    /// f32 copies of the pair, so the inner loops do no conversions.
    left_f: Vec<f32>,
    right_f: Vec<f32>,
    scratch: MatchScratch,
}

/// Per-thread scratch buffers of the row search.
#[derive(Debug, Clone, Default)]
pub struct MatchScratch {
    patch: Vec<f32>,
    scores: Vec<f32>,
}

impl StereoMatcher {
    /// A matcher with validated `params`.
    pub fn new(params: StereoParams) -> Result<Self> {
        params.validate()?;
        Ok(Self {
            params,
            ..Default::default()
        })
    }

    /// The matcher's parameters.
    pub fn params(&self) -> &StereoParams {
        &self.params
    }

    /// Prepares the integral images for a new rectified pair.
    pub fn set_images(&mut self, left: &ImageView<'_>, right: &ImageView<'_>) {
        self.set_images_in(None, left, right);
    }

    /// As [`StereoMatcher::set_images`], the two images side by side on `pool` when given.
    pub(crate) fn set_images_in(
        &mut self,
        pool: Option<&rayon::ThreadPool>,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
    ) {
        let (il, ir) = (&mut self.int_left, &mut self.int_right);
        let (fl, fr) = (&mut self.left_f, &mut self.right_f);
        crate::par::join_in(
            pool,
            || {
                il.compute_into(left);
                to_f32_into(left, fl);
            },
            || {
                ir.compute_into(right);
                to_f32_into(right, fr);
            },
        );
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
        let p = self.params;
        let r = p.radius;
        let (w, h) = (self.int_left.width, self.int_left.height);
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
                match self.search_pair(scratch, x, y, b) {
                    Err(Miss::Border) => {}
                    res => return res.ok(),
                }
            }
        }
        self.search_pair(scratch, x, y, full).ok()
    }

    /// Forward search over disparities `(d_lo, d_hi)` and the left-right check.
    fn search_pair(
        &self,
        scratch: &mut MatchScratch,
        x: usize,
        y: usize,
        (d_lo, d_hi): (usize, usize),
    ) -> std::result::Result<RowMatch, Miss> {
        let p = self.params;
        let (r, w) = (p.radius, self.int_left.width);
        // Forward: left patch against right positions xr = x - d for d in [d_lo, d_hi].
        let (best_xr, score, sub) = search_row(
            &mut scratch.patch,
            &mut scratch.scores,
            &self.int_left,
            &self.int_right,
            (&self.left_f, &self.right_f, w),
            x,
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
                &mut scratch.patch,
                &mut scratch.scores,
                &self.int_right,
                &self.int_left,
                (&self.right_f, &self.left_f, w),
                best_xr,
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
        let r = self.params.radius;
        let (w, h) = (self.int_left.width, self.int_left.height);
        if w == 0 || x < r || y < r || x + r >= w || y + r >= h {
            return None;
        }
        let lo = x.saturating_sub(max_shift).max(r);
        let hi = (x + max_shift).min(w - 1 - r);
        if hi < lo + 2 {
            return None;
        }
        let (xr, _, sub) = search_row(
            &mut scratch.patch,
            &mut scratch.scores,
            &self.int_left,
            &self.int_right,
            (&self.left_f, &self.right_f, w),
            x,
            y,
            lo,
            hi,
            &self.params,
        )
        .ok()?;
        Some(x as f32 - (xr as f32 + sub))
    }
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

fn to_f32_into(img: &ImageView<'_>, out: &mut Vec<f32>) {
    let w = img.width();
    out.resize(w * img.height(), 0.0);
    for (y, o) in out.chunks_exact_mut(w.max(1)).enumerate() {
        u8_to_f32(img.row(y), o);
    }
}

crate::simd::avx2_dispatch! {
    fn u8_to_f32(src: &[u8], dst: &mut [f32]) -> () => u8_to_f32_impl
}

#[inline(always)]
fn u8_to_f32_impl(src: &[u8], dst: &mut [f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = s as f32;
    }
}

crate::simd::avx2_dispatch! {
    /// ZNCC of the patch of `a` at (x, y) against row y of `b` at positions [lo, hi]. Returns
    /// the best position, its score and the parabola sub-pixel offset.
    fn search_row(
        patch: &mut Vec<f32>,
        scores: &mut Vec<f32>,
        int_a: &IntegralImage,
        int_b: &IntegralImage,
        imgs: (&[f32], &[f32], usize),
        x: usize,
        y: usize,
        lo: usize,
        hi: usize,
        p: &StereoParams,
    ) -> std::result::Result<(usize, f32, f32), Miss> => search_row_impl
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn search_row_impl(
    patch: &mut Vec<f32>,
    scores: &mut Vec<f32>,
    int_a: &IntegralImage,
    int_b: &IntegralImage,
    (a, b, w): (&[f32], &[f32], usize),
    x: usize,
    y: usize,
    lo: usize,
    hi: usize,
    p: &StereoParams,
) -> std::result::Result<(usize, f32, f32), Miss> {
    let r = p.radius;
    let side = 2 * r + 1;
    let n = (side * side) as f64;
    let (sa, qa) = int_a.window(x - r, y - r, x + r + 1, y + r + 1);
    let var_a = qa - sa * sa / n;
    if var_a <= (p.min_patch_std as f64).powi(2) * n {
        return Err(Miss::Weak);
    }
    let mean_a = (sa / n) as f32;
    patch.clear();
    for yy in y - r..=y + r {
        patch.extend(
            a[yy * w + x - r..=yy * w + x + r]
                .iter()
                .map(|&v| v - mean_a),
        );
    }
    let m = hi - lo + 1;
    // Every entry is overwritten below: cross terms, BLK candidates at a time.
    scores.resize(m, 0.0);
    let row0 = (y - r) * w + lo - r;
    let mut i0 = 0;
    while i0 + BLK <= m {
        cross_block(patch, b, w, side, row0 + i0, &mut scores[i0..i0 + BLK]);
        i0 += BLK;
    }
    if i0 < m && m >= BLK {
        // The tail as one block overlapping the previous: each candidate's sum is computed in
        // the same order, so the overlap rewrites identical values.
        cross_block(patch, b, w, side, row0 + m - BLK, &mut scores[m - BLK..]);
        i0 = m;
    }
    for (i, sc) in scores.iter_mut().enumerate().skip(i0) {
        let mut acc = 0.0f32;
        for dy in 0..side {
            let base = (y - r + dy) * w + lo - r + i;
            for (dx, &pv) in patch[dy * side..(dy + 1) * side].iter().enumerate() {
                acc += pv * b[base + dx];
            }
        }
        *sc = acc;
    }
    let inv_na = 1.0 / var_a.sqrt();
    let min_var_b = (p.min_patch_std as f64).powi(2) * n;
    // Window sums of every candidate from four integral-image rows, as equal-length slices so
    // that the loop vectorises (same arithmetic as `IntegralImage::window`, bit-identical).
    let s = int_b.width + 1;
    let (top, bot, c0) = ((y - r) * s, (y + r + 1) * s, lo - r);
    fn rows(t: &[u32], top: usize, bot: usize, c: usize, side: usize, m: usize) -> [&[u32]; 4] {
        [
            &t[top + c..top + c + m],
            &t[top + c + side..top + c + side + m],
            &t[bot + c..bot + c + m],
            &t[bot + c + side..bot + c + side + m],
        ]
    }
    let [s_tl, s_tr, s_bl, s_br] = rows(&int_b.sum, top, bot, c0, side, m);
    let [q_tl, q_tr, q_bl, q_br] = rows(&int_b.sq, top, bot, c0, side, m);
    let scores = &mut scores[..m];
    for i in 0..m {
        let sb = s_br[i]
            .wrapping_sub(s_tr[i])
            .wrapping_sub(s_bl[i])
            .wrapping_add(s_tl[i]) as i32 as f64; // < 2³¹: signed converts vectorise
        let qb = q_br[i]
            .wrapping_sub(q_tr[i])
            .wrapping_sub(q_bl[i])
            .wrapping_add(q_tl[i]) as i32 as f64;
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
    use crate::image::GrayImage;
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
    fn integral_rows_are_the_same_on_every_path() {
        // Odd widths exercise the scalar tail; bright rows wrap the square sums.
        for w in [1usize, 7, 8, 9, 31, 1392] {
            let img = noise_image(w, 3, w as u64);
            let row = img.view().unwrap();
            let (mut prev, mut qprev) = (vec![0u32; w + 1], vec![0u32; w + 1]);
            for (k, (p, q)) in prev.iter_mut().zip(qprev.iter_mut()).enumerate() {
                *p = (k as u32).wrapping_mul(2_654_435_761);
                *q = (k as u32)
                    .wrapping_mul(40_503)
                    .wrapping_add(u32::MAX - 1000);
            }
            let (mut a, mut qa) = (vec![0u32; w + 1], vec![0u32; w + 1]);
            let (mut b, mut qb) = (vec![0u32; w + 1], vec![0u32; w + 1]);
            integral_row(row.row(1), &prev, &mut a, &qprev, &mut qa);
            integral_row_impl(row.row(1), &prev, &mut b, &qprev, &mut qb);
            assert_eq!((a, qa), (b, qb), "width {w}");
        }
    }

    #[test]
    fn integral_windows_exact_past_u32_totals() {
        // 400 x 400 bright noise: the image's sum of squares (~1e10) wraps u32 several times,
        // window values must still be exact.
        let mut img = noise_image(400, 400, 3);
        for v in img.as_mut_slice() {
            *v = v.saturating_add(128);
        }
        let mut ii = IntegralImage::default();
        ii.compute_into(&img.view().unwrap());
        let total: u64 = img.as_slice().iter().map(|&v| (v as u64).pow(2)).sum();
        assert!(total > u32::MAX as u64);
        let v = img.view().unwrap();
        for &(x0, y0) in &[(0, 0), (359, 359), (200, 17), (388, 390)] {
            let (x1, y1) = (x0 + 41.min(400 - x0), y0 + 41.min(400 - y0));
            let (mut s, mut q) = (0f64, 0f64);
            for y in y0..y1 {
                for &p in &v.row(y)[x0..x1] {
                    s += p as f64;
                    q += (p as f64).powi(2);
                }
            }
            assert_eq!(ii.window(x0, y0, x1, y1), (s, q));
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
}
