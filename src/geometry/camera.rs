//! Pinhole camera model and the stereo rig.
//!
//! Intrinsics follow the usual K = [fx 0 cx; 0 fy cy; 0 0 1] with pixel (0,0) the centre of the
//! top-left pixel, so the image centre is ((W-1)/2, (H-1)/2). `Camera::from_physical` takes the
//! paper's physical values (focal length and pixel size in the same unit): fx = f / pixel_width.
//! Extrinsics follow the paper's P_c = R (P_w - T) (Trucco & Verri, ch. 2). Optional lens
//! distortion: radial-tangential (Brown-Conrady, OpenCV's k1 k2 p1 p2 k3) or equidistant
//! (Kannala-Brandt, OpenCV fisheye k1..k4).

use nalgebra::{Isometry3, Matrix3, Matrix4, Vector2, Vector3};

use crate::base::error::{Error, Result};
use crate::geometry::pose::{check_rotation, iso_from_matrix4, iso_from_rt};

/// Lens distortion model, applied to normalised image coordinates (x/z, y/z).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[non_exhaustive]
pub enum Distortion {
    /// No distortion (an ideal pinhole, or already undistorted images).
    #[default]
    None,
    /// OpenCV's plumb-bob model: k1, k2, p1, p2, k3.
    RadTan {
        /// Radial, r².
        k1: f64,
        /// Radial, r⁴.
        k2: f64,
        /// Tangential.
        p1: f64,
        /// Tangential.
        p2: f64,
        /// Radial, r⁶.
        k3: f64,
    },
    /// OpenCV fisheye / Kalibr equidistant: k1..k4.
    Equidistant {
        /// θ³ coefficient.
        k1: f64,
        /// θ⁵ coefficient.
        k2: f64,
        /// θ⁷ coefficient.
        k3: f64,
        /// θ⁹ coefficient.
        k4: f64,
    },
}

impl Distortion {
    /// Whether this is [`Distortion::None`].
    pub fn is_none(&self) -> bool {
        match *self {
            Distortion::None => true,
            Distortion::RadTan { k1, k2, p1, p2, k3 } => {
                [k1, k2, p1, p2, k3].iter().all(|v| *v == 0.0)
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                [k1, k2, k3, k4].iter().all(|v| *v == 0.0)
            }
        }
    }

    fn coefficients(&self) -> Vec<f64> {
        match *self {
            Distortion::None => vec![],
            Distortion::RadTan { k1, k2, p1, p2, k3 } => vec![k1, k2, p1, p2, k3],
            Distortion::Equidistant { k1, k2, k3, k4 } => vec![k1, k2, k3, k4],
        }
    }

    /// Maps an ideal normalised point to its distorted normalised position.
    pub fn distort(&self, p: Vector2<f64>) -> Vector2<f64> {
        match *self {
            Distortion::None => p,
            Distortion::RadTan { k1, k2, p1, p2, k3 } => {
                let (x, y) = (p.x, p.y);
                let r2 = x * x + y * y;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                Vector2::new(
                    x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                    y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
                )
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let r = p.norm();
                if r < 1e-12 {
                    return p;
                }
                let th = r.atan();
                let t2 = th * th;
                let thd = th * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
                p * (thd / r)
            }
        }
    }

    /// Inverse of [`Distortion::distort`] by fixed-point/Newton iteration (converges for the
    /// moderate distortion of real lenses within their field of view).
    pub fn undistort(&self, d: Vector2<f64>) -> Vector2<f64> {
        if let Distortion::None = self {
            return d;
        }
        let mut p = d;
        for _ in 0..50 {
            // Newton step with a numeric Jacobian: robust for both models.
            let f = self.distort(p) - d;
            if f.norm() < 1e-14 {
                break;
            }
            let h = 1e-7;
            let jx = (self.distort(p + Vector2::new(h, 0.0)) - self.distort(p)) / h;
            let jy = (self.distort(p + Vector2::new(0.0, h)) - self.distort(p)) / h;
            let j = nalgebra::Matrix2::from_columns(&[jx, jy]);
            match j.try_inverse() {
                Some(ji) => p -= ji * f,
                None => break,
            }
        }
        p
    }
}

