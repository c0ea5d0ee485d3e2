//! Image containers: a borrowed 8-bit view (`ImageView`) that kernels read, and one owned
//! container generic over the pixel type (`Image<T>`, with `GrayImage = Image<u8>` and
//! `ImageF32 = Image<f32>`) that kernels write into and stages reuse.
//! Pixel (x, y) is the centre of the pixel in column x, row y; (0, 0) is the top-left pixel.

use crate::base::error::{Error, Result};

/// A borrowed, row-major 8-bit grey image (rows may be padded: `stride >= width`).
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
}

impl<'a> ImageView<'a> {
    /// Wraps a tightly packed buffer; fails if its length is not `width * height` or it is empty.
    pub fn new(data: &'a [u8], width: usize, height: usize) -> Result<Self> {
        Self::with_stride(data, width, height, width)
    }

    /// Wraps a buffer whose rows start every `stride` bytes.
    pub fn with_stride(data: &'a [u8], width: usize, height: usize, stride: usize) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::InvalidImage(format!(
                "image is empty ({width}x{height})"
            )));
        }
        if stride < width {
            return Err(Error::InvalidImage(format!(
                "stride {stride} < width {width}"
            )));
        }
        let needed = stride
            .checked_mul(height - 1)
            .and_then(|v| v.checked_add(width))
            .ok_or_else(|| Error::InvalidImage("image dimensions overflow".into()))?;
        if data.len() < needed {
            return Err(Error::InvalidImage(format!(
                "buffer of {} bytes is too small for {width}x{height} (stride {stride})",
                data.len()
            )));
        }
        Ok(Self {
            data,
            width,
            height,
            stride,
        })
    }

    /// Width (px).
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height (px).
    pub fn height(&self) -> usize {
        self.height
    }
    /// Bytes from one row to the next.
    pub fn stride(&self) -> usize {
        self.stride
    }
    /// The whole underlying buffer.
    pub fn raw(&self) -> &'a [u8] {
        self.data
    }
    /// Row `y` as a slice of `width` pixels. Panics only on an out-of-range row (a caller bug).
    #[inline]
    pub fn row(&self, y: usize) -> &'a [u8] {
        &self.data[y * self.stride..y * self.stride + self.width]
    }
    /// The pixel at column `x`, row `y` (panics outside the image).
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.stride + x]
    }
    /// Copies into a reusable packed image (no allocation once `dst` has the size).
    pub fn copy_into(&self, dst: &mut GrayImage) {
        let w = self.width;
        dst.resize(w, self.height);
        for (y, d) in dst.data.chunks_exact_mut(w.max(1)).enumerate() {
            d.copy_from_slice(self.row(y));
        }
    }
    /// Whether `other` holds the same pixels (same size, every row equal; stops at the
    /// first row that differs).
    pub fn same_pixels(&self, other: &GrayImage) -> bool {
        let w = self.width;
        other.width == w
            && other.height == self.height
            && other
                .data
                .chunks_exact(w.max(1))
                .enumerate()
                .all(|(y, r)| r == self.row(y))
    }
    /// Copies into an owned, tightly packed image.
    pub fn to_owned(&self) -> GrayImage {
        let mut data = Vec::with_capacity(self.width * self.height);
        for y in 0..self.height {
            data.extend_from_slice(self.row(y));
        }
        GrayImage {
            data,
            width: self.width,
            height: self.height,
        }
    }
}

/// A pixel type an [`Image`] can hold: `u8` (grey levels) or `f32` (gradients, responses,
/// filter outputs).
pub trait Pixel: Copy + Default + PartialEq + Send + Sync + std::fmt::Debug + 'static {}

impl Pixel for u8 {}
impl Pixel for f32 {}

/// An owned, tightly packed, row-major image of one channel. Kernels write into one and stages
/// reuse it from frame to frame ([`Image::resize`] keeps the allocation).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Image<T> {
    pub(crate) data: Vec<T>,
    pub(crate) width: usize,
    pub(crate) height: usize,
}

/// An owned 8-bit grey image.
pub type GrayImage = Image<u8>;

/// An owned f32 image, for gradients, responses and intermediate filters.
pub type ImageF32 = Image<f32>;

