//! Epipolar rectification by warping, after Fusiello, Trucco & Verri, "A compact algorithm for
//! rectification of stereo pairs" (MVA 2000).
//!
//! Both cameras are rotated about their centres to a common orientation whose x axis is the
//! baseline (c_right - c_left), whose y axis is orthogonal to x and to the mean of the two optical
//! axes, and whose z completes the frame; both get the same new intrinsics A (the mean of the two
//! K, principal point shifted so the pair stays centred). The per-pixel map from rectified to
//! original pixels (through the inverse rotation and, if present, the lens distortion) is computed
//! once, for the first pair (whose size the pipeline has checked against the calibration's by
//! then, so a calibration declaring another size allocates nothing), and stored in fixed point,
//! so each new pair costs one bilinear lookup per pixel.

use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3};

use crate::base::error::{Error, Result};
use crate::base::image::{GrayImage, ImageView};
use crate::geometry::camera::{Camera, StereoRig};
use crate::geometry::pose::iso_from_rt;
use crate::geometry::RectifiedStereo;

/// A precomputed bilinear warp: for each output pixel, the source offset and 8-bit weights.
#[derive(Debug, Clone, Default)]
pub struct WarpMap {
    width: usize,
    height: usize,
    src_width: usize,
    src_height: usize,
    /// Offset of the top-left source pixel, or `u32::MAX` when the source lies outside.
    offset: Vec<u32>,
    /// Horizontal and vertical interpolation weights in 1/256 units.
    frac: Vec<[u8; 2]>,
}

const INVALID: u32 = u32::MAX;

impl WarpMap {
    /// Builds a map from a function giving, for each output pixel, its source position.
    pub fn from_fn(
        width: usize,
        height: usize,
        src_width: usize,
        src_height: usize,
        mut f: impl FnMut(usize, usize) -> Option<(f64, f64)>,
    ) -> Result<Self> {
        let n = width
            .checked_mul(height)
            .ok_or_else(|| Error::InvalidInput(format!("a {width}x{height} map is too large")))?;
        // Allocated fallibly: a calibration declaring a huge image is an error, not an abort.
        let mut offset: Vec<u32> = Vec::new();
        let mut frac: Vec<[u8; 2]> = Vec::new();
        offset
            .try_reserve_exact(n)
            .and_then(|_| frac.try_reserve_exact(n))
            .map_err(|_| {
                Error::InvalidInput(format!(
                    "cannot allocate the {width}x{height} rectification map ({} MB)",
                    n * 6 / 1_000_000
                ))
            })?;
        for y in 0..height {
            for x in 0..width {
                match f(x, y) {
                    Some((sx, sy))
                        if sx >= 0.0
                            && sy >= 0.0
                            && sx <= (src_width - 1) as f64
                            && sy <= (src_height - 1) as f64 =>
                    {
                        // Clamp so that the 2x2 neighbourhood always exists (last row/col weight 0).
                        let x0 = (sx.floor() as usize).min(src_width.saturating_sub(2));
                        let y0 = (sy.floor() as usize).min(src_height.saturating_sub(2));
                        let fx = ((sx - x0 as f64) * 256.0).round().clamp(0.0, 255.0) as u8;
                        let fy = ((sy - y0 as f64) * 256.0).round().clamp(0.0, 255.0) as u8;
                        offset.push((y0 * src_width + x0) as u32);
                        frac.push([fx, fy]);
                    }
                    _ => {
                        offset.push(INVALID);
                        frac.push([0, 0]);
                    }
                }
            }
        }
        Ok(Self {
            width,
            height,
            src_width,
            src_height,
            offset,
            frac,
        })
    }

    /// Output width (px).
    pub fn width(&self) -> usize {
        self.width
    }
    /// Output height (px).
    pub fn height(&self) -> usize {
        self.height
    }

    /// Warps `src` into `dst` (resized to the map's size). Pixels mapping outside the source are 0.
    pub fn apply_into(&self, src: &ImageView<'_>, dst: &mut GrayImage) -> Result<()> {
        self.apply_into_in(None, src, dst)
    }

