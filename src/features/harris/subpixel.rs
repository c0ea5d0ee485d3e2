//! Förstner sub-pixel refinement (the point minimising the sum of squared distances to the
//! edge lines through the window, as cv2.cornerSubPix does).

use super::response::sobel_at;
use crate::base::image::ImageView;

pub(super) const FORSTNER_RADIUS: usize = 5;

/// Gaussian window weights (sigma = 0.6 r) of the Förstner refinement, row-major (2r+1)².
pub(super) fn forstner_weights(r: usize) -> Vec<f64> {
    let sigma2 = (r as f64 * 0.6).powi(2);
    let side = 2 * r + 1;
    (0..side * side)
        .map(|i| {
            let (dx, dy) = ((i % side) as f64 - r as f64, (i / side) as f64 - r as f64);
            (-(dx * dx + dy * dy) / (2.0 * sigma2)).exp()
        })
        .collect()
}

/// Förstner / cornerSubPix refinement: q = (Σ w g gᵀ)⁻¹ Σ w g gᵀ p over a (2r+1)² window,
/// iterated on the window centre. Returns `None` when the tensor is singular or the point moves
/// more than one pixel (not a corner).
pub(super) fn forstner_refine(
    img: &ImageView<'_>,
    ix: usize,
    iy: usize,
    weights: &[f64],
) -> Option<(f32, f32)> {
    let side = (weights.len() as f64).sqrt() as usize;
    let r = side / 2;
    let (w, h) = (img.width(), img.height());
    if ix < r + 1 || iy < r + 1 || ix + r + 1 >= w || iy + r + 1 >= h {
        return None;
    }
    let (mut a, mut b, mut c, mut bx, mut by) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
    for y in iy - r..=iy + r {
        for x in ix - r..=ix + r {
            let (dx, dy) = (x as f64 - ix as f64, y as f64 - iy as f64);
            let wgt = weights[(y + r - iy) * side + (x + r - ix)];
            // Interior pixels (checked above), so the gradients are those of `sobel_into`.
            let (gu, gv) = sobel_at(img, x, y);
            let (u, v) = (gu as f64, gv as f64);
            let (uu, vv, uv) = (wgt * u * u, wgt * v * v, wgt * u * v);
            a += uu;
            b += uv;
            c += vv;
            bx += uu * dx + uv * dy;
            by += uv * dx + vv * dy;
        }
    }
    let det = a * c - b * b;
    if det.abs() < 1e-9 * (a + c).powi(2).max(1e-30) {
        return None;
    }
    let qx = (c * bx - b * by) / det;
    let qy = (a * by - b * bx) / det;
    if qx.abs() > 1.0 || qy.abs() > 1.0 {
        return None;
    }
    Some(((ix as f64 + qx) as f32, (iy as f64 + qy) as f32))
}