impl<T: Pixel> Image<T> {
    /// A zeroed (black) image of the given size.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            data: vec![T::default(); width * height],
            width,
            height,
        }
    }
    /// Width (px).
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height (px).
    pub fn height(&self) -> usize {
        self.height
    }
    /// The pixels, row-major, packed.
    pub fn as_slice(&self) -> &[T] {
        &self.data
    }
    /// The pixels, row-major, packed, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.data
    }
    /// The pixel buffer.
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }
    /// Resizes the buffer in place (contents unspecified), reusing its allocation.
    pub fn resize(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.data.resize(width * height, T::default());
    }
    /// The pixel at column `x`, row `y` (panics outside the image).
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> T {
        self.data[y * self.width + x]
    }
    /// Sets the pixel at column `x`, row `y` (panics outside the image).
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: T) {
        self.data[y * self.width + x] = v;
    }
}

impl Image<u8> {
    /// Takes ownership of a packed buffer, checking its length.
    pub fn from_vec(data: Vec<u8>, width: usize, height: usize) -> Result<Self> {
        ImageView::new(&data, width, height)?;
        Ok(Self {
            data,
            width,
            height,
        })
    }
    /// Borrowed view. An empty (0x0) image cannot be viewed and yields an error.
    pub fn view(&self) -> Result<ImageView<'_>> {
        ImageView::new(&self.data, self.width, self.height)
    }
}

/// Bilinear sample of an 8-bit image at sub-pixel (x, y); `None` outside the valid area
/// (the 2x2 neighbourhood must lie inside the image).
#[inline]
pub fn bilinear(img: &ImageView<'_>, x: f32, y: f32) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0) {
        return None;
    }
    let x0 = x as usize;
    let y0 = y as usize;
    if x0 + 1 >= img.width || y0 + 1 >= img.height {
        // Exactly on the last row/column is still fine.
        if x0 < img.width && y0 < img.height && x == x0 as f32 && y == y0 as f32 {
            return Some(img.get(x0, y0) as f32);
        }
        return None;
    }
    let fx = x - x0 as f32;
    let fy = y - y0 as f32;
    let r0 = &img.data[y0 * img.stride..];
    let r1 = &img.data[(y0 + 1) * img.stride..];
    let a = r0[x0] as f32 + fx * (r0[x0 + 1] as f32 - r0[x0] as f32);
    let b = r1[x0] as f32 + fx * (r1[x0 + 1] as f32 - r1[x0] as f32);
    Some(a + fy * (b - a))
}

/// Samples the (2r+1)² patch centred on sub-pixel (cx, cy) into `out` (row-major), r ≤ 20. A
/// translated patch shares one set of bilinear weights, so it is interpolated separably: along
/// each source row once, then between consecutive rows. Returns false when the patch (plus its
/// interpolation margin) leaves the image or r is too large.
pub fn sample_patch(img: &ImageView<'_>, cx: f32, cy: f32, r: usize, out: &mut Vec<f32>) -> bool {
    let (x0f, y0f) = ((cx - r as f32).floor(), (cy - r as f32).floor());
    if !(x0f >= 0.0 && y0f >= 0.0) || r > MAX_PATCH_RADIUS {
        return false;
    }
    let (x0, y0) = (x0f as usize, y0f as usize);
    let side = 2 * r + 1;
    if x0 + side >= img.width() || y0 + side >= img.height() {
        return false;
    }
    out.resize(side * side, 0.0);
    sample_rows(
        img,
        x0,
        y0,
        side,
        cx - r as f32 - x0f,
        cy - r as f32 - y0f,
        out,
    );
    true
}