    /// As [`WarpMap::apply_into`], the top and bottom halves side by side on `pool` when given
    /// (every pixel is computed on its own, so the result is the same). A pair's two warps
    /// differ in cost (0.6 ms apart on the paper rig), so halves let the thread done first
    /// take part of the other.
    pub(crate) fn apply_into_in(
        &self,
        pool: Option<&crate::base::par::Workers>,
        src: &ImageView<'_>,
        dst: &mut GrayImage,
    ) -> Result<()> {
        if src.width() != self.src_width || src.height() != self.src_height {
            return Err(Error::InvalidImage(format!(
                "warp map expects {}x{} input, got {}x{}",
                self.src_width,
                self.src_height,
                src.width(),
                src.height()
            )));
        }
        dst.resize(self.width, self.height);
        let owned;
        // The map stores offsets for a packed source; copy only if the view is padded.
        let s: &[u8] = if src.stride() == src.width() {
            src.row_data()
        } else {
            owned = src.to_owned();
            owned.as_slice()
        };
        let (offset, frac, out) = (&self.offset[..], &self.frac[..], &mut dst.data[..]);
        match pool {
            Some(_) => {
                let mid = (self.height / 2) * self.width;
                let (o1, o2) = offset.split_at(mid.min(offset.len()));
                let (f1, f2) = frac.split_at(mid.min(frac.len()));
                let (d1, d2) = out.split_at_mut(mid.min(out.len()));
                let w = self.src_width;
                crate::base::par::join_in(
                    pool,
                    || warp_range(s, w, o1, f1, d1),
                    || warp_range(s, w, o2, f2, d2),
                );
            }
            None => warp_range(s, self.src_width, offset, frac, out),
        }
        Ok(())
    }

    /// Allocating wrapper around [`WarpMap::apply_into`].
    pub fn apply(&self, src: &ImageView<'_>) -> Result<GrayImage> {
        let mut out = GrayImage::default();
        self.apply_into(src, &mut out)?;
        Ok(out)
    }

    /// Source coordinates of every output pixel as float maps (x, y), for comparison with
    /// `cv2.remap`; invalid pixels are -1.
    pub fn to_float_maps(&self) -> (Vec<f32>, Vec<f32>) {
        let mut mx = Vec::with_capacity(self.offset.len());
        let mut my = Vec::with_capacity(self.offset.len());
        for (&o, &[fx, fy]) in self.offset.iter().zip(&self.frac) {
            if o == INVALID {
                mx.push(-1.0);
                my.push(-1.0);
            } else {
                let o = o as usize;
                mx.push((o % self.src_width) as f32 + fx as f32 / 256.0);
                my.push((o / self.src_width) as f32 + fy as f32 / 256.0);
            }
        }
        (mx, my)
    }
}

impl<'a> ImageView<'a> {
    /// The underlying buffer from the first pixel on (for packed views: the whole image).
    pub(crate) fn row_data(&self) -> &'a [u8] {
        let full = self.stride() * (self.height() - 1) + self.width();
        &self.raw()[..full]
    }
}

/// The warp maps of a rig that needs them: its cameras and rectifying rotations, and the maps
/// once built (or why they could not be).
#[derive(Debug, Clone)]
struct LazyMaps {
    cams: (Camera, Camera),
    maps: std::sync::OnceLock<std::result::Result<(WarpMap, WarpMap), String>>,
}

/// Rectification of a stereo rig: the rectified geometry, the rotations from each physical
/// camera into its rectified frame, and the warp maps (absent when the rig is already
/// rectified; built on first use).
#[derive(Debug, Clone)]
pub struct Rectifier {
    /// The rectified pair the pipeline works in.
    pub geometry: RectifiedStereo,
    /// Rotates left-camera coordinates into the rectified left frame (same centre).
    pub r_rect_left: Matrix3<f64>,
    /// Rotates right-camera coordinates into the rectified right frame (same centre).
    pub r_rect_right: Matrix3<f64>,
    maps: Option<LazyMaps>,
}

