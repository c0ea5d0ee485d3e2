//! The YAML reading shared by the OpenCV, Kalibr and ROS formats: a document that keeps its
//! text for error line numbers, numeric matrices, and distortion models by their names.

use super::parse_err;
use crate::base::error::{Error, Result};
use crate::geometry::camera::Distortion;

/// `text` with its `%` directive lines (OpenCV's `%YAML:1.0`, which YAML 1.2 parsers reject)
/// blanked: the lines are kept, so error line numbers still match the file.
pub(super) fn without_directives(text: &str) -> String {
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
pub(super) struct Yaml<'a> {
    name: &'a str,
    text: &'a str,
    root: serde_yaml_ng::Value,
}

impl<'a> Yaml<'a> {
    pub(super) fn parse(text: &'a str, name: &'a str) -> Result<Self> {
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
    pub(super) fn line_of(&self, key: &str) -> usize {
        let pat = format!("{key}:");
        self.text
            .lines()
            .position(|l| l.trim_start().starts_with(&pat))
            .map_or(0, |i| i + 1)
    }
    pub(super) fn err(&self, key: &str, reason: impl Into<String>) -> Error {
        parse_err(
            self.name,
            self.line_of(key.rsplit('.').next().unwrap_or(key)),
            key,
            reason,
        )
    }
    /// Looks up a dotted path.
    pub(super) fn get(&self, path: &str) -> Option<&serde_yaml_ng::Value> {
        path.split('.').try_fold(&self.root, |v, k| v.get(k))
    }
    pub(super) fn numbers(&self, path: &str) -> Result<Vec<f64>> {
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
    pub(super) fn matrix<const R: usize, const C: usize>(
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
    pub(super) fn first_of(&self, paths: &[&'static str]) -> Option<&'static str> {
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

pub(super) fn distortion_from(y: &Yaml<'_>, path: &str, model: &str) -> Result<Distortion> {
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
