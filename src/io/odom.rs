//! The numbers of an odometry message (`nav_msgs/Odometry`, REP 105) from the sensor's poses:
//! the pose of the robot's base in the odometry frame, its covariance, and the twist of the
//! last measured step with its covariance, all moved from the sensor's frame into the base's
//! by the adjoint of the fixed base-to-sensor transform. Covariances are of the right
//! perturbation ξ = (v, ω), T_true = T · exp(ξ) (docs/ros2.md); chaining one measurement onto
//! its reference's covariance follows Barfoot & Furgale, "Associating uncertainty with
//! three-dimensional poses" (2014), first order: Σ_i = Ad(T_ref_i⁻¹) Σ_ref Ad(T_ref_i⁻¹)ᵀ + Σ_meas;
//! a frame not measured inherits the uncertainty of the step it extrapolated. Errors that are
//! the same in every frame (the calibration's, a drift with the distance) add up along the
//! chain before they are squared ([`ChainedCovariance`]).

use nalgebra::{Isometry3, Matrix6};

use crate::geometry::pose::{adjoint, quaternion_wxyz, Pose, SystematicFactor};

/// A measured step for the twist: `T_ref_cur` of the sensor, its covariance, and the time
/// between the two frames (s).
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// The sensor's motion, `T_ref_cur`.
    pub motion: &'a Isometry3<f64>,
    /// Its covariance (ξ = (v, ω)).
    pub covariance: &'a Matrix6<f64>,
    /// Seconds between the frames.
    pub dt: f64,
}

/// The twist of a step in the base's frame: velocities and their covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct Twist {
    /// Linear velocity (units a second).
    pub linear: [f64; 3],
    /// Angular velocity (rad/s), the step's rotation vector over its time.
    pub angular: [f64; 3],
    /// 6x6 row-major covariance of (linear, angular).
    pub covariance: [f64; 36],
}

/// What an odometry message carries, in the base's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct OdomFields {
    /// The base's position in the odometry frame.
    pub position: [f64; 3],
    /// Its orientation, (x, y, z, w) with w ≥ 0.
    pub orientation_xyzw: [f64; 4],
    /// 6x6 row-major covariance of the pose, in the odometry frame's axes (REP 105).
    pub pose_covariance: [f64; 36],
    /// The twist, when a step with a positive time was given.
    pub twist: Option<Twist>,
}

/// Where the sensor sits on the robot: `T_base_sensor`, and its adjoint.
#[derive(Debug, Clone, Copy)]
pub struct BaseFrame {
    t_base_sensor: Isometry3<f64>,
    ad: Matrix6<f64>,
}

impl BaseFrame {
    /// The base frame of a sensor mounted at `t_base_sensor`.
    pub fn new(t_base_sensor: Isometry3<f64>) -> Self {
        Self {
            t_base_sensor,
            ad: adjoint(&t_base_sensor),
        }
    }

    /// A sensor pose `T_odom_sensor` (the sensor's first pose is the odometry origin) as the
    /// base's pose, `T_bs T_s T_bs⁻¹`.
    pub fn base_pose(&self, t_sensor: &Isometry3<f64>) -> Isometry3<f64> {
        self.t_base_sensor * t_sensor * self.t_base_sensor.inverse()
    }

    /// The message's numbers for the sensor pose `t_sensor` with covariance `cov` (of the
    /// sensor's pose in its own first frame), and the twist of `step` when given.
    pub fn odometry(
        &self,
        t_sensor: &Isometry3<f64>,
        cov: &Matrix6<f64>,
        step: Option<Step<'_>>,
    ) -> OdomFields {
        let t_b = self.base_pose(t_sensor);
        let rb = t_b.rotation.to_rotation_matrix().into_inner();
        // The base's right perturbation (the mount's adjoint), then rotated into the
        // odometry frame's axes.
        let mut rot = Matrix6::zeros();
        rot.fixed_view_mut::<3, 3>(0, 0).copy_from(&rb);
        rot.fixed_view_mut::<3, 3>(3, 3).copy_from(&rb);
        let c = rot * (self.ad * cov * self.ad.transpose()) * rot.transpose();
        let [w, x, y, z] = quaternion_wxyz(&rb);
        let t = t_b.translation.vector;
        OdomFields {
            position: [t.x, t.y, t.z],
            orientation_xyzw: [x, y, z, w],
            pose_covariance: symmetric_row_major(&c),
            twist: step.filter(|s| s.dt > 0.0).map(|s| self.twist(&s)),
        }
    }