impl Rectifier {
    /// Computes the rectification of `rig` (Fusiello et al. 2000). An already rectified rig gets
    /// identity rotations and no maps.
    pub fn new(rig: &StereoRig) -> Result<Self> {
        let (w, h) = (rig.left.width, rig.left.height);
        if rig.is_rectified() {
            let c = &rig.left;
            return Ok(Self {
                geometry: RectifiedStereo {
                    fx: c.fx,
                    fy: c.fy,
                    cx: c.cx,
                    cy: c.cy,
                    baseline: rig.baseline(),
                    width: w,
                    height: h,
                    disparity_offset: 0.0,
                    disparity_curvature: 0.0,
                },
                r_rect_left: Matrix3::identity(),
                r_rect_right: Matrix3::identity(),
                maps: None,
            });
        }
        // World frame = left camera. Right camera: x_r = R2 x + t2, centre c2 = -R2^T t2.
        let r2 = rig.t_right_left.rotation.to_rotation_matrix().into_inner();
        let t2 = rig.t_right_left.translation.vector;
        let c2 = -(r2.transpose() * t2);
        let v1 = c2;
        // Mean optical axis keeps a toed-in pair symmetric (Fusiello uses the left axis alone).
        let z_mean = Vector3::z() + r2.transpose() * Vector3::z();
        let v2 = z_mean.cross(&v1);
        let v3 = v1.cross(&v2);
        if v2.norm() < 1e-9 * v1.norm() {
            return Err(Error::InvalidCalibration(
                "baseline is parallel to the optical axes: cannot rectify".into(),
            ));
        }
        let rnew = Matrix3::from_rows(&[
            v1.normalize().transpose(),
            v2.normalize().transpose(),
            v3.normalize().transpose(),
        ]);
        let r_rect_left = rnew;
        let r_rect_right = rnew * r2.transpose();
        let fx = 0.5 * (rig.left.fx + rig.right.fx);
        let fy = 0.5 * (rig.left.fy + rig.right.fy);
        // Centre the pair: where do the original principal rays land in the rectified images?
        let centre_shift = |r: &Matrix3<f64>| {
            let ray = r * Vector3::new(0.0, 0.0, 1.0);
            (fx * ray.x / ray.z, fy * ray.y / ray.z)
        };
        let (ul, vl) = centre_shift(&r_rect_left);
        let (ur, vr) = centre_shift(&r_rect_right);
        let cx = (rig.left.cx + rig.right.cx) * 0.5 - 0.5 * (ul + ur);
        let cy = (rig.left.cy + rig.right.cy) * 0.5 - 0.5 * (vl + vr);
        let geometry = RectifiedStereo {
            fx,
            fy,
            cx,
            cy,
            baseline: c2.norm(),
            width: w,
            height: h,
            disparity_offset: 0.0,
            disparity_curvature: 0.0,
        };
        Ok(Self {
            geometry,
            r_rect_left,
            r_rect_right,
            maps: Some(LazyMaps {
                cams: (rig.left, rig.right),
                maps: std::sync::OnceLock::new(),
            }),
        })
    }

    /// The maps of a rig that needs them, built on the first call.
    fn built(&self) -> Result<Option<(&WarpMap, &WarpMap)>> {
        let Some(lazy) = &self.maps else {
            return Ok(None);
        };
        let g = &self.geometry;
        let (w, h) = (g.width, g.height);
        let (fx, fy, cx, cy) = (g.fx, g.fy, g.cx, g.cy);
        let built = lazy.maps.get_or_init(|| {
            let map_for = |cam: &Camera, r_rect: &Matrix3<f64>| {
                let r_back = r_rect.transpose();
                WarpMap::from_fn(w, h, cam.width, cam.height, |x, y| {
                    let ray =
                        r_back * Vector3::new((x as f64 - cx) / fx, (y as f64 - cy) / fy, 1.0);
                    cam.project(&ray).map(|p| (p.x, p.y))
                })
            };
            map_for(&lazy.cams.0, &self.r_rect_left)
                .and_then(|l| map_for(&lazy.cams.1, &self.r_rect_right).map(|r| (l, r)))
                .map_err(|e| e.to_string())
        });
        match built {
            Ok((l, r)) => Ok(Some((l, r))),
            Err(e) => Err(Error::InvalidInput(e.clone())),
        }
    }

    /// True when images are used as they are.
    pub fn is_identity(&self) -> bool {
        self.maps.is_none()
    }

    /// The left and right warps (`None` for an already rectified rig), built on the first
    /// call; an error when they cannot be allocated.
    pub fn maps(&self) -> Result<Option<(&WarpMap, &WarpMap)>> {
        self.built()
    }

