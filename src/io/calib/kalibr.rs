//! Kalibr camchains (`cam0`/`cam1`, `T_cn_cnm1`).

use super::yaml::{distortion_from, Yaml};
use crate::base::error::Result;
use crate::geometry::camera::{Camera, StereoRig};

/// Kalibr camchain: `cam0`, `cam1` with `intrinsics: [fu, fv, pu, pv]`, `resolution: [w, h]`,
/// `distortion_model`/`distortion_coeffs`, and `cam1.T_cn_cnm1` (maps cam0 points into cam1).
pub fn parse_kalibr(text: &str, name: &str) -> Result<StereoRig> {
    let y = Yaml::parse(text, name)?;
    let cam = |c: &str| -> Result<Camera> {
        let model = y
            .get(&format!("{c}.camera_model"))
            .and_then(|v| v.as_str())
            .unwrap_or("pinhole");
        if model != "pinhole" {
            return Err(y.err(
                &format!("{c}.camera_model"),
                format!("`{model}` is not supported (pinhole only)"),
            ));
        }
        let i = y.numbers(&format!("{c}.intrinsics"))?;
        let res = y.numbers(&format!("{c}.resolution"))?;
        if i.len() != 4 {
            return Err(y.err(&format!("{c}.intrinsics"), "expected [fu, fv, pu, pv]"));
        }
        if res.len() != 2 {
            return Err(y.err(&format!("{c}.resolution"), "expected [width, height]"));
        }
        let cam = Camera::new(i[0], i[1], i[2], i[3], res[0] as usize, res[1] as usize)
            .map_err(|e| y.err(&format!("{c}.intrinsics"), e.to_string()))?;
        let dpath = format!("{c}.distortion_coeffs");
        if y.get(&dpath).is_none() {
            return Ok(cam);
        }
        let dm = y
            .get(&format!("{c}.distortion_model"))
            .and_then(|v| v.as_str())
            .unwrap_or("radtan")
            .to_string();
        cam.with_distortion(distortion_from(&y, &dpath, &dm)?)
            .map_err(|e| y.err(&dpath, e.to_string()))
    };
    let left = cam("cam0")?;
    let right = cam("cam1")?;
    let t = y.matrix::<4, 4>("cam1.T_cn_cnm1")?;
    StereoRig::new(left, right, &t).map_err(|e| y.err("cam1.T_cn_cnm1", e.to_string()))
}
