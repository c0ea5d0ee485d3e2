//! Harris corners (Harris & Stephens 1988): 3x3 Sobel gradients, Gaussian-weighted structure
//! tensor M, response det(M) - k trace(M)^2, non-maximum suppression, spatial bucketing so that
//! corners spread over the image, Förstner sub-pixel refinement (the point minimising the sum of
//! squared distances to the edge lines through the window, as cv2.cornerSubPix does), top-N.

use crate::base::error::{Error, Result};
use crate::base::image::{ImageF32, ImageView};
use crate::base::par::Workers;
use crate::features::preprocess::gaussian_kernel_truncated;
use documented::DocumentedFields;
use serde::{Deserialize, Serialize};

/// Harris detector parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct HarrisParams {
    /// Harris k in det - k trace^2.
    pub k: f32,
    /// Sigma of the Gaussian window of the structure tensor, in pixels.
    pub sigma: f32,
    /// The window is cut at this many sigmas (radius ceil(truncate x sigma)): 2 keeps 91 % of
    /// the 2-D Gaussian's weight with 5 taps for sigma = 1 instead of 7 at 3 (the tensor is a
    /// quarter of a frame's time; on KITTI the drift moved 0.780 -> 0.787 %, on the rendered
    /// rigs by as much either way). At most 3.
    pub truncate: f32,
    /// Non-maximum-suppression radius in pixels.
    pub nms_radius: usize,
    /// Keep responses above this fraction of the image's strongest response.
    pub quality: f32,
    /// Bucket size in pixels (square); 0 disables bucketing. Unset (`None`, the default)
    /// derives it from the image: the side of `buckets` equal squares covering it, so that the
    /// number of corners, and the time, follow the scene and not the pixel count (KITTI's
    /// 1226x370 gives 50 px, the paper's 1392x1040 89 px, 848x480 48 px).
    pub bucket_size: Option<usize>,
    /// About how many buckets the image is divided into when `bucket_size` is unset.
    pub buckets: usize,
    /// At most this many corners per bucket.
    pub max_per_bucket: usize,
    /// At most this many corners in all (strongest first).
    pub max_corners: usize,
    /// Corners closer than this to the border are dropped (patches need room).
    pub border: usize,
    /// Apply the Förstner sub-pixel refinement.
    pub subpixel: bool,
    /// Detect on a 2x2-averaged half-resolution image (4x fewer pixels); corners are mapped back
    /// to full-resolution anchors. Sizes above stay in full-resolution pixels.
    pub half_resolution: bool,
}

impl Default for HarrisParams {
    fn default() -> Self {
        Self {
            k: 0.04,
            sigma: 1.0,
            truncate: 2.0,
            nms_radius: 3,
            quality: 1e-4,
            bucket_size: None,
            buckets: 180,
            max_per_bucket: 4,
            max_corners: 1500,
            border: 8,
            subpixel: true,
            half_resolution: false,
        }
    }
}

impl HarrisParams {
    /// The bucket side (px) for a `width` x `height` image: `bucket_size` when set, else the
    /// side of `buckets` squares covering the image (at least 8 px). 0 = no bucketing.
    pub fn bucket_size_for(&self, width: usize, height: usize) -> usize {
        match self.bucket_size {
            Some(s) => s,
            None => {
                let area = (width * height) as f64 / self.buckets.max(1) as f64;
                (area.sqrt().round() as usize).max(8)
            }
        }
    }

    /// Checks the values; the error names the offending field.
    pub fn validate(&self) -> Result<()> {
        if !(self.k > 0.0 && self.k < 0.25) {
            return Err(Error::param(
                "harris.k",
                format!("must be in (0, 0.25), got {}", self.k),
            ));
        }
        if !(self.sigma > 0.0 && self.sigma <= 10.0) {
            return Err(Error::param(
                "harris.sigma",
                format!("must be in (0, 10], got {}", self.sigma),
            ));
        }
        if !(self.truncate > 0.0 && self.truncate <= 3.0) {
            return Err(Error::param(
                "harris.truncate",
                format!("must be in (0, 3], got {}", self.truncate),
            ));
        }
        if !(self.quality >= 0.0 && self.quality < 1.0) {
            return Err(Error::param(
                "harris.quality",
                format!("must be in [0, 1), got {}", self.quality),
            ));
        }
        if self.max_corners == 0 {
            return Err(Error::param("harris.max_corners", "must be > 0"));
        }
        if self.bucket_size.is_none() && self.buckets == 0 {
            return Err(Error::param(
                "harris.buckets",
                "must be > 0 when bucket_size is derived (None)",
            ));
        }
        if self.bucket_size != Some(0) && self.max_per_bucket == 0 {
            return Err(Error::param(
                "harris.max_per_bucket",
                "must be > 0 when bucketing",
            ));
        }
        Ok(())
    }
}

/// A detected corner: integer pixel (the anchor patches are taken around) and its sub-pixel
/// position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corner {
    /// Whole-pixel column of the response maximum.
    pub ix: u32,
    /// Whole-pixel row of the response maximum.
    pub iy: u32,
    /// Column, sub-pixel when `subpixel` is on.
    pub x: f32,
    /// Row, sub-pixel when `subpixel` is on.
    pub y: f32,
    /// Harris response det - k trace².
    pub response: f32,
}

/// The detector's corner order: strongest first, ties by row then column.
fn strongest_first(a: &Corner, b: &Corner) -> std::cmp::Ordering {
    b.response
        .total_cmp(&a.response)
        .then(a.iy.cmp(&b.iy))
        .then(a.ix.cmp(&b.ix))
}

