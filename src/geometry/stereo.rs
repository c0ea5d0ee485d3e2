//! The geometry every stage shares: the ideal rectified stereo pair the pipeline works in, a
//! stereo observation in it, and a point seen in two stereo pairs.

use nalgebra::Vector3;

/// The ideal parallel stereo pair the pipeline works in: shared pinhole intrinsics and a pure x
/// baseline (right camera at +baseline along x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RectifiedStereo {
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Baseline (calibration units).
    pub baseline: f64,
    /// Image width (px).
    pub width: usize,
    /// Image height (px).
    pub height: usize,
    /// Disparity offset δ (px): every observed disparity is the true one plus δ, i.e. the
    /// right image's columns sit δ px left of where the calibration puts them (a right
    /// principal point or a convergence angle slightly off). 0 for a calibration taken as
    /// exact; the self-calibration sets it
    /// ([`crate::pipeline::StereoOdometry::calibration_estimate`]).
    pub disparity_offset: f64,
    /// The disparity offset's growth across the image (px): observed disparities are the true
    /// ones plus δ + κ·x_r², x_r = (u_r - c_x) / f_x the right column's normalised x. A right
    /// camera turned by ψ about its vertical axis moves its columns by f·ψ·(1 + x_r²), δ and
    /// κ f·ψ each, where a principal point's error moves them all alike (κ 0). 0 for a
    /// calibration taken as exact; the self-calibration sets it.
    pub disparity_curvature: f64,
}

impl RectifiedStereo {
    /// The disparity (px) observed for a point at depth z at the image's centre column.
    pub fn disparity_at(&self, z: f64) -> f64 {
        self.fx * self.baseline / z + self.disparity_offset
    }

    /// A KITTI-like pair for unit tests: f = 700 px, a 0.5 m baseline, 1200 x 370 px.
    #[cfg(test)]
    pub(crate) fn kitti_like() -> Self {
        Self {
            fx: 700.0,
            fy: 700.0,
            cx: 600.0,
            cy: 180.0,
            baseline: 0.5,
            width: 1200,
            height: 370,
            disparity_offset: 0.0,
            disparity_curvature: 0.0,
        }
    }
}

/// A stereo observation in a rectified pair: left pixel (u, v) and right column ur.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoObs {
    /// Left image column (px).
    pub u: f64,
    /// Left image row (px).
    pub v: f64,
    /// Right image column (px); the disparity is `u - ur`.
    pub ur: f64,
}

/// One point seen in both the reference and the current stereo pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// The observation in the reference pair.
    pub ref_obs: StereoObs,
    /// The observation in the current pair.
    pub cur_obs: StereoObs,
    /// The point triangulated in the reference pair (rectified left frame).
    pub p_ref: Vector3<f64>,
    /// The point triangulated in the current pair (rectified left frame).
    pub p_cur: Vector3<f64>,
}
