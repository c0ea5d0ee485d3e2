//! Calibration files → `StereoRig`.
//!
//! Formats: KITTI `calib.txt` (`P0:`/`P1:` labelled lines, or the two unlabelled 3x4 lines of the
//! odometry subsets: rectified projection matrices P = K [I | t], baseline = -P1\[0,3\] / fx),
//! OpenCV FileStorage stereo YAML (`K1 D1 K2 D2 R T`), Kalibr camchains (`T_cn_cnm1`), pairs of
//! ROS camera_info files ([`load_ros_pair`]), and the project's own rig file in TOML or YAML:
//!
//! ```toml
//! # stereovo rig file; units are whatever T_right_left uses (m, cm...)
//! [left]
//! width = 1226
//! height = 370
//! K = [[707.09, 0, 601.89], [0, 707.09, 183.11], [0, 0, 1]]
//! # optional: distortion = { model = "radtan", coeffs = [k1, k2, p1, p2, k3] }  (or "equidistant", k1..k4)
//! [right]
//! width = 1226
//! height = 370
//! K = [[707.09, 0, 601.89], [0, 707.09, 183.11], [0, 0, 1]]
//! # maps points in the left camera frame into the right camera frame
//! T_right_left = [[1, 0, 0, -0.537], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
//! ```
//! Errors name the file, the line and the field.
//!
//! One file per format: `kitti`, `kitti_raw`, `opencv`, `kalibr`, `ros`, `rig_file` and `asl`
//! (EuRoC's sensor.yaml), with the YAML reading they share in `yaml`.

use std::path::Path;

use crate::base::error::{Error, Result};
use crate::geometry::camera::StereoRig;

mod asl;
mod kalibr;
mod kitti;
pub(crate) mod kitti_raw;
mod opencv;
mod rig_file;
mod ros;
#[cfg(test)]
mod tests;
mod yaml;

pub use asl::{load_asl_rig, parse_asl_camera, AslCamera};
pub use kalibr::parse_kalibr;
pub use kitti::parse_kitti;
pub use opencv::parse_opencv;
pub use rig_file::rig_to_toml;
use rig_file::RigFile;
pub use ros::load_ros_pair;
#[cfg(feature = "bags")]
pub(crate) use ros::ros_stereo_rig;
pub(crate) use yaml::distortion_from_coeffs;

/// Calibration file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum CalibFormat {
    /// KITTI `calib.txt`: P0/P1 (labelled, or the two unlabelled lines).
    Kitti,
    /// A stereovo rig file in TOML (`rig_to_toml`).
    RigToml,
    /// A stereovo rig file in YAML.
    RigYaml,
    /// OpenCV FileStorage stereo YAML (`K1 D1 K2 D2 R T`, or `M1`/`M2`).
    OpenCv,
    /// Kalibr camchain (`cam0`/`cam1` with `intrinsics`, `distortion_coeffs`, `T_cn_cnm1`).
    Kalibr,
    /// A pair of ROS camera_info YAML files (see [`load_ros_pair`]).
    Ros,
}

impl std::str::FromStr for CalibFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "kitti" => Ok(Self::Kitti),
            "toml" | "rig" | "rig-toml" => Ok(Self::RigToml),
            "yaml" | "yml" | "rig-yaml" => Ok(Self::RigYaml),
            "opencv" => Ok(Self::OpenCv),
            "kalibr" => Ok(Self::Kalibr),
            "ros" => Ok(Self::Ros),
            other => Err(Error::param(
                "format",
                format!(
                    "unknown calibration format `{other}` (kitti, toml, yaml, opencv, kalibr, ros)"
                ),
            )),
        }
    }
}

fn parse_err(path: &str, line: usize, field: &str, reason: impl Into<String>) -> Error {
    Error::Parse {
        path: path.to_string(),
        line,
        field: field.to_string(),
        reason: reason.into(),
    }
}

/// Guesses the format from the extension and content.
pub fn detect_format(path: &Path, text: &str) -> CalibFormat {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "toml" => CalibFormat::RigToml,
        "yaml" | "yml" => yaml_flavour(text),
        _ => {
            // The first line that is not blank or a comment: a KITTI `Pn:` label (in any
            // order) or a row of numbers.
            let first = text
                .lines()
                .map(str::trim)
                .find(|l| !l.is_empty() && !l.starts_with('#'))
                .unwrap_or("");
            let numeric = first.split_whitespace().all(|t| t.parse::<f64>().is_ok());
            let kitti_label = first.split_once(':').is_some_and(|(l, _)| {
                let l = l.trim();
                l.len() >= 2 && l.starts_with('P') && l[1..].chars().all(|c| c.is_ascii_digit())
            });
            if kitti_label || numeric {
                CalibFormat::Kitti
            } else if text.contains("T_right_left") && text.contains('=') {
                CalibFormat::RigToml
            } else {
                yaml_flavour(text)
            }
        }
    }
}

