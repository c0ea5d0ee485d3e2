//! Optional pre-processing from the paper: histogram equalisation and Gaussian denoising,
//! plus the separable Gaussian filter that Harris also uses for its structure tensor.

use crate::base::error::{Error, Result};
use crate::base::image::{GrayImage, ImageF32, ImageView};
use crate::base::range::{check_fields, field, FieldRange, Range};
use documented::DocumentedFields;
use serde::{Deserialize, Serialize};

/// Normalised 1-D Gaussian kernel with radius ceil(3 sigma) (at least 1).
pub fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    gaussian_kernel_truncated(sigma, 3.0)
}

/// Normalised 1-D Gaussian kernel cut at `truncate` sigmas: radius ceil(truncate sigma), at
/// least 1.
pub fn gaussian_kernel_truncated(sigma: f32, truncate: f32) -> Vec<f32> {
    let r = ((truncate * sigma).ceil() as usize).max(1);
    let mut k: Vec<f32> = (0..=2 * r)
        .map(|i| {
            let d = i as f32 - r as f32;
            (-0.5 * d * d / (sigma * sigma)).exp()
        })
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    k
}

crate::base::simd::avx2_dispatch! {
    /// Separable convolution of an f32 image with the same symmetric kernel along y then x,
    /// with border replication. `tmp` is scratch space; `out` is resized to the input's size.
    pub fn separable_filter_into(src: &ImageF32, kernel: &[f32], tmp: &mut ImageF32, out: &mut ImageF32) -> () => separable_filter_impl
}

#[inline(always)]
fn separable_filter_impl(src: &ImageF32, kernel: &[f32], tmp: &mut ImageF32, out: &mut ImageF32) {
    let (w, h) = (src.width, src.height);
    let r = kernel.len() / 2;
    tmp.resize(w, h);
    out.resize(w, h);
    // Vertical pass, register-blocked over BLK columns; taps summed in kernel order.
    const BLK: usize = 16;
    for y in 0..h {
        let dst = &mut tmp.data[y * w..(y + 1) * w];
        let rows: [usize; 32] = {
            let mut a = [0usize; 32];
            for (j, v) in a.iter_mut().enumerate().take(kernel.len().min(32)) {
                *v = (y as isize + j as isize - r as isize).clamp(0, h as isize - 1) as usize * w;
            }
            a
        };
        if kernel.len() > 32 {
            // Very wide kernels (sigma > 10) take the plain path.
            dst.fill(0.0);
            for (j, &kv) in kernel.iter().enumerate() {
                let sy = (y as isize + j as isize - r as isize).clamp(0, h as isize - 1) as usize;
                for (d, s) in dst.iter_mut().zip(&src.data[sy * w..(sy + 1) * w]) {
                    *d += kv * s;
                }
            }
            continue;
        }
        let mut x0 = 0;
        while x0 + BLK <= w {
            let mut acc = [0.0f32; BLK];
            for (j, &kv) in kernel.iter().enumerate() {
                let s = &src.data[rows[j] + x0..rows[j] + x0 + BLK];
                for l in 0..BLK {
                    acc[l] += kv * s[l];
                }
            }
            dst[x0..x0 + BLK].copy_from_slice(&acc);
            x0 += BLK;
        }
        for (x, d) in dst[..w].iter_mut().enumerate().skip(x0) {
            let mut acc = 0.0f32;
            for (j, &kv) in kernel.iter().enumerate() {
                acc += kv * src.data[rows[j] + x];
            }
            *d = acc;
        }
    }
    // Horizontal pass: interior as one multiply-add sweep per tap (vectorises), borders replicated.
    for y in 0..h {
        let row = &tmp.data[y * w..(y + 1) * w];
        let dst = &mut out.data[y * w..(y + 1) * w];
        if w > 2 * r {
            let n = w - 2 * r;
            let mut x0 = 0;
            while x0 + BLK <= n {
                let mut acc = [0.0f32; BLK];
                for (j, &kv) in kernel.iter().enumerate() {
                    let s = &row[x0 + j..x0 + j + BLK];
                    for l in 0..BLK {
                        acc[l] += kv * s[l];
                    }
                }
                dst[r + x0..r + x0 + BLK].copy_from_slice(&acc);
                x0 += BLK;
            }
            for x in x0..n {
                let mut acc = 0.0f32;
                for (j, &kv) in kernel.iter().enumerate() {
                    acc += kv * row[x + j];
                }
                dst[r + x] = acc;
            }
        }
        for x in (0..r.min(w)).chain(w.saturating_sub(r).max(r.min(w))..w) {
            let mut acc = 0.0;
            for (j, &kv) in kernel.iter().enumerate() {
                let sx = (x as isize + j as isize - r as isize).clamp(0, w as isize - 1) as usize;
                acc += kv * row[sx];
            }
            dst[x] = acc;
        }
    }
}

