//! The Harris response (Harris & Stephens 1988): 3x3 Sobel gradients, the Gaussian-weighted
//! structure tensor M and det(M) - k trace(M)², a row at a time in a ring of rows, with the
//! AVX2 + FMA build chosen at run time (`crate::base::simd`).

use crate::base::image::{ImageF32, ImageView};

/// Longest Gaussian kernel: sigma <= 10 gives 2·30 + 1 taps.
pub(super) const MAX_TAPS: usize = 64;

crate::base::simd::avx2_dispatch! {
    /// Gaussian-weighted structure tensor and Harris response from the gradients into `out`
    /// (det - k trace²), borders replicated: `out` holds whole rows from row `y0` on.
    /// `ring` and `vrow` are scratch space. The Gaussian taps are fused multiply-adds (see
    /// [`crate::base::simd`]).
    pub(super) fn tensor_response(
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
pub(super) fn tensor_response_impl(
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
pub(super) fn horizontal_response(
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
pub(super) fn sobel_row_full(img: &ImageView<'_>, y: usize, ox: &mut [f32], oy: &mut [f32]) {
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
pub(super) fn sobel_at(img: &ImageView<'_>, x: usize, y: usize) -> (f32, f32) {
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
    pub(super) fn sobel_row(img: &ImageView<'_>, y: usize, ox: &mut [f32], oy: &mut [f32]) -> () => sobel_row_full
}

/// Interior of one Sobel row: `ox[i]`, `oy[i]` are the gradients at column i + 1.
#[inline(always)]
pub(super) fn sobel_row_impl(r0: &[u8], r1: &[u8], r2: &[u8], ox: &mut [f32], oy: &mut [f32]) {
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