/// Sorts corners by [`strongest_first`]. Candidates above the threshold
/// are positive, and the bits of positive floats order as their values: so each sorts as one
/// integer key (inverted response bits, raster index), which sorts several times faster than
/// the comparison of three fields. The corner is rebuilt from its key (`x`, `y` are the whole
/// pixel before refinement). Anything else (a response that is not positive and finite, an
/// image too large for 32-bit raster indices) takes the comparison sort: the same order.
fn sort_strongest_first(corners: &mut [Corner], keys: &mut Vec<u64>, width: usize) {
    let raster = |c: &Corner| (c.iy as u64) * (width as u64) + c.ix as u64;
    let keyed = corners.iter().all(|c| {
        c.response > 0.0
            && c.response.is_finite()
            && raster(c) <= u32::MAX as u64
            && c.x == c.ix as f32
            && c.y == c.iy as f32
    });
    if !keyed || width == 0 {
        corners.sort_unstable_by(strongest_first);
        return;
    }
    keys.clear();
    keys.extend(
        corners
            .iter()
            .map(|c| ((!c.response.to_bits() as u64) << 32) | raster(c)),
    );
    keys.sort_unstable();
    for (c, &k) in corners.iter_mut().zip(keys.iter()) {
        let i = (k & u32::MAX as u64) as usize;
        let (ix, iy) = ((i % width) as u32, (i / width) as u32);
        *c = Corner {
            ix,
            iy,
            x: ix as f32,
            y: iy as f32,
            response: f32::from_bits(!((k >> 32) as u32)),
        };
    }
}

/// Bands of rows per thread of the non-maximum suppression with a pool.
const NMS_BANDS_PER_THREAD: usize = 8;

/// Reusable Harris detector: keeps its gradient, tensor and response buffers between frames.
#[derive(Debug, Clone, Default)]
pub struct HarrisDetector {
    params: HarrisParams,
    kernel: Vec<f32>,
    /// Per band of rows (see [`Band`]). No image-sized gradient buffers: the sub-pixel step
    /// recomputes the few gradients it needs.
    bands: Vec<Band>,
    response: ImageF32,
    candidates: Vec<Corner>,
    /// The candidates' sort keys (see [`sort_strongest_first`]).
    sort_keys: Vec<u64>,
    /// Per-row flags of the 3x3 pre-filter of the non-maximum suppression.
    nms_pass: Vec<u8>,
    /// With a pool: the flags and candidates of each band of rows of the suppression.
    nms_bands: Vec<(Vec<u8>, Vec<Corner>)>,
    bucket_count: Vec<u32>,
    /// The bucket offset of each column and of each row (see [`Buckets::fill_axes`]).
    bucket_cols: Vec<u32>,
    bucket_rows: Vec<u32>,
    half: crate::base::image::GrayImage,
    /// Gaussian weights of the Förstner window (computed once).
    forstner_w: Vec<f64>,
}

/// The scratch of one band of rows of the response.
#[derive(Debug, Clone, Default)]
struct Band {
    /// The gradient products of the band's last 2r+1 rows.
    ring: Vec<f32>,
    /// One vertically filtered row.
    vrow: Vec<f32>,
    /// One gradient row.
    grad: Vec<f32>,
    /// The band's largest response (at least 0), taken while its rows are still in cache.
    max: f32,
}

impl HarrisDetector {
    /// A detector with validated `params` (buffers grow on first use).
    pub fn new(params: HarrisParams) -> Result<Self> {
        params.validate()?;
        Ok(Self::with_valid(params))
    }

    /// A detector with `params` already validated (the pipeline validates its parameters
    /// once, in `Params::validate`).
    pub(crate) fn with_valid(params: HarrisParams) -> Self {
        Self {
            params,
            kernel: gaussian_kernel_truncated(params.sigma, params.truncate),
            forstner_w: forstner_weights(FORSTNER_RADIUS),
            ..Default::default()
        }
    }

    /// The detector's parameters.
    pub fn params(&self) -> &HarrisParams {
        &self.params
    }

    /// The response image of the last call (for inspection and benches).
    pub fn response(&self) -> &ImageF32 {
        &self.response
    }

    /// Computes the Harris response of `img` into the detector's response buffer.
    pub fn compute_response(&mut self, img: &ImageView<'_>) {
        self.compute_response_in(None, img);
    }

    /// As [`HarrisDetector::compute_response`], in bands of rows side by side on `pool` when
    /// given (each row's arithmetic is the same, so the response is too).
    fn compute_response_in(&mut self, pool: Option<&Workers>, img: &ImageView<'_>) {
        let (w, h) = (img.width(), img.height());
        // Several bands a thread, so that a thread busy elsewhere (tracking and the matcher's
        // set-up run beside detection) does not leave half the image waiting for it.
        let bands = pool.map_or(1, |p| 4 * p.threads()).clamp(1, h.max(1));
        let rows = h.div_ceil(bands).max(1);
        self.response.resize(w, h);
        self.bands.resize_with(bands, Default::default);
        // Row-pipelined Sobel and structure tensor: each gradient row is computed once (a
        // band also computes the r rows above and below it), its products go into a ring of
        // 2r+1 rows, the vertical Gaussian makes one row from the ring, the horizontal pass
        // turns it into a response row. Nothing image-sized besides the response.
        let (kernel, k) = (&self.kernel[..], self.params.k);
        let band = |b: usize, out: &mut [f32], s: &mut Band| {
            let Band {
                ring,
                vrow,
                grad,
                max,
            } = s;
            tensor_response(img, kernel, k, b * rows, (ring, vrow, grad), out);
            *max = crate::base::simd::max_or(out, 0.0);
        };
        // Bands past the last chunk of rows (when `rows` rounds up) keep no stale maximum.
        for s in &mut self.bands {
            s.max = 0.0;
        }
        let chunk = rows * w.max(1);
        match pool {
            Some(p) => {
                let mut jobs: Vec<_> = self
                    .response
                    .data
                    .chunks_mut(chunk)
                    .zip(self.bands.iter_mut())
                    .enumerate()
                    .collect();
                p.for_each_mut(&mut jobs, &|(b, (out, s))| band(*b, out, s));
            }
            None => {
                for (b, (out, s)) in self
                    .response
                    .data
                    .chunks_mut(chunk)
                    .zip(self.bands.iter_mut())
                    .enumerate()
                {
                    band(b, out, s);
                }
            }
        }
    }

