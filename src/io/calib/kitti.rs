//! KITTI odometry `calib.txt`: the rectified projection matrices P0 and P1 (labelled, or the
//! two unlabelled lines of the odometry subsets), P = K [I | t], baseline = -P1[0,3] / fx.

use nalgebra::Matrix3;

use super::parse_err;
use crate::base::error::Result;
use crate::geometry::camera::StereoRig;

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
    if !(fx > 0.0 && fx <= crate::geometry::camera::Camera::MAX_FOCAL_PX) {
        return Err(parse_err(
            name,
            l0,
            "P0",
            format!(
                "the focal length must be > 0 and at most {:e} px, got {fx}",
                crate::geometry::camera::Camera::MAX_FOCAL_PX
            ),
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
