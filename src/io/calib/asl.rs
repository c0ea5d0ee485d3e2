//! EuRoC / TUM-VI calibration in ASL layout: one `sensor.yaml` per camera (`mav0/cam0/`,
//! `mav0/cam1/`) with `T_BS` (the camera's pose in the body frame, X_body = T_BS X_cam, 4x4
//! row-major under `data:`), `resolution` [w, h], pinhole `intrinsics` [fu, fv, cu, cv] and
//! `distortion_model` (`radial-tangential` [k1, k2, p1, p2] or `equidistant` [k1..k4]). The
//! files start with OpenCV's `%YAML:1.0` directive, which YAML 1.2 rejects: it is blanked
//! (lines kept, so errors still name the right line). The stereo extrinsics follow as
//! T_cam1_cam0 = T_BS(cam1)⁻¹ T_BS(cam0).

use std::path::Path;

use nalgebra::{Isometry3, Matrix4};

use super::yaml::{distortion_from, without_directives, Yaml};
use crate::base::error::{Error, Result};
use crate::geometry::camera::{Camera, StereoRig};
use crate::geometry::pose::iso_from_rt;

/// One camera of an ASL folder.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct AslCamera {
    /// Intrinsics, size and distortion.
    pub camera: Camera,
    /// `T_BS`: maps points in this camera into the body frame.
    pub t_body_cam: Isometry3<f64>,
    /// `rate_hz`, when given.
    pub rate_hz: Option<f64>,
}

/// Parses one ASL `sensor.yaml` (`name` labels the errors).
pub fn parse_asl_camera(text: &str, name: &str) -> Result<AslCamera> {
    let cleaned = without_directives(text);
    let y = Yaml::parse(&cleaned, name)?;
    let model = y
        .get("camera_model")
        .and_then(|v| v.as_str())
        .unwrap_or("pinhole");
    if model != "pinhole" {
        return Err(y.err(
            "camera_model",
            format!("`{model}` is not supported (pinhole only)"),
        ));
    }
    let i = y.numbers("intrinsics")?;
    if i.len() != 4 {
        return Err(y.err("intrinsics", "expected [fu, fv, cu, cv]"));
    }
    let res = y.numbers("resolution")?;
    if res.len() != 2 || res.iter().any(|v| *v < 1.0 || v.fract() != 0.0) {
        return Err(y.err("resolution", "expected [width, height] in pixels"));
    }
    let mut camera = Camera::new(i[0], i[1], i[2], i[3], res[0] as usize, res[1] as usize)
        .map_err(|e| y.err("intrinsics", e.to_string()))?;
    if y.get("distortion_coefficients").is_some() {
        let dm = y
            .get("distortion_model")
            .and_then(|v| v.as_str())
            .unwrap_or("radial-tangential")
            .to_string();
        let d = distortion_from(&y, "distortion_coefficients", &dm)?;
        camera = camera
            .with_distortion(d)
            .map_err(|e| y.err("distortion_coefficients", e.to_string()))?;
    }
    let t: Matrix4<f64> = y.matrix::<4, 4>("T_BS")?;
    let r = t.fixed_view::<3, 3>(0, 0).into_owned();
    // Calibrations carry a few digits: orthonormal to 1e-6 is a rotation, re-orthonormalised.
    let err = (r.transpose() * r - nalgebra::Matrix3::identity())
        .abs()
        .max();
    if err > 1e-6 || r.determinant() < 0.0 {
        return Err(y.err(
            "T_BS",
            format!("the rotation is not orthonormal (|RᵀR - I| = {err:.1e})"),
        ));
    }
    let rot = nalgebra::Rotation3::from_matrix(&r).into_inner();
    let t_body_cam = iso_from_rt(&rot, &t.fixed_view::<3, 1>(0, 3).into_owned());
    let rate_hz = y.get("rate_hz").and_then(|v| v.as_f64());
    Ok(AslCamera {
        camera,
        t_body_cam,
        rate_hz,
    })
}

/// The stereo rig of two ASL `sensor.yaml` files: `cam0` is the left camera.
pub fn load_asl_rig(cam0: &Path, cam1: &Path) -> Result<StereoRig> {
    let read = |p: &Path| -> Result<AslCamera> {
        let text = crate::base::file::read_text(p)?;
        parse_asl_camera(&text, &p.display().to_string())
    };
    let (l, r) = (read(cam0)?, read(cam1)?);
    let t_right_left = r.t_body_cam.inverse() * l.t_body_cam;
    StereoRig::from_isometry(l.camera, r.camera, t_right_left).map_err(|e| {
        Error::InvalidCalibration(format!("{} and {}: {e}", cam0.display(), cam1.display()))
    })
}
