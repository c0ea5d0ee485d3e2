//! Rigid transforms and the conventions the whole crate shares.
//!
//! `T_a_b` maps points expressed in frame b into frame a: `p_a = R p_b + t`. A *motion* between
//! two stereo frames is `T_cur_ref` (the paper's convention, `P_cur = R P_ref + t`); the *pose* of
//! the current camera in the reference camera is its inverse `T_ref_cur`. The two are distinct
//! types so that one cannot be used for the other by mistake.

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3,
};

use crate::base::error::{Error, Result};

/// Motion of the left camera between a reference and a current frame: `P_cur = R P_ref + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion(pub Isometry3<f64>);

/// Pose of a camera in another camera's frame (maps points of the camera into the other frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose(pub Isometry3<f64>);

impl Motion {
    /// No motion.
    pub fn identity() -> Self {
        Motion(Isometry3::identity())
    }
    /// `P_cur = R P_ref + t`.
    pub fn from_rt(r: &Matrix3<f64>, t: &Vector3<f64>) -> Self {
        Motion(iso_from_rt(r, t))
    }
    /// R.
    pub fn rotation(&self) -> Matrix3<f64> {
        self.0.rotation.to_rotation_matrix().into_inner()
    }
    /// t.
    pub fn translation(&self) -> Vector3<f64> {
        self.0.translation.vector
    }
    /// Pose of the current camera in the reference camera.
    pub fn to_pose(&self) -> Pose {
        Pose(self.0.inverse())
    }
}

impl Pose {
    /// The reference pose itself.
    pub fn identity() -> Self {
        Pose(Isometry3::identity())
    }
    /// Motion from the frame this pose lives in to the posed camera.
    pub fn to_motion(&self) -> Motion {
        Motion(self.0.inverse())
    }
    /// Chains `T_0_ref` with `T_ref_cur` into `T_0_cur`.
    pub fn then(&self, rel: &Pose) -> Pose {
        Pose(self.0 * rel.0)
    }
    /// The 4x4 matrix [R t; 0 1].
    pub fn matrix(&self) -> Matrix4<f64> {
        self.0.to_homogeneous()
    }
}

/// The isometry [R t].
pub fn iso_from_rt(r: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    Isometry3::from_parts(Translation3::from(*t), rot)
}

/// Checks that `m` is a finite 4x4 rigid transform (orthonormal R with det +1, last row 0 0 0 1).
pub fn iso_from_matrix4(m: &Matrix4<f64>, what: &str) -> Result<Isometry3<f64>> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err(Error::InvalidCalibration(format!(
            "{what} contains non-finite values"
        )));
    }
    let last = m.fixed_view::<1, 4>(3, 0);
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-9 {
        return Err(Error::InvalidCalibration(format!(
            "{what}: last row must be [0 0 0 1]"
        )));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    check_rotation(&r, what)?;
    let t: Vector3<f64> = m.fixed_view::<3, 1>(0, 3).into_owned();
    Ok(iso_from_rt(&r, &t))
}

/// Fails unless `r` is orthonormal with determinant +1 (to 1e-6).
pub fn check_rotation(r: &Matrix3<f64>, what: &str) -> Result<()> {
    if r.iter().any(|v| !v.is_finite()) {
        return Err(Error::InvalidCalibration(format!(
            "{what}: rotation has non-finite values"
        )));
    }
    let err = (r.transpose() * r - Matrix3::identity()).amax();
    if err > 1e-6 {
        return Err(Error::InvalidCalibration(format!(
            "{what}: rotation is not orthonormal (|R^T R - I| = {err:.2e})"
        )));
    }
    if r.determinant() < 0.0 {
        return Err(Error::InvalidCalibration(format!(
            "{what}: rotation has determinant -1 (a reflection)"
        )));
    }
    Ok(())
}

/// Rotation about x, y, z by angles in radians.
pub fn rot_x(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}
/// Rotation by `a` rad about y.
pub fn rot_y(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}
/// Rotation by `a` rad about z.
pub fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Euler angles (Θ, φ, ψ) about X, Y, Z in degrees, with `R = Rz(ψ) Ry(φ) Rx(Θ)`.
pub fn euler_xyz_deg(r: &Matrix3<f64>) -> [f64; 3] {
    let phi = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let (theta, psi) = if r[(2, 0)].abs() < 1.0 - 1e-12 {
        (r[(2, 1)].atan2(r[(2, 2)]), r[(1, 0)].atan2(r[(0, 0)]))
    } else {
        // Gimbal lock: put everything into psi.
        (0.0, (-r[(0, 1)]).atan2(r[(1, 1)]))
    };
    [theta.to_degrees(), phi.to_degrees(), psi.to_degrees()]
}

