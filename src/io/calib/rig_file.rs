//! The project's own rig file, in TOML or YAML (see the module docs of `calib`).

use nalgebra::{Matrix3, Matrix4};
use serde::Deserialize;

use super::parse_err;
use crate::base::error::Result;
use crate::geometry::camera::{Camera, Distortion, StereoRig};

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
pub(super) struct RigFile {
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
    pub(super) fn into_rig(self, name: &str) -> Result<StereoRig> {
        let left = self.left.into_camera(name, "left")?;
        let right = self.right.into_camera(name, "right")?;
        let t = Matrix4::from_fn(|i, j| self.t_right_left[i][j]);
        StereoRig::new(left, right, &t)
            .map_err(|e| parse_err(name, 0, "T_right_left", e.to_string()))
    }
}

/// Writes a rig in the project's TOML rig format (readable by [`load_rig`](super::load_rig)).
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