    /// Warps a pair into caller buffers. For a rectified rig the views are copied.
    pub fn rectify_into(
        &self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        out_left: &mut GrayImage,
        out_right: &mut GrayImage,
    ) -> Result<()> {
        self.rectify_into_in(None, left, right, out_left, out_right)
    }

    /// As [`Rectifier::rectify_into`], the two images side by side on `pool` when given.
    pub(crate) fn rectify_into_in(
        &self,
        pool: Option<&crate::base::par::Workers>,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        out_left: &mut GrayImage,
        out_right: &mut GrayImage,
    ) -> Result<()> {
        match self.built()? {
            Some((ml, mr)) => {
                let (a, b) = crate::base::par::join_in(
                    pool,
                    || ml.apply_into_in(pool, left, out_left),
                    || mr.apply_into_in(pool, right, out_right),
                );
                a.and(b)
            }
            None => {
                crate::base::par::join_in(
                    pool,
                    || left.copy_into(out_left),
                    || right.copy_into(out_right),
                );
                Ok(())
            }
        }
    }

    /// Projects a point given in the physical left camera into both rectified images.
    pub fn project_rectified(&self, p_left: &Vector3<f64>) -> Option<([f64; 2], [f64; 2])> {
        let g = &self.geometry;
        let pl = self.r_rect_left * p_left;
        if pl.z <= 0.0 {
            return None;
        }
        let pr = pl - Vector3::new(g.baseline, 0.0, 0.0);
        Some((
            [g.fx * pl.x / pl.z + g.cx, g.fy * pl.y / pl.z + g.cy],
            [g.fx * pr.x / pr.z + g.cx, g.fy * pr.y / pr.z + g.cy],
        ))
    }

    /// A point in the rectified left frame -> the physical left camera's axes (same centre).
    pub fn point_to_physical(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r_rect_left.transpose() * p
    }

    /// A motion of the rectified left frame (`P_cur = M P_ref` in rectified axes) -> the
    /// physical left camera's: R = Qᵀ R_M Q, t = Qᵀ t_M (Q = `r_rect_left`).
    pub fn motion_to_physical(&self, m: &Isometry3<f64>) -> Isometry3<f64> {
        let q = self.r_rect_left;
        let r: Matrix3<f64> = m.rotation.to_rotation_matrix().into_inner();
        iso_from_rt(
            &(q.transpose() * r * q),
            &(q.transpose() * m.translation.vector),
        )
    }

    /// Covariance of a rectified-frame motion's left perturbation -> the physical camera's:
    /// Qᵀ exp(ξ) M Q = exp((Qᵀ v, Qᵀ ω)) Qᵀ M Q, so both halves rotate by Qᵀ. The motion's left
    /// perturbation is also the right perturbation of its inverse, the pose, by -ξ: same
    /// covariance.
    pub fn covariance_to_physical(&self, c: &Matrix6<f64>) -> Matrix6<f64> {
        let a = self.rotation_to_physical();
        a * c * a.transpose()
    }

    /// A covariance factor F (C = F Fᵀ) of a rectified motion, for the physical left camera.
    pub fn factor_to_physical(
        &self,
        f: &crate::geometry::pose::SystematicFactor,
    ) -> crate::geometry::pose::SystematicFactor {
        self.rotation_to_physical() * f
    }

    /// Rotates a perturbation (v, ω) of the rectified frame into the physical left camera's.
    fn rotation_to_physical(&self) -> Matrix6<f64> {
        let qt = self.r_rect_left.transpose();
        let mut a = Matrix6::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(&qt);
        a.fixed_view_mut::<3, 3>(3, 3).copy_from(&qt);
        a
    }
}

/// The warp of the pixels `offset`, `frac` describe into `dst`: eight at a time with AVX2
/// when the CPU has it, else one at a time.
fn warp_range(s: &[u8], w: usize, offset: &[u32], frac: &[[u8; 2]], dst: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    {
        // The gathers read 4 bytes at o and o + w: offsets must fit an i32.
        if std::arch::is_x86_feature_detected!("avx2") && s.len() < i32::MAX as usize {
            // SAFETY: AVX2 is present (checked just above); `warp_avx2` bounds-checks
            // every offset it gathers from against `s.len()`.
            unsafe { warp_avx2(s, w, offset, frac, dst) };
            return;
        }
    }
    warp_scalar(s, w, offset, frac, dst);
}

