//! QUEST, Shuster & Oh (1981), "Three-axis attitude determination from vector observations".
//!
//! Finds the rotation R minimising Wahba's loss Σ aᵢ |bᵢ - R rᵢ|² (here b = current, r = reference
//! vectors). With B = Σ aᵢ bᵢ rᵢᵀ, S = B + Bᵀ, σ = tr B, Z = (B₂₃-B₃₂, B₃₁-B₁₃, B₁₂-B₂₁)ᵀ, the
//! largest eigenvalue λ of Davenport's K matrix is the root of the characteristic equation
//!   λ⁴ - (a+b) λ² - c λ + (a b + c σ - d) = 0,
//!   a = σ² - κ, b = σ² + ZᵀZ, c = Δ + ZᵀSZ, d = ZᵀS²Z, κ = tr adj S, Δ = det S,
//! found by Newton-Raphson from λ₀ = Σ aᵢ|bᵢ||rᵢ|. The optimal quaternion is (X, γ) with
//! X = (αI + βS + S²) Z, γ = (λ+σ) α - Δ, α = λ² - σ² + κ, β = λ - σ. When γ is near zero
//! (rotation near 180°) the reference frame is first turned by 180° about the axis that makes
//! γ largest (Shuster's method of sequential rotations) and the turn is undone afterwards.
//! Applied to centred point sets this is the closed-form 3-D-3-D alignment of the paper.

use nalgebra::{Matrix3, Vector3};

use crate::base::error::{Error, EstimationFailure, Result};

/// Outcome of the characteristic-equation solve on one (possibly pre-rotated) frame.
struct QuestSolution {
    /// Hamilton quaternion (w, x, y, z) with v_b ≈ R v_r, not yet normalised.
    q: [f64; 4],
    /// |γ| before normalisation. Rotating the reference frame leaves K's eigenvalues, and so the
    /// size of the adjugate, unchanged; |γ| is then proportional to |q₄| of that frame.
    conditioning: f64,
}

fn solve(b: &Matrix3<f64>, lambda0: f64) -> Option<QuestSolution> {
    let s = b + b.transpose();
    let sigma = b.trace();
    let z = Vector3::new(
        b[(1, 2)] - b[(2, 1)],
        b[(2, 0)] - b[(0, 2)],
        b[(0, 1)] - b[(1, 0)],
    );
    let delta = s.determinant();
    // tr adj S = sum of the principal 2x2 minors.
    let kappa = s[(1, 1)] * s[(2, 2)] - s[(1, 2)] * s[(2, 1)] + s[(0, 0)] * s[(2, 2)]
        - s[(0, 2)] * s[(2, 0)]
        + s[(0, 0)] * s[(1, 1)]
        - s[(0, 1)] * s[(1, 0)];
    let sz = s * z;
    let a = sigma * sigma - kappa;
    let bb = sigma * sigma + z.dot(&z);
    let c = delta + z.dot(&sz);
    let d = sz.dot(&sz);
    let f = |l: f64| l.powi(4) - (a + bb) * l * l - c * l + (a * bb + c * sigma - d);
    let df = |l: f64| 4.0 * l.powi(3) - 2.0 * (a + bb) * l - c;
    let mut lambda = lambda0;
    for _ in 0..100 {
        let dl = df(lambda);
        if dl.abs() < 1e-300 {
            break;
        }
        let step = f(lambda) / dl;
        lambda -= step;
        if step.abs() <= 1e-15 * lambda0.abs().max(1e-300) {
            break;
        }
    }
    if !lambda.is_finite() {
        return None;
    }
    let alpha = lambda * lambda - sigma * sigma + kappa;
    let beta = lambda - sigma;
    let gamma = (lambda + sigma) * alpha - delta;
    let x = (Matrix3::identity() * alpha + s * beta + s * s) * z;
    let norm = (gamma * gamma + x.norm_squared()).sqrt();
    if !(norm.is_finite() && norm > 0.0) {
        return None;
    }
    // Shuster's (X, γ) is the attitude quaternion of A = R in the passive (JPL) convention;
    // the Hamilton quaternion of the same R has the opposite vector part.
    Some(QuestSolution {
        q: [gamma / norm, -x.x / norm, -x.y / norm, -x.z / norm],
        conditioning: gamma.abs(),
    })
}

/// The 180° turn about axis k (0 = x, 1 = y, 2 = z) as a diagonal matrix.
fn half_turn(k: usize) -> Matrix3<f64> {
    let mut m = Matrix3::from_diagonal_element(-1.0);
    m[(k, k)] = 1.0;
    m
}

fn quat_to_matrix(q: [f64; 4]) -> Matrix3<f64> {
    crate::geometry::pose::rotation_from_wxyz(q)
}

/// Rotation R with `v_cur ≈ R v_ref` minimising the weighted Wahba loss, as a Hamilton quaternion
/// (w, x, y, z) with w >= 0. Vectors need not be unit length. Fails on fewer than two vectors,
/// mismatched lengths, non-finite input or a degenerate set (all vectors parallel or zero).
pub fn quest(
    v_cur: &[Vector3<f64>],
    v_ref: &[Vector3<f64>],
    weights: Option<&[f64]>,
) -> Result<[f64; 4]> {
    let r = quest_matrix(v_cur, v_ref, weights)?;
    Ok(crate::geometry::pose::quaternion_wxyz(&r))
}