    /// Detects corners in `img` into `out` (cleared first), strongest first.
    pub fn detect_into(&mut self, img: &ImageView<'_>, out: &mut Vec<Corner>) {
        self.detect_into_in(None, img, out);
    }

    /// As [`HarrisDetector::detect_into`], the response computed in bands on `pool` when
    /// given; the corners are the same.
    pub(crate) fn detect_into_in(
        &mut self,
        pool: Option<&Workers>,
        img: &ImageView<'_>,
        out: &mut Vec<Corner>,
    ) {
        if self.params.half_resolution && img.width() >= 32 && img.height() >= 32 {
            let mut half = std::mem::take(&mut self.half);
            downsample2_into(img, &mut half);
            let full = self.params;
            // Detect at half scale with the sizes halved, then map back (pixel (i, j) of the half
            // image covers (2i..2i+1, 2j..2j+1): its centre is (2i + 0.5, 2j + 0.5)).
            self.params = HarrisParams {
                half_resolution: false,
                bucket_size: Some(full.bucket_size_for(img.width(), img.height()) / 2),
                border: full.border.div_ceil(2),
                nms_radius: full.nms_radius.div_ceil(2).max(1),
                ..full
            };
            if let Ok(v) = half.view() {
                self.detect_into_in(pool, &v, out);
            }
            self.params = full;
            self.half = half;
            let (w, h) = (img.width() as u32, img.height() as u32);
            for c in out.iter_mut() {
                c.ix = (2 * c.ix + 1).min(w - 1);
                c.iy = (2 * c.iy + 1).min(h - 1);
                c.x = 2.0 * c.x + 0.5;
                c.y = 2.0 * c.y + 0.5;
            }
            return;
        }
        out.clear();
        self.compute_response_in(pool, img);
        let (w, h) = (img.width(), img.height());
        let p = self.params;
        let border = p.border.max(p.nms_radius).max(2);
        if w <= 2 * border || h <= 2 * border {
            return;
        }
        // 0 for all-negative: the largest of the bands' maxima (exact, so the same value as
        // one pass over the response).
        let max_r = self
            .bands
            .iter()
            .fold(0.0, |a, s| if s.max > a { s.max } else { a });
        if max_r <= 0.0 {
            return; // a flat image has no corners
        }
        let thresh = (p.quality * max_r).max(f32::MIN_POSITIVE);
        self.candidates.clear();
        let (resp, r) = (&self.response.data[..], p.nms_radius);
        let rows = border..h - border;
        match pool {
            // Row bands side by side, concatenated in order: the same candidates in the same
            // (raster) order as one pass. A band's cost follows its candidates, which bunch up
            // (foliage, not sky): finer bands than the response's even out the threads.
            Some(pool) => {
                let n = rows.len();
                let band = n.div_ceil(NMS_BANDS_PER_THREAD * pool.threads()).max(1);
                let bands = n.div_ceil(band);
                if self.nms_bands.len() < bands {
                    self.nms_bands.resize_with(bands, Default::default);
                }
                let mut jobs: Vec<_> = self.nms_bands[..bands].iter_mut().enumerate().collect();
                pool.for_each_mut(&mut jobs, &|(b, (pass, v))| {
                    let y0 = rows.start + *b * band;
                    v.clear();
                    nms_rows(
                        resp,
                        w,
                        y0..(y0 + band).min(rows.end),
                        border,
                        thresh,
                        r,
                        pass,
                        v,
                    );
                });
                for (_, v) in &self.nms_bands[..bands] {
                    self.candidates.extend_from_slice(v);
                }
            }
            None => {
                let mut pass = std::mem::take(&mut self.nms_pass);
                nms_rows(
                    resp,
                    w,
                    rows,
                    border,
                    thresh,
                    r,
                    &mut pass,
                    &mut self.candidates,
                );
                self.nms_pass = pass;
            }
        }
        sort_strongest_first(&mut self.candidates, &mut self.sort_keys, w);
        let bucket_size = p.bucket_size_for(w, h);
        if bucket_size > 0 {
            let buckets = Buckets::new(bucket_size, w, h);
            self.bucket_count.clear();
            self.bucket_count.resize(buckets.len(), 0);
            // The bucket of every column and row, as `Buckets::of` gives it: no division per
            // candidate in this serial step.
            let (cols, rows) = (&mut self.bucket_cols, &mut self.bucket_rows);
            buckets.fill_axes(w, h, cols, rows);
            for c in &self.candidates {
                let b = (rows[c.iy as usize] + cols[c.ix as usize]) as usize;
                if (self.bucket_count[b] as usize) < p.max_per_bucket {
                    self.bucket_count[b] += 1;
                    out.push(*c);
                    if out.len() == p.max_corners {
                        break;
                    }
                }
            }
        } else {
            out.extend(self.candidates.iter().take(p.max_corners));
        }
        if p.subpixel {
            let weights = &self.forstner_w;
            let refine = |cs: &mut [Corner]| {
                for c in cs {
                    if let Some((x, y)) =
                        forstner_refine(img, c.ix as usize, c.iy as usize, weights)
                    {
                        c.x = x;
                        c.y = y;
                    }
                }
            };
            // Each corner on its own: side by side, the same result.
            match pool {
                Some(pool) => {
                    let chunk = pool.chunk_len(out.len(), 32);
                    pool.for_each_chunk_mut(out, chunk, &refine);
                }
                None => refine(out),
            }
        }
    }

    /// Allocating wrapper around [`HarrisDetector::detect_into`].
    pub fn detect(&mut self, img: &ImageView<'_>) -> Vec<Corner> {
        let mut v = Vec::new();
        self.detect_into(img, &mut v);
        v
    }
}

