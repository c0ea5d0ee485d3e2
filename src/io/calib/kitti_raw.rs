//! KITTI raw drives' `calib_cam_to_cam.txt`: the rectified grey pair (`P_rect_00`,
//! `P_rect_01`, `S_rect_00`) for the rectified drives, and the raw pair (`K`, `D`, `S`, `R`, `T`
//! of cameras 00 and 01) for the `_extract` drives.

use std::path::Path;

use crate::base::error::{Error, Result};
use crate::geometry::camera::StereoRig;

/// The raw grey pair of a KITTI raw `calib_cam_to_cam.txt`: `K_0x` (3x3), `D_0x` (k1 k2 p1 p2
/// k3), `S_0x` (the raw image size) and `R_0x`/`T_0x`, which map camera-0 points into camera x
/// (x_x = R_0x x_0 + T_0x), so T_right_left = T_01 · T_00⁻¹.
pub(crate) fn parse_cam_to_cam_raw(path: &Path) -> Result<StereoRig> {
    use nalgebra::{Matrix3, Vector3};
    let text = crate::base::file::read_text(path)?;
    let name = path.display().to_string();
    let field = |key: &str, n: usize| -> Result<Vec<f64>> {
        let prefix = format!("{key}:");
        let (i, line) = text
            .lines()
            .enumerate()
            .find(|(_, l)| l.trim_start().starts_with(&prefix))
            .ok_or_else(|| Error::Parse {
                path: name.clone(),
                line: 0,
                field: key.into(),
                reason: "missing (an `_extract` drive needs the raw calibration)".into(),
            })?;
        let v: Vec<f64> = line.trim_start()[prefix.len()..]
            .split_whitespace()
            .filter_map(|s| s.parse().ok())
            .collect();
        if v.len() != n {
            return Err(Error::Parse {
                path: name.clone(),
                line: i + 1,
                field: key.into(),
                reason: format!("expected {n} numbers, found {}", v.len()),
            });
        }
        Ok(v)
    };
    let camera =
        |c: &str| -> Result<(crate::geometry::camera::Camera, crate::geometry::pose::Pose)> {
            let k = Matrix3::from_row_slice(&field(&format!("K_{c}"), 9)?);
            let d = field(&format!("D_{c}"), 5)?;
            let s = field(&format!("S_{c}"), 2)?;
            let bad = |f: &str, e: String| Error::Parse {
                path: name.clone(),
                line: 0,
                field: format!("{f}_{c}"),
                reason: e,
            };
            let cam = crate::geometry::camera::Camera::from_k(&k, s[0] as usize, s[1] as usize)
                .map_err(|e| bad("K", e.to_string()))?
                .with_distortion(
                    super::distortion_from_coeffs(&d, "plumb_bob").map_err(|e| bad("D", e))?,
                )
                .map_err(|e| bad("D", e.to_string()))?;
            let r = Matrix3::from_row_slice(&field(&format!("R_{c}"), 9)?);
            crate::geometry::pose::check_rotation(&r, "R").map_err(|e| bad("R", e.to_string()))?;
            let t = field(&format!("T_{c}"), 3)?;
            let iso = crate::geometry::pose::iso_from_rt(&r, &Vector3::new(t[0], t[1], t[2]));
            Ok((cam, crate::geometry::pose::Pose(iso)))
        };
    let (left, t00) = camera("00")?;
    let (right, t01) = camera("01")?;
    StereoRig::from_isometry(left, right, t01.0 * t00.0.inverse()).map_err(|e| Error::Parse {
        path: name.clone(),
        line: 0,
        field: "T_01".into(),
        reason: e.to_string(),
    })
}

/// The rectified grey pair of a KITTI raw `calib_cam_to_cam.txt`: `P_rect_00`, `P_rect_01`
/// (read as KITTI's P0 / P1, lines kept so errors name the file's line) and `S_rect_00`.
pub(crate) fn parse_cam_to_cam(path: &Path) -> Result<StereoRig> {
    let text = crate::base::file::read_text(path)?;
    let name = path.display().to_string();
    let mut size = None;
    let mut kept = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if let Some(rest) = t.strip_prefix("S_rect_00:") {
            let v: Vec<f64> = rest
                .split_whitespace()
                .filter_map(|s| s.parse().ok())
                .collect();
            match v[..] {
                [w, h] if w >= 1.0 && h >= 1.0 => size = Some((w as usize, h as usize)),
                _ => {
                    return Err(Error::Parse {
                        path: name,
                        line: i + 1,
                        field: "S_rect_00".into(),
                        reason: "expected the width and height".into(),
                    })
                }
            }
        }
        kept.push(if let Some(r) = t.strip_prefix("P_rect_00:") {
            format!("P0:{r}")
        } else if let Some(r) = t.strip_prefix("P_rect_01:") {
            format!("P1:{r}")
        } else {
            String::new()
        });
    }
    let (w, h) = size.ok_or_else(|| Error::Parse {
        path: name.clone(),
        line: 0,
        field: "S_rect_00".into(),
        reason: "missing: the rectified image size".into(),
    })?;
    super::parse_kitti(&kept.join("\n"), &name, w, h)
}