/// Samples the (2r+1)² grid (cx + i·step, cy + j·step), i, j in -r..=r, bilinearly into `out`
/// (row-major): a patch zoomed by 1/step. The grid is separable, so the integer positions and
/// weights of its columns and rows are computed once and the bounds are checked once. Returns
/// false when the grid (plus its interpolation margin) leaves the image or r is too large.
pub fn sample_scaled_patch(
    img: &ImageView<'_>,
    cx: f32,
    cy: f32,
    r: usize,
    step: f32,
    out: &mut Vec<f32>,
) -> bool {
    if r > MAX_PATCH_RADIUS || !(step.is_finite() && step > 0.0) {
        return false;
    }
    let side = 2 * r + 1;
    let (x_min, y_min) = (cx - r as f32 * step, cy - r as f32 * step);
    // The last sample exactly as the loops below compute it (not cx + r·step, which may round
    // to the other side of a pixel boundary).
    let (x_last, y_last) = (
        x_min + (side - 1) as f32 * step,
        y_min + (side - 1) as f32 * step,
    );
    if !(x_min >= 0.0
        && y_min >= 0.0
        && x_last.floor() + 1.0 < img.width() as f32
        && y_last.floor() + 1.0 < img.height() as f32)
    {
        return false;
    }
    let (mut xi, mut fx) = ([0usize; PATCH_CAP], [0.0f32; PATCH_CAP]);
    for i in 0..side {
        let x = x_min + i as f32 * step;
        let xf = x.floor();
        xi[i] = xf as usize;
        fx[i] = x - xf;
    }
    out.resize(side * side, 0.0);
    #[cfg(target_arch = "x86_64")]
    {
        // The gathers read 4 bytes from each sampled column: they must stay inside the row.
        if xi[side - 1] + 3 < img.width() && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is present (checked just above), and every column the gathers
            // read (xi[i]..xi[i] + 4) is inside a row of the image (the condition above).
            unsafe { scaled_rows_avx2(img, &xi[..side], &fx[..side], y_min, step, out) };
            return true;
        }
    }
    scaled_rows(img, &xi[..side], &fx[..side], y_min, step, out);
    true
}

/// Samples the (2r+1)² grid (cx, cy) + M·(i, j), i, j in -r..=r, M = [[m0, m1], [m2, m3]],
/// bilinearly into `out` (row-major): a patch under an affine warp. The grid is convex, so
/// checking its four corners bounds every sample. Returns false when it (plus its
/// interpolation margin) leaves the image or r is too large.
pub fn sample_affine_patch(
    img: &ImageView<'_>,
    cx: f32,
    cy: f32,
    r: usize,
    m: [f32; 4],
    out: &mut Vec<f32>,
) -> bool {
    if r > MAX_PATCH_RADIUS || !m.iter().all(|v| v.is_finite()) {
        return false;
    }
    let rf = r as f32;
    let (w, h) = (img.width() as f32, img.height() as f32);
    for (i, j) in [(-rf, -rf), (rf, -rf), (-rf, rf), (rf, rf)] {
        let (x, y) = (cx + m[0] * i + m[1] * j, cy + m[2] * i + m[3] * j);
        // One pixel of slack beyond the corner covers the rounding of the samples between.
        if !(x >= 1.0 && y >= 1.0 && x + 2.0 < w && y + 2.0 < h) {
            return false;
        }
    }
    let side = 2 * r + 1;
    out.resize(side * side, 0.0);
    for (jj, o) in out.chunks_exact_mut(side).enumerate() {
        let j = jj as f32 - rf;
        let (x_row, y_row) = (cx + m[1] * j, cy + m[3] * j);
        for (ii, o) in o.iter_mut().enumerate() {
            let i = ii as f32 - rf;
            let (x, y) = (x_row + m[0] * i, y_row + m[2] * i);
            // Every sample is ≥ 1 (the corners were checked): truncation is the floor, and
            // is a single instruction where `floor` is a call on baseline x86_64.
            let (xi, yi) = (x as usize, y as usize);
            let (fx, fy) = (x - xi as f32, y - yi as f32);
            let k = yi * img.stride + xi;
            let (p00, p01) = (img.data[k] as f32, img.data[k + 1] as f32);
            let (p10, p11) = (
                img.data[k + img.stride] as f32,
                img.data[k + img.stride + 1] as f32,
            );
            let top = p00 + fx * (p01 - p00);
            let bot = p10 + fx * (p11 - p10);
            *o = top + fy * (bot - top);
        }
    }
    true
}

/// The rows of [`sample_scaled_patch`], one sample at a time: column i at `xi[i] + fx[i]`, row j
/// at `y_min + j·step`.
fn scaled_rows(
    img: &ImageView<'_>,
    xi: &[usize],
    fx: &[f32],
    y_min: f32,
    step: f32,
    out: &mut [f32],
) {
    for (j, o) in out.chunks_exact_mut(xi.len()).enumerate() {
        let y = y_min + j as f32 * step;
        let yf = y.floor();
        let fy = y - yf;
        let (a, b) = (img.row(yf as usize), img.row(yf as usize + 1));
        for ((o, &x), &f) in o.iter_mut().zip(xi).zip(fx) {
            let top = a[x] as f32 + f * (a[x + 1] as f32 - a[x] as f32);
            let bot = b[x] as f32 + f * (b[x + 1] as f32 - b[x] as f32);
            *o = top + fy * (bot - top);
        }
    }
}

