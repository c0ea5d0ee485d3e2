//! Harris corners (Harris & Stephens 1988): 3x3 Sobel gradients, Gaussian-weighted structure
//! tensor M, response det(M) - k trace(M)^2, non-maximum suppression, spatial bucketing so that
//! corners spread over the image, Förstner sub-pixel refinement (the point minimising the sum of
//! squared distances to the edge lines through the window, as cv2.cornerSubPix does), top-N.

//!
//! The files: the detector and its parameters here, the gradients and the response in
//! `response`, the suppression, the bucket grid and the corner order in `select`, the
//! sub-pixel step in `subpixel`.

mod response;
mod select;
mod subpixel;
#[cfg(test)]
mod tests;

use crate::base::error::{Error, Result};
use crate::base::image::{ImageF32, ImageView};
use crate::base::par::Workers;
use crate::base::range::{check_fields, field, FieldRange, Range};
use crate::features::preprocess::gaussian_kernel_truncated;
use documented::DocumentedFields;
pub use response::sobel_into;
use response::tensor_response;
pub(crate) use select::Buckets;
use select::{nms_rows, sort_strongest_first};
use serde::{Deserialize, Serialize};
use subpixel::{forstner_refine, forstner_weights, FORSTNER_RADIUS};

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
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field("harris.k", Range::open(0.0, 0.25), ""),
        field("harris.sigma", Range::above(0.0, 10.0), "px"),
        field("harris.truncate", Range::above(0.0, 3.0), "sigmas"),
        field("harris.nms_radius", Range::int(0, 64), "px"),
        field("harris.quality", Range::below(0.0, 1.0), ""),
        field(
            "harris.bucket_size",
            Range::int(0, 65_536),
            "px; unset derives it, 0 is no bucketing",
        ),
        field(
            "harris.buckets",
            Range::int(0, 1_000_000),
            "at least 1 when bucket_size is unset",
        ),
        field(
            "harris.max_per_bucket",
            Range::int(0, 10_000),
            "at least 1 when bucketing",
        ),
        field(
            "harris.max_corners",
            Range::int(1, 200_000),
            "bounds a frame's work",
        ),
        field("harris.border", Range::int(0, 512), "px"),
        field("harris.subpixel", Range::Bool, ""),
        field("harris.half_resolution", Range::Bool, ""),
    ];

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

    /// Checks every field against its range (and the fields against each other); the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)?;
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

/// One-shot corner detection with fresh buffers.
pub fn harris_corners(img: &ImageView<'_>, params: &HarrisParams) -> Result<Vec<Corner>> {
    Ok(HarrisDetector::new(*params)?.detect(img))
}