/// Gaussian denoising of an 8-bit image into `out`.
pub fn gaussian_blur_into(src: &ImageView<'_>, sigma: f32, out: &mut GrayImage) -> Result<()> {
    if !(sigma > 0.0 && sigma.is_finite()) {
        return Err(Error::param("sigma", format!("must be > 0, got {sigma}")));
    }
    let (w, h) = (src.width(), src.height());
    let mut f = ImageF32::new(w, h);
    for y in 0..h {
        for (d, &s) in f.data[y * w..(y + 1) * w].iter_mut().zip(src.row(y)) {
            *d = s as f32;
        }
    }
    let mut tmp = ImageF32::default();
    let mut res = ImageF32::default();
    separable_filter_into(&f, &gaussian_kernel(sigma), &mut tmp, &mut res);
    out.resize(w, h);
    for (d, s) in out.data.iter_mut().zip(&res.data) {
        *d = s.round().clamp(0.0, 255.0) as u8;
    }
    Ok(())
}

/// Allocating wrapper around [`gaussian_blur_into`].
pub fn gaussian_blur(src: &ImageView<'_>, sigma: f32) -> Result<GrayImage> {
    let mut out = GrayImage::default();
    gaussian_blur_into(src, sigma, &mut out)?;
    Ok(out)
}

/// Histogram equalisation (cumulative histogram mapped linearly onto 0..255).
pub fn equalize_histogram_into(src: &ImageView<'_>, out: &mut GrayImage) {
    let (w, h) = (src.width(), src.height());
    let mut hist = [0u64; 256];
    for y in 0..h {
        for &v in src.row(y) {
            hist[v as usize] += 1;
        }
    }
    let total = (w * h) as u64;
    let first = hist.iter().copied().find(|&c| c > 0).unwrap_or(0);
    let mut lut = [0u8; 256];
    let mut cum = 0u64;
    for (i, &c) in hist.iter().enumerate() {
        cum += c;
        lut[i] = if total == first {
            i as u8 // a constant image stays as it is
        } else {
            (((cum.saturating_sub(first)) as f64 / (total - first) as f64) * 255.0).round() as u8
        };
    }
    out.resize(w, h);
    for y in 0..h {
        for (d, &s) in out.data[y * w..(y + 1) * w].iter_mut().zip(src.row(y)) {
            *d = lut[s as usize];
        }
    }
}

/// Allocating wrapper around [`equalize_histogram_into`].
pub fn equalize_histogram(src: &ImageView<'_>) -> GrayImage {
    let mut out = GrayImage::default();
    equalize_histogram_into(src, &mut out);
    out
}

/// Which pre-processing to apply before detection (off by default, as in the paper's option).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct PreprocessParams {
    /// Equalise each image's histogram before detection and matching.
    pub equalize_histogram: bool,
    /// Gaussian denoising sigma in pixels; 0 disables it.
    pub denoise_sigma: f32,
}

impl PreprocessParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field("preprocess.equalize_histogram", Range::Bool, ""),
        field(
            "preprocess.denoise_sigma",
            Range::closed(0.0, 10.0),
            "0 disables the denoising",
        ),
    ];

    /// Checks every field against its range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_is_normalised_and_symmetric() {
        let k = gaussian_kernel(1.3);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        let n = k.len();
        for i in 0..n / 2 {
            assert!((k[i] - k[n - 1 - i]).abs() < 1e-7);
        }
    }

    #[test]
    fn blur_keeps_constant_image() {
        let img = GrayImage::from_vec(vec![77; 20 * 10], 20, 10).unwrap();
        let out = gaussian_blur(&img.view().unwrap(), 2.0).unwrap();
        assert!(out.as_slice().iter().all(|&v| v == 77));
    }

    #[test]
    fn equalisation_spreads_range() {
        let data: Vec<u8> = (0..100).map(|i| 100 + (i % 10) as u8).collect();
        let img = GrayImage::from_vec(data, 10, 10).unwrap();
        let eq = equalize_histogram(&img.view().unwrap());
        assert_eq!(*eq.as_slice().iter().min().unwrap(), 0);
        assert_eq!(*eq.as_slice().iter().max().unwrap(), 255);
    }
}