/// Which YAML calibration this is, from its content.
fn yaml_flavour(text: &str) -> CalibFormat {
    if text.contains("opencv-matrix") || text.trim_start().starts_with("%YAML:1.0") {
        CalibFormat::OpenCv
    } else if text.contains("T_cn_cnm1") || (text.contains("cam0:") && text.contains("intrinsics"))
    {
        CalibFormat::Kalibr
    } else if text.contains("camera_matrix") && text.contains("projection_matrix") {
        CalibFormat::Ros
    } else {
        CalibFormat::RigYaml
    }
}

/// For calibrations that record no image size (KITTI `calib.txt`): an error when a camera's
/// principal point lies outside its image, naming both; a warning (returned) when it lies
/// far from the image centre (more than 15 % of the width or height), which usually means
/// the images are not the size the calibration was made for.
pub fn principal_point_check(rig: &StereoRig) -> Result<Option<String>> {
    let mut warning = None;
    for (which, c) in [("left", &rig.left), ("right", &rig.right)] {
        let (w, h) = (c.width as f64, c.height as f64);
        if !(c.cx >= 0.0 && c.cx <= w - 1.0 && c.cy >= 0.0 && c.cy <= h - 1.0) {
            return Err(Error::InvalidCalibration(format!(
                "the {which} principal point ({:.1}, {:.1}) lies outside the {}x{} image: the \
                 images are not the size this calibration was made for",
                c.cx, c.cy, c.width, c.height
            )));
        }
        let (dx, dy) = (c.cx - (w - 1.0) / 2.0, c.cy - (h - 1.0) / 2.0);
        if warning.is_none() && (dx.abs() > 0.15 * w || dy.abs() > 0.15 * h) {
            warning = Some(format!(
                "the {which} principal point ({:.1}, {:.1}) is {:+.0} px / {:+.0} px from the centre \
                 of the {}x{} image ({:.0} % / {:.0} % of its size): are the images the size the \
                 calibration was made for?",
                c.cx,
                c.cy,
                dx,
                dy,
                c.width,
                c.height,
                100.0 * dx.abs() / w,
                100.0 * dy.abs() / h
            ));
        }
    }
    Ok(warning)
}

/// Reads a rig from a calibration file; `format` `None` detects it from the name and
/// contents. KITTI's `calib.txt` records no size: pass `image_size` (e.g. the first image's).
pub fn load_rig(
    path: &Path,
    format: Option<CalibFormat>,
    image_size: Option<(usize, usize)>,
) -> Result<StereoRig> {
    let text = crate::base::file::read_text(path)?;
    let fmt = format.unwrap_or_else(|| detect_format(path, &text));
    let name = path.display().to_string();
    match fmt {
        CalibFormat::Kitti => {
            let (w, h) = image_size.ok_or_else(|| {
                Error::param(
                    "image_size",
                    "KITTI calib.txt has no image size; give it (e.g. from the first image)",
                )
            })?;
            let rig = parse_kitti(&text, &name, w, h)?;
            // calib.txt records no size: a principal point outside the image is the one
            // sign that the images are not the calibrated ones.
            principal_point_check(&rig).map(|_| rig)
        }
        CalibFormat::RigToml => {
            let f: RigFile = toml::from_str(&text).map_err(|e| {
                let line = e.span().map_or(0, |s| {
                    text[..s.start.min(text.len())].lines().count().max(1)
                });
                parse_err(&name, line, "rig", e.message().to_string())
            })?;
            f.into_rig(&name)
        }
        CalibFormat::RigYaml => {
            let f: RigFile = serde_yaml_ng::from_str(&text).map_err(|e| {
                let line = e.location().map_or(0, |l| l.line());
                parse_err(&name, line, "rig", e.to_string())
            })?;
            f.into_rig(&name)
        }
        CalibFormat::OpenCv => parse_opencv(&text, &name, image_size),
        CalibFormat::Kalibr => parse_kalibr(&text, &name),
        CalibFormat::Ros => Err(parse_err(
            &name,
            0,
            "camera_info",
            "a ROS camera_info file holds one camera: load the pair with load_ros_pair(left, right)",
        )),
    }
}