/// As [`quest`], returning the rotation matrix.
pub fn quest_matrix(
    v_cur: &[Vector3<f64>],
    v_ref: &[Vector3<f64>],
    weights: Option<&[f64]>,
) -> Result<Matrix3<f64>> {
    if v_cur.len() != v_ref.len() {
        return Err(Error::InvalidInput(format!(
            "quest: {} current vs {} reference vectors",
            v_cur.len(),
            v_ref.len()
        )));
    }
    if v_cur.len() < 2 {
        return Err(Error::InvalidInput(
            "quest needs at least two vector pairs".into(),
        ));
    }
    if let Some(w) = weights {
        if w.len() != v_cur.len() {
            return Err(Error::InvalidInput(format!(
                "quest: {} weights for {} vectors",
                w.len(),
                v_cur.len()
            )));
        }
        if w.iter().any(|&x| !(x.is_finite() && x >= 0.0)) {
            return Err(Error::InvalidInput(
                "quest: weights must be finite and >= 0".into(),
            ));
        }
    }
    let mut b = Matrix3::zeros();
    let mut lambda0 = 0.0;
    for (i, (bc, rr)) in v_cur.iter().zip(v_ref).enumerate() {
        if bc.iter().chain(rr.iter()).any(|v| !v.is_finite()) {
            return Err(Error::InvalidInput(format!(
                "quest: vector pair {i} is not finite"
            )));
        }
        let a = weights.map_or(1.0, |w| w[i]);
        b += a * bc * rr.transpose();
        lambda0 += a * bc.norm() * rr.norm();
    }
    if !(lambda0 > 0.0) {
        return Err(Error::InvalidInput(
            "quest: all vectors or weights are zero".into(),
        ));
    }
    // Normalise so that λ ≈ 1: keeps the quartic's coefficients well scaled.
    let b = b / lambda0;
    // Degenerate if B has rank < 2: all observations along one line leave a free rotation.
    let sv = b.singular_values();
    let mut sv_sorted = [sv[0], sv[1], sv[2]];
    sv_sorted.sort_by(|a, b| b.total_cmp(a));
    if sv_sorted[1] < 1e-10 * sv_sorted[0].max(1e-300) {
        return Err(Error::Estimation(EstimationFailure::Quest(
            "vectors are collinear; rotation is not determined",
        )));
    }
    let mut best =
        solve(&b, 1.0).ok_or(Error::Estimation(EstimationFailure::Quest("no solution")))?;
    let mut undo = Matrix3::identity();
    // Sequential rotation: the frame turned by 180° about some axis in which q₄ is largest gives
    // the best-conditioned solve. At least one of the four frames has |q₄| >= 1/2.
    {
        for k in 0..3 {
            let t = half_turn(k);
            if let Some(sol) = solve(&(b * t), 1.0) {
                if sol.conditioning > best.conditioning {
                    best = sol;
                    undo = t;
                }
            }
        }
    }
    // b ≈ R' (T r)  =>  R = R' T.
    Ok(quat_to_matrix(best.q) * undo)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose::{rotation_angle_deg, so3_exp};

    fn lcg(s: &mut u64) -> f64 {
        *s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*s >> 11) as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
    }

    fn check_rotation(r_true: &Matrix3<f64>, seed: u64) -> f64 {
        let mut s = seed;
        let refs: Vec<Vector3<f64>> = (0..20)
            .map(|_| Vector3::new(lcg(&mut s), lcg(&mut s), lcg(&mut s)) * 50.0)
            .collect();
        let curs: Vec<Vector3<f64>> = refs.iter().map(|r| r_true * r).collect();
        let r = quest_matrix(&curs, &refs, None).unwrap();
        rotation_angle_deg(&(r.transpose() * r_true))
    }

    #[test]
    fn recovers_random_rotations() {
        let mut s = 7u64;
        for i in 0..200 {
            let axis = Vector3::new(lcg(&mut s), lcg(&mut s), lcg(&mut s)).normalize();
            let angle = (lcg(&mut s) * 0.5 + 0.5) * std::f64::consts::PI;
            let r = so3_exp(&(axis * angle));
            let err = check_rotation(&r, i);
            assert!(
                err < 1e-6,
                "angle {} deg: error {err} deg",
                angle.to_degrees()
            );
        }
    }

    #[test]
    fn recovers_near_half_turn() {
        for &deg in &[179.9f64, 180.0, 179.999, 90.0, 0.0] {
            for axis in [
                Vector3::x(),
                Vector3::y(),
                Vector3::z(),
                Vector3::new(1.0, 2.0, -0.5).normalize(),
            ] {
                let r = so3_exp(&(axis * deg.to_radians()));
                let err = check_rotation(&r, 3);
                assert!(err < 1e-6, "{deg} deg about {axis:?}: error {err}");
            }
        }
    }

    #[test]
    fn quaternion_convention_matches_rotation() {
        let r = so3_exp(&Vector3::new(0.0, 0.0, 30f64.to_radians()));
        let refs = vec![Vector3::x(), Vector3::y(), Vector3::z()];
        let curs: Vec<_> = refs.iter().map(|v| r * v).collect();
        let q = quest(&curs, &refs, None).unwrap();
        let h = 15f64.to_radians();
        assert!(
            (q[0] - h.cos()).abs() < 1e-12 && (q[3] - h.sin()).abs() < 1e-12,
            "{q:?}"
        );
    }

    #[test]
    fn rejects_bad_input() {
        let v = vec![Vector3::x(), Vector3::x() * 2.0];
        assert!(quest_matrix(&v, &v, None).is_err(), "collinear");
        assert!(quest_matrix(&v[..1], &v[..1], None).is_err());
        assert!(quest_matrix(&v, &v[..1], None).is_err());
        let nan = vec![Vector3::new(f64::NAN, 0.0, 0.0), Vector3::y()];
        assert!(quest_matrix(&nan, &v, None).is_err());
    }
}