    fn twist(&self, s: &Step<'_>) -> Twist {
        let rel_b = self.base_pose(s.motion);
        let lin = rel_b.translation.vector / s.dt;
        let ang = rel_b.rotation.scaled_axis() / s.dt;
        let c = self.ad * s.covariance * self.ad.transpose() / (s.dt * s.dt);
        Twist {
            linear: [lin.x, lin.y, lin.z],
            angular: [ang.x, ang.y, ang.z],
            covariance: symmetric_row_major(&c),
        }
    }
}

/// A pose's covariance in its chain from the origin, in two parts: `independent`, the chained
/// per-frame covariances (errors that differ from frame to frame), and `systematic`, the sum
/// G of the frames' `PoseEstimate::systematic_factor`s, each moved along by the adjoint like
/// the covariances (errors that are the same in every frame: a step's share F adds to the sum
/// rather than F Fᵀ to the covariance, so their drift grows with the distance). The pose's
/// covariance is `independent + G Gᵀ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainedCovariance {
    /// Σ of the errors independent from frame to frame.
    pub independent: Matrix6<f64>,
    /// G, 6 x 7: the summed response to the systematic errors (at their spreads).
    pub systematic: SystematicFactor,
}

impl Default for ChainedCovariance {
    fn default() -> Self {
        Self::origin()
    }
}

impl ChainedCovariance {
    /// The origin's: exactly known.
    pub fn origin() -> Self {
        Self {
            independent: Matrix6::zeros(),
            systematic: SystematicFactor::zeros(),
        }
    }

    /// A frame measured against this one (the reference): `rel` is `T_ref_cur`, `cov` and
    /// `factor` the measurement's covariance and systematic factor (none: no systematic part).
    pub fn chain(
        &self,
        rel: &Isometry3<f64>,
        cov: &Matrix6<f64>,
        factor: Option<&SystematicFactor>,
    ) -> Self {
        let a = adjoint(&rel.inverse());
        Self {
            independent: a * self.independent * a.transpose() + cov,
            systematic: a * self.systematic + factor.copied().unwrap_or_default(),
        }
    }

    /// A frame not measured with a covariance, after this one: the independent part grows as
    /// [`unmeasured_covariance`]; the systematic sum is carried over (moved by the step `rel`,
    /// `T_prev_cur`, when known).
    pub fn unmeasured(&self, rel: Option<&Isometry3<f64>>) -> Self {
        Self {
            independent: unmeasured_covariance(&self.independent, rel),
            systematic: rel.map_or(self.systematic, |r| adjoint(&r.inverse()) * self.systematic),
        }
    }

    /// The pose's covariance: `independent + G Gᵀ`.
    pub fn covariance(&self) -> Matrix6<f64> {
        self.independent + self.systematic * self.systematic.transpose()
    }
}

/// One frame of a run, for [`chained_windows`]: its reference frame and, when it was measured
/// (`ok` with a covariance), its covariance and systematic factor.
pub type ChainStep = (usize, Option<(Matrix6<f64>, Option<SystematicFactor>)>);