/// Builds `R = Rz(ψ) Ry(φ) Rx(Θ)` from degrees.
pub fn from_euler_xyz_deg(theta: f64, phi: f64, psi: f64) -> Matrix3<f64> {
    rot_z(psi.to_radians()) * rot_y(phi.to_radians()) * rot_x(theta.to_radians())
}

/// Hamilton quaternion (w, x, y, z) of a rotation matrix, with w >= 0.
pub fn quaternion_wxyz(r: &Matrix3<f64>) -> [f64; 4] {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

/// Rotation matrix of a Hamilton quaternion (w, x, y, z); the quaternion is normalised.
pub fn rotation_from_wxyz(q: [f64; 4]) -> Matrix3<f64> {
    let uq = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
    uq.to_rotation_matrix().into_inner()
}

/// Geodesic angle of a rotation, in degrees.
pub fn rotation_angle_deg(r: &Matrix3<f64>) -> f64 {
    // atan2(sin, cos) stays accurate near 0 where acos((tr - 1) / 2) loses half the digits.
    let s = 0.5
        * Vector3::new(
            r[(2, 1)] - r[(1, 2)],
            r[(0, 2)] - r[(2, 0)],
            r[(1, 0)] - r[(0, 1)],
        )
        .norm();
    let c = (r.trace() - 1.0) * 0.5;
    s.atan2(c).to_degrees()
}

/// Skew-symmetric cross-product matrix.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// How a motion moves under errors that are the same in every frame, a column per error at
/// its spread: principal point in u, in v, baseline, rotation size, and a rotation drift with
/// the distance about x, y and z. Its share of a covariance is F Fᵀ; along a chain the
/// factors add before they are squared.
pub type SystematicFactor = nalgebra::SMatrix<f64, 6, 7>;

/// The adjoint of `t` acting on a left perturbation ξ = (v, ω), `[[R, [t]x R], [0, R]]`, so
/// that `exp(ξ) t = t exp(Ad(t⁻¹) ξ)`; it moves a pose covariance from one frame into another.
pub fn adjoint(t: &Isometry3<f64>) -> Matrix6<f64> {
    let r = t.rotation.to_rotation_matrix().into_inner();
    let mut a = Matrix6::zeros();
    a.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    a.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(skew(&t.translation.vector) * r));
    a.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    a
}

/// SO(3) exponential (Rodrigues).
pub fn so3_exp(w: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*w).into_inner()
}

/// `m` moved by the left perturbation `d` = (v, ω), the update of the estimators' Gauss-Newton
/// steps: R' = exp(ω) R, t' = exp(ω) t + v.
pub fn left_perturbed(m: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    let dr = so3_exp(&Vector3::new(d[3], d[4], d[5]));
    let r = m.rotation.to_rotation_matrix().into_inner();
    iso_from_rt(
        &(dr * r),
        &(dr * m.translation.vector + Vector3::new(d[0], d[1], d[2])),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_roundtrip() {
        for &(a, b, c) in &[(4.0, -5.0, 0.0), (10.0, 20.0, -30.0), (-170.0, 45.0, 120.0)] {
            let r = from_euler_xyz_deg(a, b, c);
            let e = euler_xyz_deg(&r);
            assert!(
                (e[0] - a).abs() < 1e-9 && (e[1] - b).abs() < 1e-9 && (e[2] - c).abs() < 1e-9,
                "{e:?}"
            );
        }
    }

    #[test]
    fn quaternion_roundtrip() {
        let r = from_euler_xyz_deg(12.0, -40.0, 77.0);
        let q = quaternion_wxyz(&r);
        assert!((rotation_from_wxyz(q) - r).amax() < 1e-12);
    }

    #[test]
    fn rejects_non_rigid() {
        let mut m = Matrix4::identity();
        m[(0, 0)] = 2.0;
        assert!(iso_from_matrix4(&m, "T").is_err());
        let mut m = Matrix4::identity();
        m[(0, 0)] = -1.0;
        assert!(iso_from_matrix4(&m, "T").is_err());
        let mut m = Matrix4::identity();
        m[(0, 3)] = f64::NAN;
        assert!(iso_from_matrix4(&m, "T").is_err());
    }
}