/// 2x2 box average into a half-size image (odd last row/column dropped).
pub fn downsample2_into(img: &ImageView<'_>, out: &mut crate::base::image::GrayImage) {
    let (w, h) = (img.width() / 2, img.height() / 2);
    out.resize(w, h);
    for y in 0..h {
        let (a, b) = (img.row(2 * y), img.row(2 * y + 1));
        for (x, o) in out.data[y * w..(y + 1) * w].iter_mut().enumerate() {
            let s = a[2 * x] as u32 + a[2 * x + 1] as u32 + b[2 * x] as u32 + b[2 * x + 1] as u32;
            *o = ((s + 2) / 4) as u8;
        }
    }
}

/// The detector's bucket grid (one bucket when bucketing is off); the pipeline uses the same
/// grid to share buckets between tracks and new corners.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Buckets {
    size: usize,
    cols: usize,
    rows: usize,
}

impl Buckets {
    pub(crate) fn new(size: usize, width: usize, height: usize) -> Self {
        match size {
            0 => Self {
                size: 0,
                cols: 1,
                rows: 1,
            },
            s => Self {
                size: s,
                cols: width.div_ceil(s).max(1),
                rows: height.div_ceil(s).max(1),
            },
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.cols * self.rows
    }

    pub(crate) fn of(&self, x: f32, y: f32) -> usize {
        let (bx, by) = self.cell_of(x, y);
        by * self.cols + bx
    }

    /// Column and row of the bucket of (x, y), clamped to the grid.
    pub(crate) fn cell_of(&self, x: f32, y: f32) -> (usize, usize) {
        if self.size == 0 {
            return (0, 0);
        }
        (
            ((x.max(0.0) as usize) / self.size).min(self.cols - 1),
            ((y.max(0.0) as usize) / self.size).min(self.rows - 1),
        )
    }

    /// Into `cols` and `rows`, for a `width` x `height` image: `of(x, y) == rows[y] + cols[x]`
    /// for whole pixels, counted up without a division.
    pub(crate) fn fill_axes(
        &self,
        width: usize,
        height: usize,
        cols: &mut Vec<u32>,
        rows: &mut Vec<u32>,
    ) {
        let axis = |n: usize, last: usize, scale: usize, out: &mut Vec<u32>| {
            out.clear();
            let (mut b, mut next) = (0, self.size);
            for i in 0..n {
                if self.size > 0 && i == next {
                    (b, next) = ((b + 1).min(last), next + self.size);
                }
                out.push((b * scale) as u32);
            }
        };
        axis(width, self.cols - 1, 1, cols);
        axis(height, self.rows - 1, self.cols, rows);
    }

    /// Whether the image is bucketed at all (a bucket size of 0 turns it off).
    pub(crate) fn enabled(&self) -> bool {
        self.size > 0
    }

    pub(crate) fn cols(&self) -> usize {
        self.cols
    }

    pub(crate) fn rows(&self) -> usize {
        self.rows
    }
}

/// Local maxima of `resp` (`w` wide) above `thresh` over the rows `rows`, in raster order,
/// appended to `out`: strict within the (2r+1)² window, ties broken towards the first pixel in
/// raster order. Columns within `border` of the sides are skipped; `pass` is scratch.
#[allow(clippy::too_many_arguments)]
fn nms_rows(
    resp: &[f32],
    w: usize,
    rows: std::ops::Range<usize>,
    border: usize,
    thresh: f32,
    r: usize,
    pass: &mut Vec<u8>,
    out: &mut Vec<Corner>,
) {
    let r = r as isize;
    for y in rows {
        let row = &resp[y * w..(y + 1) * w];
        // Cheap 3x3 rejection before the full window (most pixels fail here), as a
        // vectorised mask over the row.
        let (x0, x1) = (border, w - border);
        nms_prefilter(
            &row[x0 - 1..x1 + 1],
            &resp[(y - 1) * w + x0..(y - 1) * w + x1],
            &resp[(y + 1) * w + x0..(y + 1) * w + x1],
            thresh,
            pass,
        );
        // Skip eight rejected pixels at a time.
        let (chunks, _) = pass.as_chunks::<8>();
        let survivors = chunks
            .iter()
            .enumerate()
            .filter(|(_, c)| u64::from_ne_bytes(**c) != 0)
            .flat_map(|(k, _)| 8 * k..8 * k + 8)
            .chain(8 * chunks.len()..pass.len())
            .filter(|&i| pass[i] != 0);
        for i in survivors {
            let x = x0 + i;
            let v = row[x];
            let mut is_max = true;
            'win: for dy in -r..=r {
                let yy = (y as isize + dy) as usize;
                let rr = &resp[yy * w..(yy + 1) * w];
                for dx in -r..=r {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let o = rr[(x as isize + dx) as usize];
                    if o > v || (o == v && (dy < 0 || (dy == 0 && dx < 0))) {
                        is_max = false;
                        break 'win;
                    }
                }
            }
            if is_max {
                out.push(Corner {
                    ix: x as u32,
                    iy: y as u32,
                    x: x as f32,
                    y: y as f32,
                    response: v,
                });
            }
        }
    }
}

/// One-shot corner detection with fresh buffers.
pub fn harris_corners(img: &ImageView<'_>, params: &HarrisParams) -> Result<Vec<Corner>> {
    Ok(HarrisDetector::new(*params)?.detect(img))
}

crate::base::simd::avx2_dispatch! {
    /// pass[i] = 1 where mid[i + 1] is above `thresh` and not below its four neighbours
    /// (mid[i], mid[i + 2], up[i], down[i]).
    fn nms_prefilter(mid: &[f32], up: &[f32], down: &[f32], thresh: f32, pass: &mut Vec<u8>) -> () => nms_prefilter_impl
}