/// The chained covariance over windows of `w` frames, as an `odom` started at each window's
/// first frame would carry it at its last: `(start, end, covariance of the pose of end in
/// start)`. Windows end every `w / 2` frames; each starts at the latest frame at least `w`
/// back on its end's chain of references, so the chain from there is the end's own. A window
/// over a frame that was not measured is left out. `poses` are the run's (`T_0_i`).
pub fn chained_windows(
    steps: &[ChainStep],
    poses: &[Pose],
    w: usize,
) -> Vec<(usize, usize, Matrix6<f64>)> {
    let mut out = Vec::new();
    let w = w.max(1);
    let mut end = w;
    while end < steps.len().min(poses.len()) {
        let mut path = vec![end];
        while let Some(&k) = path.last() {
            let r = steps[k].0;
            if k + w <= end || r >= k {
                break;
            }
            path.push(r);
        }
        let start = path.last().copied().unwrap_or(0);
        let mut ch = Some(ChainedCovariance::origin());
        for pair in path.windows(2).rev() {
            let (cur, prev) = (pair[0], pair[1]);
            let rel = poses[prev].0.inverse() * poses[cur].0;
            ch = match (ch, &steps[cur].1) {
                (Some(c), Some((cov, f))) => Some(c.chain(&rel, cov, f.as_ref())),
                _ => None,
            };
        }
        if let (Some(ch), true) = (ch, end >= start + w) {
            out.push((start, end, ch.covariance()));
        }
        end += (w / 2).max(1);
    }
    out
}

/// `fields` as a `nav_msgs/Odometry` in CDR (little-endian, with its encapsulation header), as
/// a ROS 2 publisher sends it: header (stamp `stamp_ns`, `frame_id`), `child_frame_id`, pose
/// with covariance, twist with covariance (zero, with covariance 1e6 · I, without a twist).
/// The node publishes these bytes as they are, without building the message in Python.
pub fn odometry_cdr(
    stamp_ns: i64,
    frame_id: &str,
    child_frame_id: &str,
    f: &OdomFields,
) -> Vec<u8> {
    let mut w =
        CdrWriter::new(2 * 8 * (3 + 4 + 36 + 6 + 36) + 64 + frame_id.len() + child_frame_id.len());
    let (sec, nsec) = (
        stamp_ns.div_euclid(1_000_000_000),
        stamp_ns.rem_euclid(1_000_000_000),
    );
    w.i32(sec as i32);
    w.u32(nsec as u32);
    w.string(frame_id);
    w.string(child_frame_id);
    w.f64s(&f.position);
    w.f64s(&f.orientation_xyzw);
    w.f64s(&f.pose_covariance);
    match &f.twist {
        Some(t) => {
            w.f64s(&t.linear);
            w.f64s(&t.angular);
            w.f64s(&t.covariance);
        }
        None => {
            w.f64s(&[0.0; 6]);
            let mut c = [0.0; 36];
            (0..6).for_each(|i| c[7 * i] = 1e6);
            w.f64s(&c);
        }
    }
    w.buf
}

/// Plain CDR, little-endian: each primitive aligned to its size counted from the end of the
/// 4-byte encapsulation header; strings as a u32 length (with the NUL), the bytes and a NUL.
struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    fn new(capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity);
        buf.extend([0u8, 1, 0, 0]);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    fn string(&mut self, s: &str) {
        // A name with an interior NUL would be cut there by every reader: write it up to it.
        let s = s.split('\0').next().unwrap_or("");
        self.u32(s.len() as u32 + 1);
        self.buf.extend(s.as_bytes());
        self.buf.push(0);
    }

    fn f64s(&mut self, v: &[f64]) {
        self.align(8);
        for x in v {
            self.buf.extend(x.to_le_bytes());
        }
    }
}

/// The covariance kept for a frame whose motion was not measured with one (not `ok`, or `ok`
/// without a covariance): the previous frame's plus, in each component of ξ, the variance of
/// ten times the step `rel` (`T_prev_cur`, or none), at least (1e-2)², so that a frame
/// measured against it later inherits an uncertainty as large as the step it did not measure.
pub fn unmeasured_covariance(prev: &Matrix6<f64>, rel: Option<&Isometry3<f64>>) -> Matrix6<f64> {
    let xi = rel.map_or(nalgebra::Vector6::zeros(), |r| {
        let w = r.rotation.scaled_axis();
        let t = r.translation.vector;
        nalgebra::Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z)
    });
    prev + Matrix6::from_diagonal(&xi.map(|v| (v * v).max(1e-6) * 100.0))
}