/// A pinhole camera: intrinsics, image size and optional distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point x (px; pixel (0, 0) is the centre of the top-left pixel).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Image width (px).
    pub width: usize,
    /// Image height (px).
    pub height: usize,
    /// Lens distortion of the raw images.
    pub distortion: Distortion,
}

impl Camera {
    /// From a 3x3 intrinsic matrix (skew must be zero, K\[2\] = \[0 0 1\]).
    pub fn from_k(k: &Matrix3<f64>, width: usize, height: usize) -> Result<Self> {
        if k.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidCalibration(
                "K contains non-finite values".into(),
            ));
        }
        if k[(0, 1)].abs() > 1e-9 * k[(0, 0)].abs().max(1.0) {
            return Err(Error::InvalidCalibration(format!(
                "K has non-zero skew {}",
                k[(0, 1)]
            )));
        }
        if k[(1, 0)] != 0.0
            || k[(2, 0)] != 0.0
            || k[(2, 1)] != 0.0
            || (k[(2, 2)] - 1.0).abs() > 1e-12
        {
            return Err(Error::InvalidCalibration(
                "K must be upper triangular with K[2,2] = 1".into(),
            ));
        }
        Self::new(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], width, height)
    }

    /// From focal lengths and principal point in pixels.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: usize, height: usize) -> Result<Self> {
        let cam = Camera {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
            distortion: Distortion::None,
        };
        cam.validate()?;
        Ok(cam)
    }

    /// From the paper's physical values: focal length and pixel size in one unit (e.g. cm).
    /// The principal point defaults to the image centre ((W-1)/2, (H-1)/2).
    pub fn from_physical(
        focal_length: f64,
        pixel_width: f64,
        pixel_height: f64,
        width: usize,
        height: usize,
        principal_point: Option<(f64, f64)>,
    ) -> Result<Self> {
        if !(focal_length > 0.0 && focal_length.is_finite()) {
            return Err(Error::InvalidCalibration(format!(
                "focal length must be > 0, got {focal_length}"
            )));
        }
        if !(pixel_width > 0.0
            && pixel_height > 0.0
            && pixel_width.is_finite()
            && pixel_height.is_finite())
        {
            return Err(Error::InvalidCalibration(format!(
                "pixel size must be > 0, got {pixel_width} x {pixel_height}"
            )));
        }
        let (cx, cy) =
            principal_point.unwrap_or(((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0));
        Self::new(
            focal_length / pixel_width,
            focal_length / pixel_height,
            cx,
            cy,
            width,
            height,
        )
    }

    /// This camera with lens distortion `d` (validated).
    pub fn with_distortion(mut self, d: Distortion) -> Result<Self> {
        if d.coefficients().iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidCalibration(
                "distortion coefficients must be finite".into(),
            ));
        }
        self.distortion = d;
        Ok(self)
    }

    /// The largest image a camera may declare by default: 2^28 pixels (16384 x 16384), far
    /// beyond any odometry camera; a larger declared size is almost always a wrong resolution
    /// field. The environment variable `STEREOVO_MAX_PIXELS` sets another bound
    /// ([`crate::base::limits::max_pixels`]).
    pub const MAX_PIXELS: usize = crate::base::limits::DEFAULT_MAX_PIXELS;

    /// The largest focal length a camera may have (px): a 1000 mm lens on 1 µm pixels.
    pub const MAX_FOCAL_PX: f64 = 1e6;

    fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("fx", self.fx),
            ("fy", self.fy),
            ("cx", self.cx),
            ("cy", self.cy),
        ] {
            if !v.is_finite() {
                return Err(Error::InvalidCalibration(format!("{name} is not finite")));
            }
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(Error::InvalidCalibration(format!(
                "focal lengths must be > 0, got fx={} fy={}",
                self.fx, self.fy
            )));
        }
        if self.fx > Self::MAX_FOCAL_PX || self.fy > Self::MAX_FOCAL_PX {
            return Err(Error::InvalidCalibration(format!(
                "focal lengths of fx={} fy={} px are no camera's (at most {:e} px)",
                self.fx,
                self.fy,
                Self::MAX_FOCAL_PX
            )));
        }
        let max_pixels = crate::base::limits::max_pixels()?;
        if self.width.saturating_mul(self.height) > max_pixels {
            return Err(Error::InvalidCalibration(format!(
                "image size {}x{} is larger than stereovo reads ({} megapixels at most): is the \
                 declared resolution right? (a larger sensor: set {}=<pixels>)",
                self.width,
                self.height,
                max_pixels / 1_000_000,
                crate::base::limits::MAX_PIXELS_VAR
            )));
        }
        if self.width < 8 || self.height < 8 {
            return Err(Error::InvalidCalibration(format!(
                "image size {}x{} is too small (at least 8x8)",
                self.width, self.height
            )));
        }
        Ok(())
    }

    /// The 3x3 intrinsic matrix K.
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Projects a point in camera coordinates to pixels (with distortion); `None` behind the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        let n = self.distortion.distort(Vector2::new(p.x / p.z, p.y / p.z));
        Some(Vector2::new(
            self.fx * n.x + self.cx,
            self.fy * n.y + self.cy,
        ))
    }

    /// The ray (z = 1) through pixel (u, v), distortion removed.
    pub fn unproject(&self, u: f64, v: f64) -> Vector3<f64> {
        let d = Vector2::new((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        let n = self.distortion.undistort(d);
        Vector3::new(n.x, n.y, 1.0)
    }
}

/// Extrinsics in the paper's form P_c = R (P_w - T): R rotates world into camera axes and
/// T is the camera centre in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extrinsics {
    /// Rotation.
    pub r: Matrix3<f64>,
    /// Translation.
    pub t: Vector3<f64>,
}

