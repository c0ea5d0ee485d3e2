//! Triangulation in the rectified frame: Z = f·b / (d - δ - κ·x_r²), X = (u - cx) Z / fx,
//! Y = (v - cy) Z / fy (the paper's eq. 2 with its stereo geometry; δ and κ the rig's disparity
//! offset and its growth with the right column's x_r², 0 for a calibration taken as exact), plus the first-order depth uncertainty
//! σ_Z = Z² σ_d / (f b) used to weight correspondences.

use nalgebra::Vector3;

use crate::geometry::RectifiedStereo;

/// The 3-D point (rectified left frame) of left pixel (u, v) with observed disparity d; `None`
/// if d - δ <= 0.
#[inline]
pub fn triangulate(g: &RectifiedStereo, u: f64, v: f64, d: f64) -> Option<Vector3<f64>> {
    // The observed disparity less the calibration's offset.
    let mut d = d - g.disparity_offset;
    if g.disparity_curvature != 0.0 {
        // ... and its growth with the right column's x_r², read at the true right column
        // (fixed-point steps from the column corrected by δ: each shrinks the error by
        // 2κ·x_r/f, below 1e-2; three leave some 1e-6 px).
        let d0 = d;
        for _ in 0..3 {
            let xr = (u - d - g.cx) / g.fx;
            d = d0 - g.disparity_curvature * xr * xr;
        }
    }
    if !(d > 0.0) {
        return None;
    }
    let z = g.fx * g.baseline / d;
    Some(Vector3::new(
        (u - g.cx) * z / g.fx,
        (v - g.cy) * z / g.fy,
        z,
    ))
}

/// Projects a rectified-left point into the left and right rectified images:
/// (u_left, v, u_right). `None` behind the cameras.
#[inline]
pub fn project_stereo(g: &RectifiedStereo, p: &Vector3<f64>) -> Option<[f64; 3]> {
    if p.z <= 1e-12 {
        return None;
    }
    let iz = 1.0 / p.z;
    Some([
        g.fx * p.x * iz + g.cx,
        g.fy * p.y * iz + g.cy,
        right_column(g, p.x - g.baseline, iz),
    ])
}

/// The right image's column of a point `x_b` right of the right camera at inverse depth `iz`:
/// f·x_r + c_x less the disparity offset δ + κ·x_r², x_r = x_b·iz.
#[inline]
fn right_column(g: &RectifiedStereo, x_b: f64, iz: f64) -> f64 {
    let u = g.fx * x_b * iz + g.cx - g.disparity_offset;
    if g.disparity_curvature != 0.0 {
        let xr = x_b * iz;
        u - g.disparity_curvature * xr * xr
    } else {
        u
    }
}

/// Standard deviation of depth for a disparity standard deviation `sigma_d` (px).
#[inline]
pub fn depth_sigma(g: &RectifiedStereo, z: f64, sigma_d: f64) -> f64 {
    z * z * sigma_d / (g.fx * g.baseline)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangulate_inverts_projection() {
        let g = RectifiedStereo {
            fx: 707.0,
            fy: 707.0,
            cx: 601.0,
            cy: 183.0,
            baseline: 0.537,
            width: 1226,
            height: 370,
            disparity_offset: 0.0,
            disparity_curvature: 0.0,
        };
        let p = Vector3::new(1.5, -0.4, 12.0);
        let [u, v, ur] = project_stereo(&g, &p).unwrap();
        let q = triangulate(&g, u, v, u - ur).unwrap();
        assert!((p - q).norm() < 1e-9);
        assert!(triangulate(&g, u, v, 0.0).is_none());
        assert!((depth_sigma(&g, 12.0, 0.1) - 144.0 * 0.1 / (707.0 * 0.537)).abs() < 1e-12);
        // With a disparity offset and its growth across the image (3 px each, a convergence
        // 0.24° off, more than the self-calibration corrects): still the inverse, to 1e-6 of
        // the depth at the image's edge.
        let g = RectifiedStereo {
            disparity_offset: 3.0,
            disparity_curvature: 3.0,
            ..g
        };
        for p in [Vector3::new(1.5, -0.4, 12.0), Vector3::new(-9.0, 1.0, 11.0)] {
            let [u, v, ur] = project_stereo(&g, &p).unwrap();
            let q = triangulate(&g, u, v, u - ur).unwrap();
            assert!((p - q).norm() < 1e-6 * p.z, "{p} {q}");
        }
    }
}