#[inline(always)]
fn nms_prefilter_impl(mid: &[f32], up: &[f32], down: &[f32], thresh: f32, pass: &mut Vec<u8>) {
    let n = up.len().min(down.len()).min(mid.len().saturating_sub(2));
    pass.resize(n, 0);
    let (l, c, r) = (&mid[..n], &mid[1..n + 1], &mid[2..n + 2]);
    let (u, d, out) = (&up[..n], &down[..n], &mut pass[..n]);
    for i in 0..n {
        let v = c[i];
        // Non-short-circuit `&`: branch-free, so the loop vectorises.
        out[i] = ((v > thresh) & (v >= l[i]) & (v >= r[i]) & (v >= u[i]) & (v >= d[i])) as u8;
    }
}

/// Longest Gaussian kernel: sigma <= 10 gives 2·30 + 1 taps.
const MAX_TAPS: usize = 64;

crate::base::simd::avx2_dispatch! {
    /// Gaussian-weighted structure tensor and Harris response from the gradients into `out`
    /// (det - k trace²), borders replicated: `out` holds whole rows from row `y0` on.
    /// `ring` and `vrow` are scratch space. The Gaussian taps are fused multiply-adds (see
    /// [`crate::simd`]).
    fn tensor_response(
        img: &ImageView<'_>,
        kernel: &[f32],
        k: f32,
        y0: usize,
        scratch: (&mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>),
        out: &mut [f32],
    ) -> () => tensor_response_impl
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn tensor_response_impl(
    img: &ImageView<'_>,
    kernel: &[f32],
    k: f32,
    y0: usize,
    (ring, vrow, grad): (&mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>),
    out: &mut [f32],
) {
    const BLK: usize = 16;
    let (w, h) = (img.width(), img.height());
    let taps = kernel.len();
    let r = taps / 2;
    if w == 0 || h == 0 || taps == 0 || taps > MAX_TAPS {
        return;
    }
    ring.resize(3 * taps * w, 0.0);
    vrow.resize(3 * w, 0.0);
    grad.resize(2 * w, 0.0);
    let (gxr, gyr) = grad.split_at_mut(w);
    let (pxx, rest) = ring.split_at_mut(taps * w);
    let (pyy, pxy) = rest.split_at_mut(taps * w);
    let (rxx, rest) = vrow.split_at_mut(w);
    let (ryy, rxy) = rest.split_at_mut(w);
    // Source row of tap j for output row y (replicated border); it lives in ring slot src % taps:
    // the rows one output row needs span at most `taps` consecutive rows, so slots never clash.
    let src = |y: usize, j: usize| {
        (y as isize + j as isize - r as isize).clamp(0, h as isize - 1) as usize
    };
    // First gradient row whose products are not in the ring yet.
    let mut next = y0.saturating_sub(r);
    let y1 = (y0 + out.len() / w).min(h);
    for y in y0..y1 {
        while next <= (y + r).min(h - 1) {
            let slot = (next % taps) * w;
            sobel_row_full(img, next, gxr, gyr);
            let (a, b) = (&gxr[..w], &gyr[..w]);
            let (xx, yy, xy) = (
                &mut pxx[slot..slot + w],
                &mut pyy[slot..slot + w],
                &mut pxy[slot..slot + w],
            );
            for x in 0..w {
                xx[x] = a[x] * a[x];
                yy[x] = b[x] * b[x];
                xy[x] = a[x] * b[x];
            }
            next += 1;
        }
        // Vertical pass, register-blocked over BLK columns (taps in order, as a plain loop).
        let mut slot_of = [0usize; MAX_TAPS];
        for (j, o) in slot_of[..taps].iter_mut().enumerate() {
            *o = (src(y, j) % taps) * w;
        }
        let slots = &slot_of[..taps];
        let mut x0 = 0;
        while x0 + BLK <= w {
            let (mut axx, mut ayy, mut axy) = ([0.0f32; BLK], [0.0f32; BLK], [0.0f32; BLK]);
            for (&kv, &so) in kernel.iter().zip(slots) {
                let so = so + x0;
                let (a, b, c) = (&pxx[so..so + BLK], &pyy[so..so + BLK], &pxy[so..so + BLK]);
                for l in 0..BLK {
                    axx[l] = kv.mul_add(a[l], axx[l]);
                    ayy[l] = kv.mul_add(b[l], ayy[l]);
                    axy[l] = kv.mul_add(c[l], axy[l]);
                }
            }
            rxx[x0..x0 + BLK].copy_from_slice(&axx);
            ryy[x0..x0 + BLK].copy_from_slice(&ayy);
            rxy[x0..x0 + BLK].copy_from_slice(&axy);
            x0 += BLK;
        }
        for x in x0..w {
            let (mut axx, mut ayy, mut axy) = (0.0f32, 0.0f32, 0.0f32);
            for (&kv, &so) in kernel.iter().zip(slots) {
                let so = so + x;
                axx = kv.mul_add(pxx[so], axx);
                ayy = kv.mul_add(pyy[so], ayy);
                axy = kv.mul_add(pxy[so], axy);
            }
            rxx[x] = axx;
            ryy[x] = ayy;
            rxy[x] = axy;
        }
        let o = (y - y0) * w;
        horizontal_response(rxx, ryy, rxy, kernel, k, &mut out[o..o + w]);
    }
}

/// Horizontal Gaussian pass of one vertically filtered row and the response det - k trace².
#[inline(always)]
fn horizontal_response(
    rxx: &[f32],
    ryy: &[f32],
    rxy: &[f32],
    kernel: &[f32],
    k: f32,
    dst: &mut [f32],
) {
    const BLK: usize = 16;
    let w = dst.len();
    let r = kernel.len() / 2;
    let resp = |a: f32, b: f32, c: f32| {
        let tr = a + b;
        a * b - c * c - k * tr * tr
    };
    if w > 2 * r {
        let n = w - 2 * r;
        let mut x0 = 0;
        while x0 + BLK <= n {
            let (mut axx, mut ayy, mut axy) = ([0.0f32; BLK], [0.0f32; BLK], [0.0f32; BLK]);
            for (j, &kv) in kernel.iter().enumerate() {
                let (a, b, c) = (
                    &rxx[x0 + j..x0 + j + BLK],
                    &ryy[x0 + j..x0 + j + BLK],
                    &rxy[x0 + j..x0 + j + BLK],
                );
                for l in 0..BLK {
                    axx[l] = kv.mul_add(a[l], axx[l]);
                    ayy[l] = kv.mul_add(b[l], ayy[l]);
                    axy[l] = kv.mul_add(c[l], axy[l]);
                }
            }
            let d = &mut dst[r + x0..r + x0 + BLK];
            for l in 0..BLK {
                d[l] = resp(axx[l], ayy[l], axy[l]);
            }
            x0 += BLK;
        }
        for x in x0..n {
            let (mut axx, mut ayy, mut axy) = (0.0f32, 0.0f32, 0.0f32);
            for (j, &kv) in kernel.iter().enumerate() {
                axx = kv.mul_add(rxx[x + j], axx);
                ayy = kv.mul_add(ryy[x + j], ayy);
                axy = kv.mul_add(rxy[x + j], axy);
            }
            dst[r + x] = resp(axx, ayy, axy);
        }
    }
    for x in (0..r.min(w)).chain(w.saturating_sub(r).max(r.min(w))..w) {
        let (mut axx, mut ayy, mut axy) = (0.0f32, 0.0f32, 0.0f32);
        for (j, &kv) in kernel.iter().enumerate() {
            let sx = (x as isize + j as isize - r as isize).clamp(0, w as isize - 1) as usize;
            axx = kv.mul_add(rxx[sx], axx);
            ayy = kv.mul_add(ryy[sx], ayy);
            axy = kv.mul_add(rxy[sx], axy);
        }
        dst[x] = resp(axx, ayy, axy);
    }
}

/// Row `y` of [`sobel_into`] into `ox` and `oy` (`width` long).
#[inline(always)]
fn sobel_row_full(img: &ImageView<'_>, y: usize, ox: &mut [f32], oy: &mut [f32]) {
    let (w, h) = (img.width(), img.height());
    if w < 3 || h < 3 || y == 0 || y + 1 >= h {
        ox.fill(0.0);
        oy.fill(0.0);
        return;
    }
    ox[0] = 0.0;
    oy[0] = 0.0;
    ox[w - 1] = 0.0;
    oy[w - 1] = 0.0;
    sobel_row_impl(
        img.row(y - 1),
        img.row(y),
        img.row(y + 1),
        &mut ox[1..w - 1],
        &mut oy[1..w - 1],
    );
}

/// The Sobel gradients of [`sobel_into`] at one interior pixel.
#[inline]
fn sobel_at(img: &ImageView<'_>, x: usize, y: usize) -> (f32, f32) {
    let (r0, r1, r2) = (img.row(y - 1), img.row(y), img.row(y + 1));
    let (mut ox, mut oy) = ([0.0f32], [0.0f32]);
    sobel_row_impl(
        &r0[x - 1..x + 2],
        &r1[x - 1..x + 2],
        &r2[x - 1..x + 2],
        &mut ox,
        &mut oy,
    );
    (ox[0], oy[0])
}

/// 3x3 Sobel gradients (scaled by 1/8 so they are in grey levels per pixel); borders are 0.
pub fn sobel_into(img: &ImageView<'_>, gx: &mut ImageF32, gy: &mut ImageF32) {
    let (w, h) = (img.width(), img.height());
    gx.resize(w, h);
    gy.resize(w, h);
    let rows = gx
        .data
        .chunks_exact_mut(w.max(1))
        .zip(gy.data.chunks_exact_mut(w.max(1)));
    for (y, (ox, oy)) in rows.enumerate() {
        sobel_row(img, y, ox, oy);
    }
}

crate::base::simd::avx2_dispatch! {
    /// [`sobel_row_full`], dispatched.
    fn sobel_row(img: &ImageView<'_>, y: usize, ox: &mut [f32], oy: &mut [f32]) -> () => sobel_row_full
}

/// Interior of one Sobel row: `ox[i]`, `oy[i]` are the gradients at column i + 1.
#[inline(always)]
fn sobel_row_impl(r0: &[u8], r1: &[u8], r2: &[u8], ox: &mut [f32], oy: &mut [f32]) {
    let n = ox.len().min(oy.len());
    // Equal-length shifted views (left, centre, right) so the loop has no bounds checks.
    let (a, b, c) = (&r0[..n], &r0[1..n + 1], &r0[2..n + 2]);
    let (d, f) = (&r1[..n], &r1[2..n + 2]);
    let (g, hh, i) = (&r2[..n], &r2[1..n + 1], &r2[2..n + 2]);
    let (ox, oy) = (&mut ox[..n], &mut oy[..n]);
    for x in 0..n {
        let (a, b, c) = (a[x] as i32, b[x] as i32, c[x] as i32);
        let (d, f) = (d[x] as i32, f[x] as i32);
        let (g, hh, i) = (g[x] as i32, hh[x] as i32, i[x] as i32);
        ox[x] = ((c - a) + 2 * (f - d) + (i - g)) as f32 * 0.125;
        oy[x] = ((g - a) + 2 * (hh - b) + (i - c)) as f32 * 0.125;
    }
}

const FORSTNER_RADIUS: usize = 5;

/// Gaussian window weights (sigma = 0.6 r) of the Förstner refinement, row-major (2r+1)².
fn forstner_weights(r: usize) -> Vec<f64> {
    let sigma2 = (r as f64 * 0.6).powi(2);
    let side = 2 * r + 1;
    (0..side * side)
        .map(|i| {
            let (dx, dy) = ((i % side) as f64 - r as f64, (i / side) as f64 - r as f64);
            (-(dx * dx + dy * dy) / (2.0 * sigma2)).exp()
        })
        .collect()
}

/// Förstner / cornerSubPix refinement: q = (Σ w g gᵀ)⁻¹ Σ w g gᵀ p over a (2r+1)² window,
/// iterated on the window centre. Returns `None` when the tensor is singular or the point moves
/// more than one pixel (not a corner).
fn forstner_refine(
    img: &ImageView<'_>,
    ix: usize,
    iy: usize,
    weights: &[f64],
) -> Option<(f32, f32)> {
    let side = (weights.len() as f64).sqrt() as usize;
    let r = side / 2;
    let (w, h) = (img.width(), img.height());
    if ix < r + 1 || iy < r + 1 || ix + r + 1 >= w || iy + r + 1 >= h {
        return None;
    }
    let (mut a, mut b, mut c, mut bx, mut by) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
    for y in iy - r..=iy + r {
        for x in ix - r..=ix + r {
            let (dx, dy) = (x as f64 - ix as f64, y as f64 - iy as f64);
            let wgt = weights[(y + r - iy) * side + (x + r - ix)];
            // Interior pixels (checked above), so the gradients are those of `sobel_into`.
            let (gu, gv) = sobel_at(img, x, y);
            let (u, v) = (gu as f64, gv as f64);
            let (uu, vv, uv) = (wgt * u * u, wgt * v * v, wgt * u * v);
            a += uu;
            b += uv;
            c += vv;
            bx += uu * dx + uv * dy;
            by += uv * dx + vv * dy;
        }
    }
    let det = a * c - b * b;
    if det.abs() < 1e-9 * (a + c).powi(2).max(1e-30) {
        return None;
    }
    let qx = (c * bx - b * by) / det;
    let qy = (a * by - b * bx) / det;
    if qx.abs() > 1.0 || qy.abs() > 1.0 {
        return None;
    }
    Some(((ix as f64 + qx) as f32, (iy as f64 + qy) as f32))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bucket_axes_give_the_bucket_of_every_pixel() {
        for (size, w, h) in [
            (0, 9, 7),
            (1, 5, 4),
            (50, 1226, 370),
            (90, 1392, 1040),
            (64, 64, 65),
        ] {
            let b = Buckets::new(size, w, h);
            let (mut cols, mut rows) = (Vec::new(), Vec::new());
            b.fill_axes(w, h, &mut cols, &mut rows);
            assert_eq!((cols.len(), rows.len()), (w, h));
            for (y, row) in rows.iter().enumerate() {
                for (x, col) in cols.iter().enumerate() {
                    let got = (row + col) as usize;
                    assert_eq!(got, b.of(x as f32, y as f32), "size {size}, ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn key_sort_gives_the_comparison_order() {
        // Few distinct responses (many ties, settled by row then column), and one list with
        // a non-positive response that must take the comparison sort.
        let mut rng = crate::base::rng::SplitMix64::new(11);
        let mut next = move |n: u64| rng.below(n as usize) as u32;
        let (w, h) = (640u32, 200u32);
        for negative in [false, true] {
            let mut corners: Vec<Corner> = (0..3000)
                .map(|_| {
                    let (ix, iy) = (next(w as u64), next(h as u64));
                    Corner {
                        ix,
                        iy,
                        x: ix as f32,
                        y: iy as f32,
                        response: 1.0 + next(40) as f32 * 0.25,
                    }
                })
                .collect();
            if negative {
                corners[17].response = -3.0;
            }
            let mut want = corners.clone();
            want.sort_unstable_by(strongest_first);
            let mut keys = Vec::new();
            sort_strongest_first(&mut corners, &mut keys, w as usize);
            assert_eq!(corners, want, "negative: {negative}");
        }
    }
    use crate::base::image::GrayImage;

    /// Anti-aliased checkerboard with squares of `s` px and the grid origin at (ox, oy).
    fn checkerboard(w: usize, h: usize, s: f64, ox: f64, oy: f64) -> GrayImage {
        let mut img = GrayImage::new(w, h);
        let n = 8;
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..n {
                    for sx in 0..n {
                        let px = x as f64 - 0.5 + (sx as f64 + 0.5) / n as f64 - ox;
                        let py = y as f64 - 0.5 + (sy as f64 + 0.5) / n as f64 - oy;
                        let c = ((px / s).floor() as i64 + (py / s).floor() as i64).rem_euclid(2);
                        acc += if c == 0 { 40.0 } else { 210.0 };
                    }
                }
                img.set(x, y, (acc / (n * n) as f64).round() as u8);
            }
        }
        img
    }

    /// A `w` x `h` image of hashed pixel indices (Knuth's multiplier, shifted right by `shift`):
    /// texture with no structure.
    fn hashed(w: usize, h: usize, shift: u32) -> GrayImage {
        let mut img = GrayImage::new(w, h);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = ((i * 2654435761) >> shift) as u8;
        }
        img
    }

    #[test]
    fn finds_checkerboard_corners_subpixel() {
        let (s, ox, oy) = (16.0, 4.3, 7.7);
        let img = checkerboard(160, 120, s, ox, oy);
        let params = HarrisParams {
            bucket_size: Some(0),
            max_corners: 200,
            ..Default::default()
        };
        let corners = harris_corners(&img.view().unwrap(), &params).unwrap();
        let mut matched = 0;
        let mut worst: f32 = 0.0;
        for i in 1..9 {
            for j in 1..7 {
                let (tx, ty) = ((ox + i as f64 * s) as f32, (oy + j as f64 * s) as f32);
                if tx < 10.0 || ty < 10.0 || tx > 150.0 || ty > 110.0 {
                    continue;
                }
                let best = corners
                    .iter()
                    .map(|c| ((c.x - tx).powi(2) + (c.y - ty).powi(2)).sqrt())
                    .fold(f32::MAX, f32::min);
                worst = worst.max(best);
                matched += 1;
            }
        }
        assert!(matched >= 30, "only {matched} inner corners checked");
        // Measured: worst error about 0.02 px; the requirement is 0.1 px.
        assert!(worst < 0.1, "worst corner error {worst} px");
    }

    #[test]
    fn half_resolution_maps_corners_back() {
        let (sq, ox, oy) = (16.0, 4.3, 7.7);
        let img = checkerboard(160, 120, sq, ox, oy);
        let params = HarrisParams {
            bucket_size: Some(0),
            max_corners: 200,
            half_resolution: true,
            ..Default::default()
        };
        let corners = harris_corners(&img.view().unwrap(), &params).unwrap();
        assert!(corners.len() >= 20, "{}", corners.len());
        // Every anchor lies within ~1 px of a true grid corner (the anchor need not be exact:
        // matching refines the anchor pixel's correspondence, not the corner).
        for c in &corners {
            let (gx, gy) = ((c.ix as f64 - ox) / sq, (c.iy as f64 - oy) / sq);
            let d = ((gx - gx.round()).abs().max((gy - gy.round()).abs())) * sq;
            assert!(
                d <= 1.6,
                "anchor ({}, {}) is {d} px from a grid corner",
                c.ix,
                c.iy
            );
        }
    }

    #[test]
    fn flat_image_has_no_corners() {
        let img = GrayImage::from_vec(vec![128; 64 * 64], 64, 64).unwrap();
        assert!(
            harris_corners(&img.view().unwrap(), &HarrisParams::default())
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn bucketing_limits_per_cell() {
        let img = checkerboard(200, 200, 8.0, 0.0, 0.0);
        let params = HarrisParams {
            bucket_size: Some(50),
            max_per_bucket: 2,
            ..Default::default()
        };
        let corners = harris_corners(&img.view().unwrap(), &params).unwrap();
        let mut counts = std::collections::HashMap::new();
        for c in &corners {
            *counts.entry((c.ix / 50, c.iy / 50)).or_insert(0) += 1;
        }
        assert!(counts.values().all(|&n| n <= 2));
        assert!(counts.len() >= 12, "corners should spread over the buckets");
    }

    #[test]
    fn rejects_bad_params() {
        assert!(HarrisDetector::new(HarrisParams {
            k: 0.0,
            ..Default::default()
        })
        .is_err());
        assert!(HarrisDetector::new(HarrisParams {
            max_corners: 0,
            ..Default::default()
        })
        .is_err());
    }

    #[test]
    fn sobel_into_is_the_3x3_sobel_with_a_zero_border() {
        let (w, h) = (23usize, 9usize);
        let img = hashed(w, h, 13);
        let v = img.view().unwrap();
        let (mut gx, mut gy) = (ImageF32::default(), ImageF32::default());
        sobel_into(&v, &mut gx, &mut gy);
        let p = |x: usize, y: usize| v.get(x, y) as f32;
        for y in 0..h {
            for x in 0..w {
                let (ex, ey) = if x == 0 || y == 0 || x + 1 == w || y + 1 == h {
                    (0.0, 0.0)
                } else {
                    (
                        (p(x + 1, y - 1) - p(x - 1, y - 1)
                            + 2.0 * (p(x + 1, y) - p(x - 1, y))
                            + p(x + 1, y + 1)
                            - p(x - 1, y + 1))
                            / 8.0,
                        (p(x - 1, y + 1) - p(x - 1, y - 1)
                            + 2.0 * (p(x, y + 1) - p(x, y - 1))
                            + p(x + 1, y + 1)
                            - p(x + 1, y - 1))
                            / 8.0,
                    )
                };
                assert_eq!((gx.get(x, y), gy.get(x, y)), (ex, ey), "({x}, {y})");
            }
        }
    }

    #[test]
    fn fused_and_baseline_tensor_builds_agree() {
        // The dispatched kernel (AVX2 + FMA on this machine) against the baseline build of the
        // same code (software fmaf there): mul_add is correctly rounded on both, so the
        // responses are equal bit for bit.
        let (w, h) = (131usize, 41usize);
        let img = hashed(w, h, 9);
        let v = img.view().unwrap();
        let kernel = crate::features::preprocess::gaussian_kernel(1.3);
        let (mut a, mut b) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
        let mut s1 = (Vec::new(), Vec::new(), Vec::new());
        let mut s2 = (Vec::new(), Vec::new(), Vec::new());
        tensor_response(
            &v,
            &kernel,
            0.04,
            0,
            (&mut s1.0, &mut s1.1, &mut s1.2),
            &mut a,
        );
        tensor_response_impl(
            &v,
            &kernel,
            0.04,
            0,
            (&mut s2.0, &mut s2.1, &mut s2.2),
            &mut b,
        );
        assert!(a.iter().any(|&r| r != 0.0));
        assert_eq!(a, b);
    }

    #[test]
    fn banded_response_on_a_pool_equals_the_single_thread_one() {
        let (w, h) = (173usize, 97usize);
        let mut img = crate::base::image::GrayImage::new(w, h);
        let mut seed = 3u64;
        for v in img.data.iter_mut() {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            *v = (seed >> 56) as u8;
        }
        let v = img.view().unwrap();
        let mut one = HarrisDetector::new(HarrisParams::default()).unwrap();
        let c1 = one.detect(&v);
        for threads in [2, 3] {
            let pool = crate::base::par::Workers::new(threads).unwrap();
            let mut many = HarrisDetector::new(HarrisParams::default()).unwrap();
            let mut c2 = Vec::new();
            many.detect_into_in(Some(&pool), &v, &mut c2);
            assert_eq!(
                one.response().data,
                many.response().data,
                "{threads} threads"
            );
            assert_eq!(c1, c2);
        }
    }
}