/// The rows of [`sample_scaled_patch`] eight columns at a time: one 4-byte gather per source
/// row gives each column's pixel and its right neighbour. The same f32 operations in the same
/// order as the scalar loop (no fused multiply-add), so the same values.
///
/// # Safety
/// The CPU must support AVX2, `xi` and `fx` must have the same length `side` (at most
/// `PATCH_CAP`), `xi[i] + 3 < img.width()` for every column, and every row the grid reaches
/// (and the one below it) must be inside the image, as `sample_scaled_patch` checks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn scaled_rows_avx2(
    img: &ImageView<'_>,
    xi: &[usize],
    fx: &[f32],
    y_min: f32,
    step: f32,
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    let side = xi.len();
    let groups = side.div_ceil(8);
    // Columns past the patch repeat its first column (read, never stored).
    let (mut idx, mut frac) = (
        [[xi[0] as i32; 8]; PATCH_CAP.div_ceil(8)],
        [[0.0f32; 8]; PATCH_CAP.div_ceil(8)],
    );
    for i in 0..side {
        idx[i / 8][i % 8] = xi[i] as i32;
        frac[i / 8][i % 8] = fx[i];
    }
    let ff = _mm256_set1_epi32(0xff);
    for (j, o) in out.chunks_exact_mut(side).enumerate() {
        let y = y_min + j as f32 * step;
        let yf = y.floor();
        let fy = _mm256_set1_ps(y - yf);
        let (a, b) = (img.row(yf as usize), img.row(yf as usize + 1));
        for g in 0..groups {
            // SAFETY: idx[g], frac[g] are 8 lanes each.
            let (vi, f) = unsafe {
                (
                    _mm256_loadu_si256(idx[g].as_ptr().cast()),
                    _mm256_loadu_ps(frac[g].as_ptr()),
                )
            };
            // SAFETY: every lane's column c has c + 3 < width = a.len() = b.len().
            let (ga, gb) = unsafe {
                (
                    _mm256_i32gather_epi32::<1>(a.as_ptr().cast(), vi),
                    _mm256_i32gather_epi32::<1>(b.as_ptr().cast(), vi),
                )
            };
            let px = |v: __m256i| _mm256_cvtepi32_ps(_mm256_and_si256(v, ff));
            let (a0, a1) = (px(ga), px(_mm256_srli_epi32::<8>(ga)));
            let (b0, b1) = (px(gb), px(_mm256_srli_epi32::<8>(gb)));
            let top = _mm256_add_ps(a0, _mm256_mul_ps(f, _mm256_sub_ps(a1, a0)));
            let bot = _mm256_add_ps(b0, _mm256_mul_ps(f, _mm256_sub_ps(b1, b0)));
            let v = _mm256_add_ps(top, _mm256_mul_ps(fy, _mm256_sub_ps(bot, top)));
            let mut lanes = [0.0f32; 8];
            // SAFETY: `lanes` is 8 f32.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), v) };
            let n = (side - 8 * g).min(8);
            o[8 * g..8 * g + n].copy_from_slice(&lanes[..n]);
        }
    }
}

/// Largest patch radius [`sample_patch`] serves (its row buffers live on the stack).
pub const MAX_PATCH_RADIUS: usize = 20;

const PATCH_CAP: usize = 2 * MAX_PATCH_RADIUS + 1;

/// h[i] = a[i] + fx (a[i+1] - a[i]): one source row interpolated at the patch's x offset.
#[inline(always)]
fn along_row(a: &[u8], fx: f32, h: &mut [f32]) {
    for ((h, &p), &q) in h.iter_mut().zip(a).zip(&a[1..]) {
        let p = p as f32;
        *h = p + fx * (q as f32 - p);
    }
}

