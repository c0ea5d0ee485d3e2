//! Pairs of ROS camera_info files (`camera_calibration` output: K, D, R, P).

use std::path::Path;

use nalgebra::Matrix3;

use super::yaml::{distortion_from, Yaml};
use crate::base::error::Result;
use crate::geometry::camera::{Camera, StereoRig};

/// A stereo rig from the two ROS camera_info YAML files of a calibrated pair
/// (`camera_calibration` output): K, D, the rectification rotations R and the right projection
/// matrix, whose P\[0,3\] = -f' B gives the baseline.
pub fn load_ros_pair(left: &Path, right: &Path) -> Result<StereoRig> {
    let lt = crate::base::file::read_text(left)?;
    let rt = crate::base::file::read_text(right)?;
    let (ln, rn) = (left.display().to_string(), right.display().to_string());
    let (ly, ry) = (Yaml::parse(&lt, &ln)?, Yaml::parse(&rt, &rn)?);
    type Info = (Camera, Matrix3<f64>, nalgebra::SMatrix<f64, 3, 4>);
    let cam = |y: &Yaml<'_>| -> Result<Info> {
        let dim = |k: &str| {
            y.get(k)
                .and_then(|v| v.as_u64())
                .map(|v| v as usize)
                .ok_or_else(|| y.err(k, "missing"))
        };
        let (w, h) = (dim("image_width")?, dim("image_height")?);
        let k = y.matrix::<3, 3>("camera_matrix")?;
        let mut c = Camera::from_k(&k, w, h).map_err(|e| y.err("camera_matrix", e.to_string()))?;
        if y.get("distortion_coefficients").is_some() {
            let model = y
                .get("distortion_model")
                .and_then(|v| v.as_str())
                .unwrap_or("plumb_bob")
                .to_string();
            let d = distortion_from(y, "distortion_coefficients", &model)?;
            c = c
                .with_distortion(d)
                .map_err(|e| y.err("distortion_coefficients", e.to_string()))?;
        }
        let r = y.matrix::<3, 3>("rectification_matrix")?;
        crate::geometry::pose::check_rotation(&r, "rectification_matrix")
            .map_err(|e| y.err("rectification_matrix", e.to_string()))?;
        Ok((c, r, y.matrix::<3, 4>("projection_matrix")?))
    };
    let (lc, rl, _) = cam(&ly)?;
    let (rc, rr, pr) = cam(&ry)?;
    ros_stereo_rig(lc, &rl, rc, &rr, &pr).map_err(|e| ry.err("projection_matrix", e))
}

/// The rig of a ROS stereo calibration: the two raw cameras, their rectification rotations R
/// (raw → rectified) and the right projection matrix P, whose P\[0,3\] = -f' B gives the
/// baseline B along the rectified x axis.
pub(crate) fn ros_stereo_rig(
    left: Camera,
    r_left: &Matrix3<f64>,
    right: Camera,
    r_right: &Matrix3<f64>,
    p_right: &nalgebra::SMatrix<f64, 3, 4>,
) -> std::result::Result<StereoRig, String> {
    let baseline = -p_right[(0, 3)] / p_right[(0, 0)];
    if !(baseline.is_finite() && baseline > 0.0) {
        return Err(format!(
            "P[0,3] must be -fx * baseline < 0 for the right camera (baseline {baseline}); \
             are the left and right cameras swapped?"
        ));
    }
    for (which, r) in [("left", r_left), ("right", r_right)] {
        crate::geometry::pose::check_rotation(r, "R")
            .map_err(|e| format!("the {which} rectification rotation R: {e}"))?;
    }
    // p_rect_r = p_rect_l - (B, 0, 0) and p_rect = R p_cam, so p_r = Rrᵀ (Rl p_l - (B, 0, 0)).
    let rot = r_right.transpose() * r_left;
    let t = r_right.transpose() * nalgebra::Vector3::new(-baseline, 0.0, 0.0);
    StereoRig::from_isometry(left, right, crate::geometry::pose::iso_from_rt(&rot, &t))
        .map_err(|e| e.to_string())
}
