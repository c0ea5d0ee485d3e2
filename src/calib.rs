//! Calibration files → `StereoRig`.
//!
//! Formats: KITTI `calib.txt` (`P0:`/`P1:` labelled lines, or the two unlabelled 3x4 lines of the
//! odometry subsets: rectified projection matrices P = K [I | t], baseline = -P1[0,3] / fx), and
//! the project's own rig file in TOML or YAML:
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

/// Calibration file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum CalibFormat {
    Kitti,
    RigToml,
    RigYaml,
}

impl std::str::FromStr for CalibFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "kitti" => Ok(Self::Kitti),
            "toml" | "rig" | "rig-toml" => Ok(Self::RigToml),
            "yaml" | "yml" | "rig-yaml" => Ok(Self::RigYaml),
            other => Err(Error::param(
                "format",
                format!("unknown calibration format `{other}` (kitti, toml, yaml)"),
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
        "yaml" | "yml" => CalibFormat::RigYaml,
        _ => {
            let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
            let numeric = first.split_whitespace().all(|t| t.parse::<f64>().is_ok());
            if first.trim_start().starts_with("P0") || numeric {
                CalibFormat::Kitti
            } else if text.contains("T_right_left") && text.contains('=') {
                CalibFormat::RigToml
            } else {
                CalibFormat::RigYaml
            }
        }
    }
}

/// Reads a calibration file; `format` overrides detection. `width`/`height` are required for
/// KITTI files (which do not store the image size); pass `None` to use KITTI's 1226 x 370
/// odometry size... only when the caller knows nothing better.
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
            parse_kitti(&text, &name, w, h)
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
