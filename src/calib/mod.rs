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

use std::path::Path;

use nalgebra::{Matrix3, Matrix4};
use serde::Deserialize;

use crate::camera::{Camera, Distortion, StereoRig};
use crate::error::{Error, Result};

mod asl;
pub use asl::{load_asl_rig, parse_asl_camera, AslCamera};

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
            let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
            let numeric = first.split_whitespace().all(|t| t.parse::<f64>().is_ok());
            if first.trim_start().starts_with("P0") || numeric {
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

/// `text` with its `%` directive lines (OpenCV's `%YAML:1.0`, which YAML 1.2 parsers reject)
/// blanked: the lines are kept, so error line numbers still match the file.
fn without_directives(text: &str) -> String {
    text.lines()
        .map(|l| {
            if l.trim_start().starts_with('%') {
                ""
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// A YAML document with the text kept for error line numbers.
struct Yaml<'a> {
    name: &'a str,
    text: &'a str,
    root: serde_yaml_ng::Value,
}

impl<'a> Yaml<'a> {
    fn parse(text: &'a str, name: &'a str) -> Result<Self> {
        let root = serde_yaml_ng::from_str(text).map_err(|e| {
            parse_err(
                name,
                e.location().map_or(0, |l| l.line()),
                "yaml",
                e.to_string(),
            )
        })?;
        Ok(Self { name, text, root })
    }
    /// 1-based line of the first `key:` in the text (0 if absent), for error messages.
    fn line_of(&self, key: &str) -> usize {
        let pat = format!("{key}:");
        self.text
            .lines()
            .position(|l| l.trim_start().starts_with(&pat))
            .map_or(0, |i| i + 1)
    }
    fn err(&self, key: &str, reason: impl Into<String>) -> Error {
        parse_err(
            self.name,
            self.line_of(key.rsplit('.').next().unwrap_or(key)),
            key,
            reason,
        )
    }
    /// Looks up a dotted path.
    fn get(&self, path: &str) -> Option<&serde_yaml_ng::Value> {
        path.split('.').try_fold(&self.root, |v, k| v.get(k))
    }
    fn numbers(&self, path: &str) -> Result<Vec<f64>> {
        let v = self.get(path).ok_or_else(|| self.err(path, "missing"))?;
        // OpenCV and ROS matrices are {rows, cols, data: [...]}; Kalibr uses plain (nested) lists.
        let data = v.get("data").unwrap_or(v);
        let mut out = Vec::new();
        flatten_numbers(data, &mut out).map_err(|r| self.err(path, r))?;
        if out.iter().any(|x| !x.is_finite()) {
            return Err(self.err(path, "non-finite value"));
        }
        Ok(out)
    }
    fn matrix<const R: usize, const C: usize>(
        &self,
        path: &str,
    ) -> Result<nalgebra::SMatrix<f64, R, C>> {
        let v = self.numbers(path)?;
        if v.len() != R * C {
            return Err(self.err(
                path,
                format!("expected {R}x{C} = {} numbers, found {}", R * C, v.len()),
            ));
        }
        Ok(nalgebra::SMatrix::<f64, R, C>::from_row_slice(&v))
    }
    fn first_of(&self, paths: &[&'static str]) -> Option<&'static str> {
        paths.iter().copied().find(|p| self.get(p).is_some())
    }
}

fn flatten_numbers(
    v: &serde_yaml_ng::Value,
    out: &mut Vec<f64>,
) -> std::result::Result<(), String> {
    match v {
        serde_yaml_ng::Value::Number(n) => {
            out.push(n.as_f64().ok_or("number out of range")?);
            Ok(())
        }
        serde_yaml_ng::Value::Sequence(s) => s.iter().try_for_each(|x| flatten_numbers(x, out)),
        other => Err(format!("expected numbers, found {other:?}")),
    }
}

fn distortion_from(y: &Yaml<'_>, path: &str, model: &str) -> Result<Distortion> {
    distortion_from_coeffs(&y.numbers(path)?, model).map_err(|e| y.err(path, e))
}

/// A distortion model from its name (OpenCV / ROS / Kalibr spellings) and coefficients.
pub(crate) fn distortion_from_coeffs(
    c: &[f64],
    model: &str,
) -> std::result::Result<Distortion, String> {
    let get = |i: usize| c.get(i).copied().unwrap_or(0.0);
    match model.to_ascii_lowercase().as_str() {
        "radtan" | "radial-tangential" | "plumb_bob" | "rational_polynomial" if c.len() >= 4 => {
            if c.len() > 5 && c[5..].iter().any(|v| *v != 0.0) {
                return Err(
                    "only k1 k2 p1 p2 k3 are supported (rational/thin-prism terms are not)".into(),
                );
            }
            Ok(Distortion::RadTan {
                k1: get(0),
                k2: get(1),
                p1: get(2),
                p2: get(3),
                k3: get(4),
            })
        }
        "equidistant" | "fisheye" | "equi" if c.len() == 4 => Ok(Distortion::Equidistant {
            k1: c[0],
            k2: c[1],
            k3: c[2],
            k4: c[3],
        }),
        _ if c.iter().all(|v| *v == 0.0) => Ok(Distortion::None),
        m => Err(format!(
            "distortion model `{m}` with {} coefficients is not supported",
            c.len()
        )),
    }
}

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
    crate::pose::check_rotation(&r, "R").map_err(|e| y.err("R", e.to_string()))?;
    let iso = crate::pose::iso_from_rt(&r, &nalgebra::Vector3::new(t[0], t[1], t[2]));
    StereoRig::from_isometry(left, right, iso).map_err(|e| y.err("T", e.to_string()))
}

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

/// A stereo rig from the two ROS camera_info YAML files of a calibrated pair
/// (`camera_calibration` output): K, D, the rectification rotations R and the right projection
/// matrix, whose P\[0,3\] = -f' B gives the baseline.
pub fn load_ros_pair(left: &Path, right: &Path) -> Result<StereoRig> {
    let lt = std::fs::read_to_string(left).map_err(|e| Error::io(left, e))?;
    let rt = std::fs::read_to_string(right).map_err(|e| Error::io(right, e))?;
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
        crate::pose::check_rotation(&r, "rectification_matrix")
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
        crate::pose::check_rotation(r, "R")
            .map_err(|e| format!("the {which} rectification rotation R: {e}"))?;
    }
    // p_rect_r = p_rect_l - (B, 0, 0) and p_rect = R p_cam, so p_r = Rrᵀ (Rl p_l - (B, 0, 0)).
    let rot = r_right.transpose() * r_left;
    let t = r_right.transpose() * nalgebra::Vector3::new(-baseline, 0.0, 0.0);
    StereoRig::from_isometry(left, right, crate::pose::iso_from_rt(&rot, &t))
        .map_err(|e| e.to_string())
}

/// Reads a calibration file; `format` overrides detection. `width`/`height` are required for
/// KITTI files (which do not store the image size); pass `None` to use KITTI's 1226 x 370
/// odometry size... only when the caller knows nothing better.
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
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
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

/// Parses KITTI `calib.txt` text: labelled (`P0: ...`, `P1: ...`) or the first two unlabelled lines.
pub fn parse_kitti(text: &str, name: &str, width: usize, height: usize) -> Result<StereoRig> {
    let mut p0: Option<(usize, [f64; 12])> = None;
    let mut p1: Option<(usize, [f64; 12])> = None;
    let mut unlabelled = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (label, rest) = match line.split_once(':') {
            Some((l, r)) => (Some(l.trim()), r),
            None => (None, line),
        };
        let field = label.unwrap_or(if unlabelled.is_empty() { "P0" } else { "P1" });
        if let Some(l) = label {
            if l != "P0" && l != "P1" {
                continue; // P2, P3, Tr, ... are not needed
            }
        }
        let vals: Vec<f64> = rest
            .split_whitespace()
            .map(|t| {
                t.parse::<f64>()
                    .map_err(|_| parse_err(name, i + 1, field, format!("`{t}` is not a number")))
            })
            .collect::<Result<_>>()?;
        if vals.len() != 12 {
            return Err(parse_err(
                name,
                i + 1,
                field,
                format!("expected 12 numbers (3x4 matrix), found {}", vals.len()),
            ));
        }
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(parse_err(name, i + 1, field, "non-finite value"));
        }
        let mut a = [0.0; 12];
        a.copy_from_slice(&vals);
        match label {
            Some("P0") => p0 = Some((i + 1, a)),
            Some("P1") => p1 = Some((i + 1, a)),
            _ => unlabelled.push((i + 1, a)),
        }
    }
    if p0.is_none() && p1.is_none() {
        let mut it = unlabelled.into_iter();
        p0 = it.next();
        p1 = it.next();
    }
    let (l0, p0) =
        p0.ok_or_else(|| parse_err(name, 0, "P0", "missing (need two 3x4 projection matrices)"))?;
    let (l1, p1) =
        p1.ok_or_else(|| parse_err(name, 0, "P1", "missing (need two 3x4 projection matrices)"))?;
    let k_of = |p: &[f64; 12]| Matrix3::new(p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]);
    let (k0, k1) = (k_of(&p0), k_of(&p1));
    if (k0 - k1).amax() > 1e-6 * k0[(0, 0)].abs().max(1.0) {
        return Err(parse_err(
            name,
            l1,
            "P1",
            "left and right intrinsics differ: not a rectified pair",
        ));
    }
    let fx = k0[(0, 0)];
    if !(fx > 0.0) {
        return Err(parse_err(
            name,
            l0,
            "P0",
            format!("focal length must be > 0, got {fx}"),
        ));
    }
    // P = K [I | t]: t_x = P[0,3] / fx (P0's may be non-zero for KITTI's colour cameras).
    let baseline = (p0[3] - p1[3]) / fx;
    if !(baseline > 0.0) {
        return Err(parse_err(
            name,
            l1,
            "P1",
            format!("baseline must be > 0, got {baseline} (is the right camera P1?)"),
        ));
    }
    StereoRig::rectified(&k0, baseline, width, height)
        .map_err(|e| parse_err(name, l0, "P0", e.to_string()))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DistortionSpec {
    model: String,
    coeffs: Vec<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraSpec {
    width: usize,
    height: usize,
    #[serde(rename = "K")]
    k: Option<[[f64; 3]; 3]>,
    fx: Option<f64>,
    fy: Option<f64>,
    cx: Option<f64>,
    cy: Option<f64>,
    distortion: Option<DistortionSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    left: CameraSpec,
    right: CameraSpec,
    #[serde(rename = "T_right_left")]
    t_right_left: [[f64; 4]; 4],
}

impl CameraSpec {
    fn into_camera(self, name: &str, which: &str) -> Result<Camera> {
        let err = |field: &str, r: String| parse_err(name, 0, &format!("{which}.{field}"), r);
        let cam = match (self.k, self.fx, self.fy) {
            (Some(k), _, _) => {
                let m = Matrix3::from_fn(|i, j| k[i][j]);
                Camera::from_k(&m, self.width, self.height).map_err(|e| err("K", e.to_string()))?
            }
            (None, Some(fx), Some(fy)) => {
                let cx = self.cx.unwrap_or((self.width as f64 - 1.0) / 2.0);
                let cy = self.cy.unwrap_or((self.height as f64 - 1.0) / 2.0);
                Camera::new(fx, fy, cx, cy, self.width, self.height)
                    .map_err(|e| err("fx", e.to_string()))?
            }
            _ => return Err(err("K", "give K or fx and fy".into())),
        };
        let Some(d) = self.distortion else {
            return Ok(cam);
        };
        let c = &d.coeffs;
        let model = match (d.model.to_ascii_lowercase().as_str(), c.len()) {
            ("radtan" | "plumb_bob" | "radial-tangential", 4 | 5) => Distortion::RadTan {
                k1: c[0],
                k2: c[1],
                p1: c[2],
                p2: c[3],
                k3: c.get(4).copied().unwrap_or(0.0),
            },
            ("equidistant" | "fisheye" | "kannala-brandt", 4) => Distortion::Equidistant {
                k1: c[0],
                k2: c[1],
                k3: c[2],
                k4: c[3],
            },
            (m, n) => {
                return Err(err(
                    "distortion",
                    format!("model `{m}` with {n} coefficients is not supported"),
                ))
            }
        };
        cam.with_distortion(model)
            .map_err(|e| err("distortion", e.to_string()))
    }

    fn to_spec(cam: &Camera) -> String {
        let d = match cam.distortion {
            Distortion::None => String::new(),
            Distortion::RadTan { k1, k2, p1, p2, k3 } => format!("distortion = {{ model = \"radtan\", coeffs = [{k1:e}, {k2:e}, {p1:e}, {p2:e}, {k3:e}] }}\n"),
            Distortion::Equidistant { k1, k2, k3, k4 } => format!("distortion = {{ model = \"equidistant\", coeffs = [{k1:e}, {k2:e}, {k3:e}, {k4:e}] }}\n"),
        };
        format!(
            "width = {}\nheight = {}\nK = [[{:?}, 0.0, {:?}], [0.0, {:?}, {:?}], [0.0, 0.0, 1.0]]\n{d}",
            cam.width, cam.height, cam.fx, cam.cx, cam.fy, cam.cy
        )
    }
}

impl RigFile {
    fn into_rig(self, name: &str) -> Result<StereoRig> {
        let left = self.left.into_camera(name, "left")?;
        let right = self.right.into_camera(name, "right")?;
        let t = Matrix4::from_fn(|i, j| self.t_right_left[i][j]);
        StereoRig::new(left, right, &t)
            .map_err(|e| parse_err(name, 0, "T_right_left", e.to_string()))
    }
}

/// Writes a rig in the project's TOML rig format (readable by [`load_rig`]).
pub fn rig_to_toml(rig: &StereoRig) -> String {
    let m = rig.t_right_left.to_homogeneous();
    let rows: Vec<String> = (0..4)
        .map(|i| {
            format!(
                "[{:?}, {:?}, {:?}, {:?}]",
                m[(i, 0)],
                m[(i, 1)],
                m[(i, 2)],
                m[(i, 3)]
            )
        })
        .collect();
    // Top-level keys must precede the first [table] in TOML.
    format!(
        "# stereovo rig file\n# T_right_left maps points in the left camera frame into the right camera frame\nT_right_left = [{}]\n\n[left]\n{}\n[right]\n{}",
        rows.join(", "),
        CameraSpec::to_spec(&rig.left),
        CameraSpec::to_spec(&rig.right)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    const OPENCV: &str = "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\nK1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 319.5, 0., 500., 239.5, 0., 0., 1. ]\nD1: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.1, 0.01, 0., 0., 0. ]\nK2: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 505., 0., 320.5, 0., 505., 240.5, 0., 0., 1. ]\nD2: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.12, 0.02, 0., 0., 0. ]\nR: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]\nT: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ -0.12, 0., 0. ]\n";

    const KALIBR: &str = "cam0:\n  camera_model: pinhole\n  intrinsics: [458.654, 457.296, 367.215, 248.375]\n  distortion_model: radtan\n  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n  resolution: [752, 480]\n  rostopic: /cam0/image_raw\ncam1:\n  T_cn_cnm1:\n  - [0.9999972, -0.0023171, -0.0002343, -0.1100741]\n  - [0.0023174, 0.9999834, 0.0053433, 0.0003993]\n  - [0.0002219, -0.0053439, 0.9999857, -0.000853]\n  - [0.0, 0.0, 0.0, 1.0]\n  camera_model: pinhole\n  intrinsics: [457.587, 456.134, 379.999, 255.238]\n  distortion_model: radtan\n  distortion_coeffs: [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]\n  resolution: [752, 480]\n";

    fn ros(name: &str, tx: f64) -> String {
        format!("image_width: 640\nimage_height: 480\ncamera_name: {name}\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.05, 0.01, 0, 0, 0]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [0.9998477, 0, 0.0174524, 0, 1, 0, -0.0174524, 0, 0.9998477]\nprojection_matrix:\n  rows: 3\n  cols: 4\n  data: [480, 0, 320, {tx}, 0, 480, 240, 0, 0, 0, 1, 0]\n")
    }

    #[test]
    fn opencv_kalibr_and_ros_formats() {
        let dir = std::env::temp_dir().join(format!("stereovo-calib-fmt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = write(&dir, "stereo.yml", OPENCV);
        assert_eq!(detect_format(&p, OPENCV), CalibFormat::OpenCv);
        let rig = load_rig(&p, None, None).unwrap();
        assert!(
            (rig.baseline() - 0.12).abs() < 1e-12 && rig.right.fx == 505.0 && !rig.is_rectified()
        );
        assert!(matches!(rig.left.distortion, Distortion::RadTan { k1, .. } if k1 == -0.1));

        let p = write(&dir, "camchain.yaml", KALIBR);
        assert_eq!(detect_format(&p, KALIBR), CalibFormat::Kalibr);
        let rig = load_rig(&p, None, None).unwrap();
        assert!((rig.baseline() - 0.1100775).abs() < 1e-4);
        assert_eq!((rig.left.width, rig.left.height), (752, 480));

        let (l, r) = (
            write(&dir, "left.yaml", &ros("left", 0.0)),
            write(&dir, "right.yaml", &ros("right", -48.0)),
        );
        let rig = load_ros_pair(&l, &r).unwrap();
        assert!((rig.baseline() - 0.1).abs() < 1e-9, "{}", rig.baseline());
        assert!(load_rig(&l, None, None)
            .unwrap_err()
            .to_string()
            .contains("load_ros_pair"));
        let bad_r = write(&dir, "right_bad.yaml", &ros("right", 48.0));
        let e = load_ros_pair(&l, &bad_r).unwrap_err().to_string();
        assert!(
            e.contains("right_bad.yaml") && e.contains("projection_matrix"),
            "{e}"
        );
    }

    #[test]
    fn yaml_errors_name_file_line_and_field() {
        let dir = std::env::temp_dir().join(format!("stereovo-calib-err-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = OPENCV.replace("data: [ -0.12, 0., 0. ]", "data: [ -0.12, 0. ]");
        let e = load_rig(&write(&dir, "s.yml", &bad), None, None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("s.yml:") && e.contains("`T`") && e.contains("3 numbers"),
            "{e}"
        );
        let bad = KALIBR.replace(
            "intrinsics: [458.654, 457.296, 367.215, 248.375]",
            "intrinsics: [458.654, 457.296]",
        );
        let e = load_rig(&write(&dir, "c.yaml", &bad), None, None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("c.yaml:3") && e.contains("cam0.intrinsics"),
            "{e}"
        );
        let bad = OPENCV.replace("K2:", "Kx:");
        let e = load_rig(&write(&dir, "m.yml", &bad), None, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("K2") && e.contains("missing"), "{e}");
    }

    const KITTI: &str = "7.070912e+02 0 6.018873e+02 0 0 7.070912e+02 1.831104e+02 0 0 0 1 0\n7.070912e+02 0 6.018873e+02 -3.798145e+02 0 7.070912e+02 1.831104e+02 0 0 0 1 0";

    #[test]
    fn kitti_unlabelled_and_labelled() {
        let a = parse_kitti(KITTI, "calib.txt", 1226, 370).unwrap();
        assert!((a.baseline() - 0.53715).abs() < 1e-4);
        let labelled = KITTI
            .lines()
            .enumerate()
            .map(|(i, l)| format!("P{i}: {l}"))
            .collect::<Vec<_>>()
            .join("\n")
            + "\nP2: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 1 0 0 0 0 1 0 0 0 0 1 0";
        let b = parse_kitti(&labelled, "calib.txt", 1226, 370).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn kitti_errors_name_line_and_field() {
        let bad = KITTI.replace("-3.798145e+02", "abc");
        let e = parse_kitti(&bad, "c.txt", 1226, 370)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("c.txt:2") && e.contains("P1") && e.contains("abc"),
            "{e}"
        );
        let e = parse_kitti(KITTI.lines().next().unwrap(), "c.txt", 1226, 370)
            .unwrap_err()
            .to_string();
        assert!(e.contains("P1") && e.contains("missing"), "{e}");
        let swapped = KITTI.lines().rev().collect::<Vec<_>>().join("\n");
        assert!(parse_kitti(&swapped, "c.txt", 1226, 370)
            .unwrap_err()
            .to_string()
            .contains("baseline"));
    }

    #[test]
    fn rig_toml_roundtrip_and_yaml() {
        let rig = crate::synth::paper_rig();
        let text = rig_to_toml(&rig);
        let dir = std::env::temp_dir().join(format!("stereovo-calib-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("rig.toml");
        std::fs::write(&p, &text).unwrap();
        let back = load_rig(&p, None, None).unwrap();
        assert!(
            (back.t_right_left.to_homogeneous() - rig.t_right_left.to_homogeneous()).amax() < 1e-12
        );
        assert_eq!(back.left, rig.left);
        let yaml = "left: {width: 640, height: 480, fx: 500, fy: 500}\nright: {width: 640, height: 480, fx: 500, fy: 500, distortion: {model: radtan, coeffs: [-0.1, 0.01, 0, 0]}}\nT_right_left: [[1,0,0,-0.1],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n";
        let py = dir.join("rig.yaml");
        std::fs::write(&py, yaml).unwrap();
        let r = load_rig(&py, None, None).unwrap();
        assert!(!r.is_rectified());
        assert_eq!(r.left.cx, 319.5);
        std::fs::write(&py, "left: {width: 640, height: 480, fx: -5, fy: 500}\nright: {width: 640, height: 480, fx: 500, fy: 500}\nT_right_left: [[1,0,0,-0.1],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n").unwrap();
        let e = load_rig(&py, None, None).unwrap_err().to_string();
        assert!(e.contains("left.fx") && e.contains("> 0"), "{e}");
        std::fs::write(
            &py,
            "left: {width: 640, height: 480, fx: 5, fy: 500}\nright: {width: 640\n",
        )
        .unwrap();
        assert!(matches!(
            load_rig(&py, None, None),
            Err(Error::Parse { .. })
        ));
    }
}