impl Extrinsics {
    /// A rigid transform; `r` must be a rotation (orthonormal, det +1).
    pub fn new(r: Matrix3<f64>, t: Vector3<f64>) -> Result<Self> {
        check_rotation(&r, "extrinsic R")?;
        if t.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidCalibration(
                "extrinsic T is not finite".into(),
            ));
        }
        Ok(Self { r, t })
    }
    /// `T_cam_world`: maps world points into this camera.
    pub fn cam_from_world(&self) -> Isometry3<f64> {
        iso_from_rt(&self.r, &(-(self.r * self.t)))
    }
}

/// Two cameras and the right camera's pose relative to the left (`T_right_left` maps points in
/// the left camera frame into the right camera frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoRig {
    /// The left camera (the one whose motion is reported).
    pub left: Camera,
    /// The right camera.
    pub right: Camera,
    /// `T_right_left`: maps left-camera points into the right camera.
    pub t_right_left: Isometry3<f64>,
}

impl StereoRig {
    /// From two cameras and a 4x4 `T_right_left`; rejects non-rigid transforms and zero baselines.
    pub fn new(left: Camera, right: Camera, t_right_left: &Matrix4<f64>) -> Result<Self> {
        let iso = iso_from_matrix4(t_right_left, "T_right_left")?;
        Self::from_isometry(left, right, iso)
    }

    /// A rig from its cameras and `T_right_left` as an isometry (validated).
    pub fn from_isometry(
        left: Camera,
        right: Camera,
        t_right_left: Isometry3<f64>,
    ) -> Result<Self> {
        left.validate()?;
        right.validate()?;
        let b = t_right_left.translation.vector.norm();
        if !(b.is_finite() && b > 1e-9) {
            return Err(Error::InvalidCalibration(format!(
                "baseline must be > 0, got {b}"
            )));
        }
        if left.width != right.width || left.height != right.height {
            return Err(Error::InvalidCalibration(format!(
                "left ({}x{}) and right ({}x{}) image sizes differ",
                left.width, left.height, right.width, right.height
            )));
        }
        Ok(Self {
            left,
            right,
            t_right_left,
        })
    }

