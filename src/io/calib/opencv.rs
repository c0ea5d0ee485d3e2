//! OpenCV FileStorage stereo calibration (`cv::stereoCalibrate` output, `K1 D1 K2 D2 R T`).

use super::yaml::{distortion_from, without_directives, Yaml};
use crate::base::error::Result;
use crate::geometry::camera::{Camera, StereoRig};

/// OpenCV FileStorage stereo calibration (`cv::stereoCalibrate` output): `K1 D1 K2 D2 R T`
/// (or `M1 M2`), x_right = R x_left + T. The image size comes from `image_width`/`image_height`,
/// `imageSize`/`image_size`, or the caller.
pub fn parse_opencv(
    text: &str,
    name: &str,
    image_size: Option<(usize, usize)>,
) -> Result<StereoRig> {
    // FileStorage's `!!opencv-matrix` tags are not YAML 1.2 either.
    let cleaned: String = without_directives(text)
        .replace("!!opencv-matrix", "")
        .replace("!!opencv-nd-matrix", "");
    let y = Yaml::parse(&cleaned, name)?;
    let size = match (
        y.get("image_width"),
        y.get("image_height"),
        y.first_of(&["imageSize", "image_size"]),
    ) {
        (Some(w), Some(h), _) => (
            w.as_u64().unwrap_or(0) as usize,
            h.as_u64().unwrap_or(0) as usize,
        ),
        (_, _, Some(k)) => {
            let v = y.numbers(k)?;
            if v.len() != 2 {
                return Err(y.err(k, "expected [width, height]"));
            }
            (v[0] as usize, v[1] as usize)
        }
        _ => image_size.ok_or_else(|| y.err("image_width", "missing; give the image size"))?,
    };
    let kl = y
        .first_of(&["K1", "M1", "cameraMatrix1"])
        .ok_or_else(|| y.err("K1", "missing (K1 or M1)"))?;
    let kr = y
        .first_of(&["K2", "M2", "cameraMatrix2"])
        .ok_or_else(|| y.err("K2", "missing (K2 or M2)"))?;
    let mk = |k: &str, d: Option<&'static str>| -> Result<Camera> {
        let km = y.matrix::<3, 3>(k)?;
        let cam = Camera::from_k(&km, size.0, size.1).map_err(|e| y.err(k, e.to_string()))?;
        match d {
            Some(d) => {
                let n = y.numbers(d)?.len();
                let model = if n == 4 && y.get("fisheye").is_some() {
                    "fisheye"
                } else {
                    "plumb_bob"
                };
                cam.with_distortion(distortion_from(&y, d, model)?)
                    .map_err(|e| y.err(d, e.to_string()))
            }
            None => Ok(cam),
        }
    };
    let left = mk(kl, y.first_of(&["D1", "distCoeffs1"]))?;
    let right = mk(kr, y.first_of(&["D2", "distCoeffs2"]))?;
    let r = y.matrix::<3, 3>("R")?;
    let t = y.numbers("T")?;
    if t.len() != 3 {
        return Err(y.err("T", format!("expected 3 numbers, found {}", t.len())));
    }
    crate::geometry::pose::check_rotation(&r, "R").map_err(|e| y.err("R", e.to_string()))?;
    let iso = crate::geometry::pose::iso_from_rt(&r, &nalgebra::Vector3::new(t[0], t[1], t[2]));
    StereoRig::from_isometry(left, right, iso).map_err(|e| y.err("T", e.to_string()))
}