/// (m + mᵀ) / 2, row-major.
fn symmetric_row_major(m: &Matrix6<f64>) -> [f64; 36] {
    let mut out = [0.0; 36];
    for i in 0..6 {
        for j in 0..6 {
            out[6 * i + j] = 0.5 * (m[(i, j)] + m[(j, i)]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose::{iso_from_rt, so3_exp};
    use nalgebra::{Matrix3, Vector3};

    fn iso(t: [f64; 3], w: [f64; 3]) -> Isometry3<f64> {
        iso_from_rt(&so3_exp(&Vector3::from(w)), &Vector3::from(t))
    }

    /// A camera looking forward (z) on a robot whose x is forward: REP 103's optical mount.
    fn optical() -> Isometry3<f64> {
        let r = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        iso_from_rt(&r, &Vector3::new(0.3, 0.0, 1.2))
    }

    #[test]
    fn a_camera_moving_forward_is_a_base_moving_along_x() {
        let b = BaseFrame::new(optical());
        let step = iso([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]);
        let cov = Matrix6::from_diagonal(&nalgebra::Vector6::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0));
        let f = b.odometry(
            &step,
            &cov,
            Some(Step {
                motion: &step,
                covariance: &cov,
                dt: 0.5,
            }),
        );
        for (got, want) in f.position.iter().zip([1.0, 0.0, 0.0]) {
            assert!((got - want).abs() < 1e-12, "{:?}", f.position);
        }
        assert!((f.orientation_xyzw[3] - 1.0).abs() < 1e-12);
        let tw = f.twist.as_ref().map(|t| t.linear);
        assert!(tw.is_some_and(|l| (l[0] - 2.0).abs() < 1e-12 && l[1].abs() < 1e-12));
        // The base's x variance: the camera's z (3), plus the lever arm: a rotation about the
        // base's y (the camera's -x, variance 4) swings the camera, 1.2 above, along x.
        let want = 3.0 + 1.2 * 1.2 * 4.0;
        assert!(
            (f.pose_covariance[0] - want).abs() < 1e-9,
            "{:?}",
            &f.pose_covariance[..6]
        );
        assert!(b.odometry(&step, &cov, None).twist.is_none());
    }

    #[test]
    fn the_chained_covariance_is_the_propagated_reference_plus_the_measurement() {
        let rel = iso([0.5, -0.2, 1.0], [0.01, 0.2, -0.03]);
        let s_ref = Matrix6::from_diagonal_element(0.01);
        let s_meas = Matrix6::from_diagonal_element(0.002);
        let from = |s: Matrix6<f64>| ChainedCovariance {
            independent: s,
            systematic: SystematicFactor::zeros(),
        };
        let c = from(s_ref).chain(&rel, &s_meas, None).covariance();
        let a = adjoint(&rel.inverse());
        assert!((c - (a * s_ref * a.transpose() + s_meas)).amax() < 1e-15);
        assert!(c.symmetric_eigenvalues().min() > 0.0);
        // With no reference uncertainty it is the measurement's.
        let origin = ChainedCovariance::origin();
        assert_eq!(origin.chain(&rel, &s_meas, None).covariance(), s_meas);
    }

    #[test]
    fn systematic_errors_add_up_before_they_are_squared() {
        // Ten equal forward steps, each with a scale error of 1e-3 of its length: the chain's
        // systematic part is that of one step of ten times the length, 100x the variance of
        // one step rather than the 10x of independent errors.
        let step = iso([0.0, 0.0, 1.0], [0.0; 3]);
        let mut f = SystematicFactor::zeros();
        f[(2, 2)] = 1e-3;
        let c = Matrix6::from_diagonal_element(1e-8);
        let mut ch = ChainedCovariance::origin();
        for _ in 0..10 {
            ch = ch.chain(&step, &c, Some(&f));
        }
        assert!((ch.covariance()[(2, 2)] - (1e-4 + 10.0 * 1e-8)).abs() < 1e-15);
        assert!((ch.independent[(2, 2)] - 10.0 * 1e-8).abs() < 1e-18);
        // Without factors it is the plain chain.
        let plain = (0..3).fold(ChainedCovariance::origin(), |a, _| a.chain(&step, &c, None));
        let a = adjoint(&step.inverse());
        let want = (0..3).fold(Matrix6::zeros(), |s, _| a * s * a.transpose() + c);
        assert_eq!(plain.covariance(), want);
        // An unmeasured frame keeps the sum, moved by its step.
        let turn = iso([0.0; 3], [0.0, 0.5, 0.0]);
        let u = ch.unmeasured(Some(&turn));
        assert!((u.systematic - adjoint(&turn.inverse()) * ch.systematic).amax() < 1e-18);
        assert_eq!(ch.unmeasured(None).systematic, ch.systematic);
    }

    #[test]
    fn an_unmeasured_frame_grows_the_covariance_by_its_step() {
        let prev = Matrix6::from_diagonal_element(0.5);
        let grown = unmeasured_covariance(&prev, None);
        assert!((grown - prev - Matrix6::from_diagonal_element(1e-4)).amax() < 1e-15);
        let step = iso([0.0, 0.0, 2.0], [0.0, 0.1, 0.0]);
        let g = unmeasured_covariance(&prev, Some(&step));
        assert!((g[(2, 2)] - (0.5 + 400.0)).abs() < 1e-9);
        assert!((g[(4, 4)] - (0.5 + 1.0)).abs() < 1e-9);
        assert!((g[(0, 0)] - (0.5 + 1e-4)).abs() < 1e-15);
    }

    #[test]
    fn the_odometry_cdr_has_the_message_layout() {
        let b = BaseFrame::new(Isometry3::identity());
        let f = b.odometry(&iso([1.0, 2.0, 3.0], [0.0; 3]), &Matrix6::identity(), None);
        let m = odometry_cdr(1_500_000_000, "odom", "base_link", &f);
        // header 4; stamp 8 (to 12); "odom" 4 + 5 (to 21); pad to 24; "base_link" 4 + 10
        // (to 38); pad to 44 (8-aligned from byte 4); 3 + 4 + 36 doubles; 6 + 36 doubles.
        assert_eq!(&m[..4], &[0, 1, 0, 0]);
        assert_eq!(i32::from_le_bytes([m[4], m[5], m[6], m[7]]), 1);
        assert_eq!(u32::from_le_bytes([m[8], m[9], m[10], m[11]]), 500_000_000);
        assert_eq!(u32::from_le_bytes([m[12], m[13], m[14], m[15]]), 5);
        assert_eq!(&m[16..21], b"odom\0");
        assert_eq!(&m[28..38], b"base_link\0");
        let f64_at = |at: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&m[at..at + 8]);
            f64::from_le_bytes(a)
        };
        assert_eq!((f64_at(44), f64_at(52), f64_at(60)), (1.0, 2.0, 3.0));
        assert_eq!(f64_at(44 + 6 * 8), 1.0); // w
        assert_eq!(f64_at(44 + 7 * 8), 1.0); // covariance[0]
        let twist_cov = 44 + (7 + 36 + 6) * 8;
        assert_eq!(f64_at(twist_cov), 1e6);
        assert_eq!(m.len(), twist_cov + 36 * 8);
    }

    #[test]
    fn the_quaternion_keeps_w_non_negative() {
        let b = BaseFrame::new(Isometry3::identity());
        let t = iso([0.0; 3], [0.0, 3.0, 0.0]);
        let f = b.odometry(&t, &Matrix6::identity(), None);
        assert!(f.orientation_xyzw[3] >= 0.0);
        let n: f64 = f.orientation_xyzw.iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-12);
    }
}