crate::base::simd::avx2_dispatch! {
    fn sample_rows(img: &ImageView<'_>, x0: usize, y0: usize, side: usize, fx: f32, fy: f32, out: &mut [f32]) -> () => sample_rows_impl
}

#[inline(always)]
fn sample_rows_impl(
    img: &ImageView<'_>,
    x0: usize,
    y0: usize,
    side: usize,
    fx: f32,
    fy: f32,
    out: &mut [f32],
) {
    if side < NARROW {
        sample_rows_narrow(img, x0, y0, side, fx, fy, out);
    } else {
        sample_rows_wide(img, x0, y0, side, fx, fy, out);
    }
}

/// [`sample_rows_impl`] for any side up to `PATCH_CAP`.
#[inline(always)]
fn sample_rows_wide(
    img: &ImageView<'_>,
    x0: usize,
    y0: usize,
    side: usize,
    fx: f32,
    fy: f32,
    out: &mut [f32],
) {
    let (mut prev, mut next) = ([0.0f32; PATCH_CAP], [0.0f32; PATCH_CAP]);
    along_row(&img.row(y0)[x0..x0 + side + 1], fx, &mut prev[..side]);
    for (dy, o) in out.chunks_exact_mut(side).enumerate() {
        along_row(
            &img.row(y0 + dy + 1)[x0..x0 + side + 1],
            fx,
            &mut next[..side],
        );
        for ((o, &p), &q) in o.iter_mut().zip(&prev[..side]).zip(&next[..side]) {
            *o = p + fy * (q - p);
        }
        std::mem::swap(&mut prev, &mut next);
    }
}

/// Lanes of [`sample_rows_narrow`]: patches narrower than this (LK's 11 and 13 px) are
/// interpolated as whole fixed-size rows, with no loop tails.
const NARROW: usize = 16;

/// [`sample_rows_impl`] for `side < NARROW`: every row is NARROW lanes of the same arithmetic
/// (the lanes past `side` are computed and dropped), which the compiler turns into a few whole
/// vector operations.
#[inline(always)]
fn sample_rows_narrow(
    img: &ImageView<'_>,
    x0: usize,
    y0: usize,
    side: usize,
    fx: f32,
    fy: f32,
    out: &mut [f32],
) {
    let (mut prev, mut next) = ([0.0f32; NARROW], [0.0f32; NARROW]);
    along_narrow(&img.row(y0)[x0..], side, fx, &mut prev);
    for dy in 0..side.min(out.len() / side.max(1)) {
        along_narrow(&img.row(y0 + dy + 1)[x0..], side, fx, &mut next);
        // Whole rows where they fit: the lanes past `side` land on the next output row, which
        // is written after it. The last rows take `side` lanes.
        let o = dy * side;
        match out.get_mut(o..o + NARROW) {
            Some(dst) => {
                for i in 0..NARROW {
                    dst[i] = prev[i] + fy * (next[i] - prev[i]);
                }
            }
            None => {
                for (i, d) in out[o..o + side].iter_mut().enumerate() {
                    *d = prev[i] + fy * (next[i] - prev[i]);
                }
            }
        }
        std::mem::swap(&mut prev, &mut next);
    }
}

/// [`along_row`] over NARROW lanes of `src` (which holds at least side + 1 pixels): read in
/// place when the row has NARROW + 1 pixels left, else from a zero-padded copy.
#[inline(always)]
fn along_narrow(src: &[u8], side: usize, fx: f32, h: &mut [f32; NARROW]) {
    let mut buf = [0u8; NARROW + 1];
    let a = match src.first_chunk::<{ NARROW + 1 }>() {
        Some(a) => a,
        None => {
            let n = (side + 1).min(src.len());
            buf[..n].copy_from_slice(&src[..n]);
            &buf
        }
    };
    for i in 0..NARROW {
        let p = a[i] as f32;
        h[i] = p + fx * (a[i + 1] as f32 - p);
    }
}

/// Converts an interleaved HxWxC (C = 3 or 4) u8 buffer to grey (ITU-R BT.601 luma).
pub fn rgb_to_gray(data: &[u8], width: usize, height: usize, channels: usize) -> Result<GrayImage> {
    if channels != 3 && channels != 4 {
        return Err(Error::InvalidImage(format!(
            "expected 3 or 4 channels, got {channels}"
        )));
    }
    if data.len() != width * height * channels || width == 0 || height == 0 {
        return Err(Error::InvalidImage(format!(
            "buffer of {} bytes does not match {width}x{height}x{channels}",
            data.len()
        )));
    }
    let out = data
        .chunks_exact(channels)
        .map(|p| ((299 * p[0] as u32 + 587 * p[1] as u32 + 114 * p[2] as u32 + 500) / 1000) as u8)
        .collect();
    GrayImage::from_vec(out, width, height)
}

/// Reads a PNG, PGM, JPEG or TIFF file as an 8-bit grey image (colour is converted to grey,
/// 16-bit images are scaled to 8 bits).
pub fn load_gray(path: &std::path::Path) -> Result<GrayImage> {
    // 4 bytes a pixel of the size bound: 1 GiB by default, more when the bound is raised.
    let max_pixels = crate::base::limits::max_pixels()? as u64;
    let max_bytes = crate::base::file::MAX_IMAGE_BYTES.max(max_pixels.saturating_mul(4));
    let bytes = crate::base::file::read_bounded(path, max_bytes)?;
    decode_gray(&bytes).map_err(|reason| Error::ImageDecode {
        path: path.to_path_buf(),
        reason,
    })
}

/// An encoded image (PNG, PNM, JPEG, TIFF; the format from its first bytes) as 8-bit grey,
/// converted as [`load_gray`] does.
/// The decoder may allocate 2 bytes a pixel of the size bound (512 MiB by default), so a
/// compressed bomb fails inside the decoder, and a raised bound raises it alike.
pub fn decode_gray(bytes: &[u8]) -> std::result::Result<GrayImage, String> {
    let max_pixels = crate::base::limits::max_pixels().map_err(|e| e.to_string())?;
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| e.to_string())?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some((max_pixels as u64).saturating_mul(2));
    reader.limits(limits);
    let img = reader.decode().map_err(|e| e.to_string())?;
    let g = img.into_luma8();
    let (w, h) = (g.width() as usize, g.height() as usize);
    GrayImage::from_vec(g.into_raw(), w, h).map_err(|e| e.to_string())
}