/// The bilinear warp, one pixel at a time: integer weights in 1/256 (the map's), rounded once.
fn warp_scalar(s: &[u8], w: usize, offset: &[u32], frac: &[[u8; 2]], dst: &mut [u8]) {
    for ((d, &o), &[fx, fy]) in dst.iter_mut().zip(offset).zip(frac) {
        *d = warp_pixel(s, w, o, fx, fy);
    }
}

#[inline(always)]
fn warp_pixel(s: &[u8], w: usize, o: u32, fx: u8, fy: u8) -> u8 {
    if o == INVALID {
        return 0;
    }
    let o = o as usize;
    let (fx, fy) = (fx as u32, fy as u32);
    let top = s[o] as u32 * (256 - fx) + s[o + 1] as u32 * fx;
    let bot = s[o + w] as u32 * (256 - fx) + s[o + w + 1] as u32 * fx;
    ((top * (256 - fy) + bot * fy + 32768) >> 16) as u8
}

/// How far ahead (pixels) [`warp_avx2`] prefetches the source.
#[cfg(target_arch = "x86_64")]
const PREFETCH: usize = 2048;

/// [`warp_scalar`] eight pixels at a time with AVX2 gathers, bit-identical to it (the same
/// integer arithmetic in 32-bit lanes). A block with an invalid pixel, or one whose 4-byte
/// reads at `o` and `o + w` would pass the end of `s`, goes through the scalar pixel.
///
/// # Safety
/// The CPU must support AVX2, and `s.len()` must be below `i32::MAX`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn warp_avx2(s: &[u8], w: usize, offset: &[u32], frac: &[[u8; 2]], dst: &mut [u8]) {
    use std::arch::x86_64::*;
    let n = dst.len().min(offset.len()).min(frac.len());
    // Lanes with 0 <= o <= limit read s[o..o + 4] and s[o + w..o + w + 4], inside `s`.
    let Some(limit) = s.len().checked_sub(w + 4) else {
        return warp_scalar(s, w, offset, frac, dst);
    };
    let lim = _mm256_set1_epi32(limit as i32);
    let zero = _mm256_setzero_si256();
    let ff = _mm256_set1_epi32(0xff);
    let k256 = _mm256_set1_epi32(256);
    let half = _mm256_set1_epi32(32768);
    let all = _mm256_set1_epi32(INVALID as i32);
    let mut i = 0;
    while i + 8 <= n {
        // A new frame's source is not in cache, and a gather waits for its slowest lane:
        // fetch the source rows PREFETCH pixels ahead (a prefetch never faults, and does not
        // change what is read).
        if let Some(&o) = offset.get(i + PREFETCH) {
            let p = s.as_ptr().wrapping_add(o as usize);
            _mm_prefetch::<_MM_HINT_T0>(p.cast());
            _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(w).cast());
        }
        // SAFETY: i + 8 <= n <= offset.len(), frac.len() (16 bytes), dst.len() (8 bytes).
        let o = unsafe { _mm256_loadu_si256(offset.as_ptr().add(i).cast()) };
        // INVALID (u32::MAX) is negative as an i32.
        let bad = _mm256_or_si256(_mm256_cmpgt_epi32(o, lim), _mm256_cmpgt_epi32(zero, o));
        let bad_mask = _mm256_movemask_epi8(bad);
        // Outside the source (the rectified image's empty corners): eight zeros, as the
        // scalar pixel gives.
        if bad_mask == -1 && _mm256_movemask_epi8(_mm256_cmpeq_epi32(o, all)) == -1 {
            dst[i..i + 8].fill(0);
            i += 8;
            continue;
        }
        if bad_mask != 0 {
            for k in i..i + 8 {
                let [fx, fy] = frac[k];
                dst[k] = warp_pixel(s, w, offset[k], fx, fy);
            }
            i += 8;
            continue;
        }
        // SAFETY: every lane's offset is in 0..=limit (checked above), so both 4-byte reads
        // stay inside `s`.
        let (top, bot) = unsafe {
            (
                _mm256_i32gather_epi32::<1>(s.as_ptr().cast(), o),
                _mm256_i32gather_epi32::<1>(s.as_ptr().add(w).cast(), o),
            )
        };
        let p00 = _mm256_and_si256(top, ff);
        let p01 = _mm256_and_si256(_mm256_srli_epi32::<8>(top), ff);
        let p10 = _mm256_and_si256(bot, ff);
        let p11 = _mm256_and_si256(_mm256_srli_epi32::<8>(bot), ff);
        // SAFETY: frac[i..i + 8] is 16 bytes ([fx, fy] pairs, read as little-endian u16).
        let f = _mm256_cvtepu16_epi32(unsafe { _mm_loadu_si128(frac.as_ptr().add(i).cast()) });
        let fx = _mm256_and_si256(f, ff);
        let fy = _mm256_srli_epi32::<8>(f);
        let (gx, gy) = (_mm256_sub_epi32(k256, fx), _mm256_sub_epi32(k256, fy));
        let t = _mm256_add_epi32(_mm256_mullo_epi32(p00, gx), _mm256_mullo_epi32(p01, fx));
        let b = _mm256_add_epi32(_mm256_mullo_epi32(p10, gx), _mm256_mullo_epi32(p11, fx));
        let v = _mm256_add_epi32(_mm256_mullo_epi32(t, gy), _mm256_mullo_epi32(b, fy));
        let r = _mm256_srli_epi32::<16>(_mm256_add_epi32(v, half));
        // Eight 32-bit results (each <= 255) to eight bytes: per 128-bit half, the first four
        // bytes after two packs.
        let r8 = _mm256_packus_epi16(_mm256_packus_epi32(r, r), zero);
        let lo = _mm_cvtsi128_si32(_mm256_castsi256_si128(r8)) as u32;
        let hi = _mm_cvtsi128_si32(_mm256_extracti128_si256::<1>(r8)) as u32;
        dst[i..i + 4].copy_from_slice(&lo.to_le_bytes());
        dst[i + 4..i + 8].copy_from_slice(&hi.to_le_bytes());
        i += 8;
    }
    warp_scalar(s, w, &offset[i..n], &frac[i..n], &mut dst[i..n]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose::{rot_x, rot_y, so3_exp};
    use nalgebra::Isometry3;

    /// The paper's toed-in rig: each camera pitched -10 deg, yawed 5 deg inward, baseline 20 cm.
    pub(crate) fn paper_rig() -> StereoRig {
        let cam = Camera::from_physical(0.85, 0.465e-3, 0.465e-3, 1392, 1040, None).unwrap();
        let r_w_l = rot_y(5f64.to_radians()) * rot_x(-10f64.to_radians());
        let r_w_r = rot_y(-5f64.to_radians()) * rot_x(-10f64.to_radians());
        let t_w_l = crate::geometry::pose::iso_from_rt(&r_w_l, &Vector3::zeros());
        let t_w_r = crate::geometry::pose::iso_from_rt(&r_w_r, &Vector3::new(20.0, 0.0, 0.0));
        let t_r_l: Isometry3<f64> = t_w_r.inverse() * t_w_l;
        StereoRig::from_isometry(cam, cam, t_r_l).unwrap()
    }

    #[test]
    fn toed_in_rig_rows_agree() {
        let rig = paper_rig();
        assert!(!rig.is_rectified());
        let rect = Rectifier::new(&rig).unwrap();
        assert!((rect.geometry.baseline - 20.0).abs() < 1e-9);
        let mut worst: f64 = 0.0;
        for &(x, y, z) in &[
            (0.0, 20.0, 100.0),
            (-30.0, 10.0, 90.0),
            (40.0, -15.0, 150.0),
            (5.0, 24.7, 300.0),
        ] {
            let p = Vector3::new(x, y, z);
            let (l, r) = rect.project_rectified(&p).unwrap();
            // The same point, seen through the physical right camera then rotated into its rectified frame.
            let pr = rect.r_rect_right * (rig.t_right_left * nalgebra::Point3::from(p)).coords;
            let g = rect.geometry;
            let vr = g.fy * pr.y / pr.z + g.cy;
            worst = worst.max((l[1] - vr).abs()).max((l[1] - r[1]).abs());
            assert!(l[0] > r[0], "disparity must be positive");
        }
        assert!(worst < 0.01, "row mismatch {worst} px");
    }

    #[test]
    fn identity_for_rectified_rig() {
        let k = Matrix3::new(700.0, 0.0, 600.0, 0.0, 700.0, 180.0, 0.0, 0.0, 1.0);
        let rig = StereoRig::rectified(&k, 0.54, 1226, 370).unwrap();
        let r = Rectifier::new(&rig).unwrap();
        assert!(r.is_identity());
        assert_eq!(r.geometry.cx, 600.0);
    }

    #[test]
    fn warp_map_shift_is_exact() {
        let src = GrayImage::from_vec((0..64u32).map(|v| (v * 3) as u8).collect(), 8, 8).unwrap();
        let m = WarpMap::from_fn(8, 8, 8, 8, |x, y| Some((x as f64 + 0.5, y as f64))).unwrap();
        let out = m.apply(&src.view().unwrap()).unwrap();
        // Interpolating halfway between horizontal neighbours v and v+3 gives v+1.5 -> rounds up.
        assert_eq!(out.get(0, 0), 2);
        assert_eq!(out.get(7, 0), 0, "outside the source is 0");
    }

    #[test]
    fn covariance_follows_the_motion_into_physical_axes() {
        // The paper's toed-in rig: the rectified frame is rotated against the physical camera.
        let rect = Rectifier::new(&crate::synth::paper_rig()).unwrap();
        assert!(rotation_angle(&rect.r_rect_left) > 0.05);
        let m = iso_from_rt(
            &so3_exp(&Vector3::new(0.01, -0.05, 0.02)),
            &Vector3::new(0.3, -0.1, 2.0),
        );
        let mp = rect.motion_to_physical(&m);
        // A small left perturbation of the rectified motion, mapped to the physical motion's
        // own left perturbation, must be the linear map the covariance uses.
        for i in 0..6 {
            let mut xi = nalgebra::Vector6::zeros();
            xi[i] = 1e-6;
            let dm = iso_from_rt(
                &so3_exp(&Vector3::new(xi[3], xi[4], xi[5])),
                &Vector3::new(xi[0], xi[1], xi[2]),
            );
            let d = rect.motion_to_physical(&(dm * m)) * mp.inverse();
            let w = d.rotation.scaled_axis();
            let got = nalgebra::Vector6::new(
                d.translation.vector.x,
                d.translation.vector.y,
                d.translation.vector.z,
                w.x,
                w.y,
                w.z,
            );
            // The covariance of e_i e_iᵀ maps to (A e_i)(A e_i)ᵀ.
            let c = rect.covariance_to_physical(&(xi * xi.transpose()));
            assert!(
                (c - got * got.transpose()).norm() < 1e-15,
                "{i}: {c} vs {got}"
            );
        }
    }

    fn rotation_angle(r: &Matrix3<f64>) -> f64 {
        ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
    }

    #[test]
    fn simd_warp_equals_the_scalar_warp() {
        // Random source, a map with pixels outside the source, on its last row and column,
        // and an odd number of pixels (a tail).
        let (sw, sh) = (97usize, 61usize);
        let mut seed = 7u64;
        let mut rnd = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) as u32
        };
        let mut src = GrayImage::new(sw, sh);
        for v in src.data.iter_mut() {
            *v = (rnd() & 0xff) as u8;
        }
        let map = WarpMap::from_fn(91, 67, sw, sh, |x, y| {
            if y >= 60 {
                return None; // whole blocks outside the source
            }
            let sx = (x as f64 * 1.07 - 2.0) + (rnd() % 100) as f64 / 100.0;
            let sy = (y as f64 * 0.93 - 1.5) + (rnd() % 100) as f64 / 100.0;
            Some((sx, sy))
        })
        .unwrap();
        let fast = map.apply(&src.view().unwrap()).unwrap();
        let mut slow = vec![0u8; map.offset.len()];
        warp_scalar(&src.data, sw, &map.offset, &map.frac, &mut slow);
        assert!(map.offset.contains(&INVALID));
        assert!(map.offset[..map.offset.len() / 8 * 8]
            .chunks(8)
            .any(|c| c.iter().all(|&o| o == INVALID)));
        assert_eq!(fast.data, slow);
        // In halves on a pool: the same bytes (67 rows: the halves meet inside a block of 8).
        let pool = crate::base::par::Workers::new(2).unwrap();
        let mut halves = GrayImage::default();
        map.apply_into_in(Some(&pool), &src.view().unwrap(), &mut halves)
            .unwrap();
        assert_eq!(halves.data, slow);
    }
}