    /// From each camera's paper-style extrinsics in a common world frame.
    pub fn from_extrinsics(
        left: Camera,
        left_ext: &Extrinsics,
        right: Camera,
        right_ext: &Extrinsics,
    ) -> Result<Self> {
        let t_rl = right_ext.cam_from_world() * left_ext.cam_from_world().inverse();
        Self::from_isometry(left, right, t_rl)
    }

    /// An already rectified pair: both cameras share K, the right one sits `baseline` to the right.
    pub fn rectified(k: &Matrix3<f64>, baseline: f64, width: usize, height: usize) -> Result<Self> {
        if !(baseline.is_finite() && baseline > 0.0) {
            return Err(Error::InvalidCalibration(format!(
                "baseline must be > 0, got {baseline}"
            )));
        }
        let cam = Camera::from_k(k, width, height)?;
        let t = Isometry3::translation(-baseline, 0.0, 0.0);
        Self::from_isometry(cam, cam, t)
    }

    /// Distance between the two optical centres (calibration units).
    pub fn baseline(&self) -> f64 {
        self.t_right_left.translation.vector.norm()
    }

    /// True when images need no warping: identical pinhole K, no distortion, parallel axes and a
    /// pure x baseline (to 1e-9 relative).
    pub fn is_rectified(&self) -> bool {
        let r = self.t_right_left.rotation.to_rotation_matrix().into_inner();
        let t = self.t_right_left.translation.vector;
        let b = t.norm();
        let same_k = (self.left.k() - self.right.k()).amax() <= 1e-9 * self.left.fx;
        same_k
            && self.left.distortion.is_none()
            && self.right.distortion.is_none()
            && (r - Matrix3::identity()).amax() < 1e-9
            && t.x < 0.0
            && t.y.abs() < 1e-9 * b
            && t.z.abs() < 1e-9 * b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn physical_paper_camera() {
        let c = Camera::from_physical(0.85, 0.465e-3, 0.465e-3, 1392, 1040, None).unwrap();
        assert!((c.fx - 1827.9569892).abs() < 1e-6);
        assert_eq!((c.cx, c.cy), (695.5, 519.5));
    }

    #[test]
    fn rejects_impossible_cameras() {
        assert!(Camera::new(-1.0, 1.0, 0.0, 0.0, 100, 100).is_err());
        assert!(Camera::new(f64::NAN, 1.0, 0.0, 0.0, 100, 100).is_err());
        assert!(Camera::from_physical(0.0, 1.0, 1.0, 100, 100, None).is_err());
        let k = Matrix3::new(500.0, 0.0, 50.0, 0.0, 500.0, 50.0, 0.0, 0.0, 1.0);
        assert!(StereoRig::rectified(&k, 0.0, 100, 100).is_err());
        assert!(StereoRig::rectified(&k, 0.5, 100, 100)
            .unwrap()
            .is_rectified());
    }

    #[test]
    fn distortion_roundtrip() {
        for d in [
            Distortion::RadTan {
                k1: -0.28,
                k2: 0.07,
                p1: 1e-3,
                p2: -5e-4,
                k3: 0.0,
            },
            Distortion::Equidistant {
                k1: 0.1,
                k2: -0.02,
                k3: 0.003,
                k4: 0.0,
            },
        ] {
            for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.5, 0.4)] {
                let p = Vector2::new(x, y);
                let back = d.undistort(d.distort(p));
                assert!((back - p).norm() < 1e-10, "{d:?} {p:?} {back:?}");
            }
        }
    }
}