/// Writes an 8-bit grey image as PNG (or PGM if the extension says so).
pub fn save_gray(img: &GrayImage, path: &std::path::Path) -> Result<()> {
    let buf = image::GrayImage::from_raw(img.width as u32, img.height as u32, img.data.clone())
        .ok_or_else(|| Error::InvalidImage("buffer does not match its size".into()))?;
    buf.save(path).map_err(|e| Error::ImageDecode {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sixteen_bit_png_and_jpeg_read_as_8_bit() {
        let dir = std::env::temp_dir().join(format!("stereovo-img-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // 16-bit: 257 v (the full range) reads back as v.
        let wide: Vec<u16> = (0..64u16).map(|v| v * 4 * 257).collect();
        let p16 = dir.join("g16.png");
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(8, 8, wide)
            .unwrap()
            .save(&p16)
            .unwrap();
        let g = load_gray(&p16).unwrap();
        assert_eq!(g.data, (0..64u8).map(|v| v * 4).collect::<Vec<_>>());
        // JPEG is lossy: a smooth gradient comes back within a few grey levels.
        let grad = GrayImage::from_vec((0..64 * 64).map(|i| (i % 64 * 4) as u8).collect(), 64, 64)
            .unwrap();
        let pj = dir.join("g.jpg");
        save_gray(&grad, &pj).unwrap();
        let back = load_gray(&pj).unwrap();
        let worst = grad
            .data
            .iter()
            .zip(&back.data)
            .map(|(a, b)| a.abs_diff(*b))
            .max()
            .unwrap();
        assert!(worst <= 8, "{worst}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn view_rejects_bad_shapes() {
        assert!(ImageView::new(&[], 0, 0).is_err());
        assert!(ImageView::new(&[0; 5], 2, 3).is_err());
        assert!(ImageView::with_stride(&[0; 12], 4, 3, 3).is_err());
        assert!(ImageView::new(&[0; 6], 2, 3).is_ok());
    }

    #[test]
    fn narrow_rows_equal_the_wide_rows() {
        // LK's patches (side < 16) take the fixed-width path: the same arithmetic as the
        // general one, so equal bits; near the right border it reads a padded copy.
        let (w, h) = (40usize, 30usize);
        let data: Vec<u8> = (0..w * h).map(|i| ((i * 2654435761) >> 11) as u8).collect();
        let img = GrayImage::from_vec(data, w, h).unwrap();
        let v = img.view().unwrap();
        for side in [1usize, 3, 11, 13, 15] {
            for (x0, y0) in [(0, 0), (5, 7), (w - side - 1, h - side - 1)] {
                let (fx, fy) = (0.3125f32, 0.7);
                let (mut a, mut b) = (vec![0.0; side * side], vec![0.0; side * side]);
                sample_rows_narrow(&v, x0, y0, side, fx, fy, &mut a);
                sample_rows_wide(&v, x0, y0, side, fx, fy, &mut b);
                assert_eq!(a, b, "side {side} at ({x0}, {y0})");
            }
        }
    }

    #[test]
    fn sample_patch_matches_bilinear() {
        let data: Vec<u8> = (0..400u32).map(|i| ((i * 37) % 251) as u8).collect();
        let img = GrayImage::from_vec(data, 20, 20).unwrap();
        let v = img.view().unwrap();
        let mut out = Vec::new();
        assert!(sample_patch(&v, 9.3, 8.7, 3, &mut out));
        let mut k = 0;
        for dy in -3..=3 {
            for dx in -3..=3 {
                let b = bilinear(&v, 9.3 + dx as f32, 8.7 + dy as f32).unwrap();
                assert!((out[k] - b).abs() < 1e-3, "{} vs {b}", out[k]);
                k += 1;
            }
        }
        assert!(!sample_patch(&v, 2.5, 10.0, 3, &mut out));
        assert!(!sample_patch(&v, 16.5, 10.0, 3, &mut out));
    }

    #[test]
    fn scaled_patch_matches_bilinear() {
        let data: Vec<u8> = (0..400u32).map(|i| ((i * 37) % 251) as u8).collect();
        let img = GrayImage::from_vec(data, 20, 20).unwrap();
        let v = img.view().unwrap();
        let mut out = Vec::new();
        let step = 0.8;
        assert!(sample_scaled_patch(&v, 9.3, 8.7, 4, step, &mut out));
        let mut k = 0;
        for dy in -4..=4 {
            for dx in -4..=4 {
                let (x, y) = (9.3 + dx as f32 * step, 8.7 + dy as f32 * step);
                let b = bilinear(&v, x, y).unwrap();
                assert!((out[k] - b).abs() < 1e-3, "({x}, {y}): {} vs {b}", out[k]);
                k += 1;
            }
        }
        // The grid plus its interpolation margin must fit.
        assert!(!sample_scaled_patch(&v, 3.0, 10.0, 4, step, &mut out));
        assert!(!sample_scaled_patch(&v, 16.0, 10.0, 4, step, &mut out));
        assert!(!sample_scaled_patch(&v, 9.0, 9.0, 4, f32::NAN, &mut out));
    }

    #[test]
    fn scaled_patch_gathers_equal_the_scalar_rows() {
        // A padded view (stride > width), so that rows are found through the stride.
        let (w, h, stride) = (40usize, 30usize, 47usize);
        let data: Vec<u8> = (0..stride * h)
            .map(|i| ((i * 73 + i / 7) % 253) as u8)
            .collect();
        let v = ImageView::with_stride(&data, w, h, stride).unwrap();
        let (mut fast, mut slow) = (Vec::new(), Vec::new());
        let mut compared = 0;
        for r in 1..=8usize {
            for step in [0.55f32, 0.8, 0.97, 1.0, 1.03, 1.3, 1.6] {
                for (cx, cy) in [(19.3f32, 14.6f32), (20.0, 15.0), (w as f32 - 3.5, 14.2)] {
                    if !sample_scaled_patch(&v, cx, cy, r, step, &mut fast) {
                        continue;
                    }
                    let side = 2 * r + 1;
                    let (x_min, y_min) = (cx - r as f32 * step, cy - r as f32 * step);
                    let xs: Vec<f32> = (0..side).map(|i| x_min + i as f32 * step).collect();
                    let xi: Vec<usize> = xs.iter().map(|x| x.floor() as usize).collect();
                    let fx: Vec<f32> = xs.iter().map(|x| x - x.floor()).collect();
                    slow.clear();
                    slow.resize(side * side, 0.0);
                    scaled_rows(&v, &xi, &fx, y_min, step, &mut slow);
                    assert_eq!(fast, slow, "r {r}, step {step}, at ({cx}, {cy})");
                    compared += 1;
                }
            }
        }
        // Most grids fit; the ones at the right edge take the scalar rows.
        assert!(compared > 80, "{compared}");
    }

    #[test]
    fn bilinear_interpolates_and_bounds() {
        let img = GrayImage::from_vec(vec![0, 10, 20, 30], 2, 2).unwrap();
        let v = img.view().unwrap();
        assert_eq!(bilinear(&v, 0.5, 0.5), Some(15.0));
        assert_eq!(bilinear(&v, 1.0, 1.0), Some(30.0));
        assert_eq!(bilinear(&v, 1.5, 0.0), None);
        assert_eq!(bilinear(&v, -0.1, 0.0), None);
    }
}
