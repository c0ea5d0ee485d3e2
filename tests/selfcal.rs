//! The self-calibration of the disparity offset (issue "self-calibration"): the car rig
//! rendered with its true calibration and estimated with the right camera's principal point
//! or convergence told wrong. With the correction the offset is recovered and the drift falls;
//! with the true rig nothing changes, bit for bit; the refined rig, saved and given back with
//! the correction off, drives as the true rig does. The short version of
//! `examples/told_wrong`; bounds from its measurements, stated beside each.

use std::sync::OnceLock;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use stereovo::io::eval::evaluate;
use stereovo::synth::{scenarios, SyntheticSequence};
use stereovo::{CalibrationEstimate, Params, StereoOdometry, StereoRig};

fn car() -> &'static SyntheticSequence {
    static S: OnceLock<SyntheticSequence> = OnceLock::new();
    S.get_or_init(|| scenarios::car(40))
}

/// The final drift (%) and the estimate of `rig` over the car drive.
fn drive(rig: &StereoRig, selfcal: bool) -> (f64, Option<CalibrationEstimate>, StereoOdometry) {
    let seq = car();
    let mut p = Params::default();
    p.selfcal.enabled = selfcal;
    let mut vo = StereoOdometry::new(rig, &p).unwrap();
    for (l, r) in seq.left.iter().zip(&seq.right) {
        vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap();
    }
    let ev = evaluate(&seq.poses, vo.trajectory()).unwrap();
    (ev.final_drift_percent, vo.calibration_estimate(), vo)
}

fn told_cx(dx: f64) -> StereoRig {
    let mut r = car().rig;
    r.right.cx += dx;
    r
}

fn told_yaw(deg: f64) -> StereoRig {
    let mut r = car().rig;
    let q = UnitQuaternion::from_scaled_axis(Vector3::y() * deg.to_radians());
    r.t_right_left = Isometry3::from_parts(
        (q * r.t_right_left.translation.vector).into(),
        q * r.t_right_left.rotation,
    );
    r
}

#[test]
fn an_exact_rig_is_left_as_it_is_bit_for_bit() {
    let (_, est, on) = drive(&car().rig, true);
    let (_, none, off) = drive(&car().rig, false);
    assert!(none.is_none());
    let est = est.unwrap();
    eprintln!("{}", est.summary());
    // Measured: +0.01 ± 0.02 px, far below the smallest correction (0.02°, 0.25 px).
    assert_eq!(est.corrections, 0, "{}", est.summary());
    assert!(est.observed && est.warning().is_none(), "{}", est.summary());
    assert!(est.disparity_offset_px.abs() < 0.1, "{}", est.summary());
    assert_eq!(on.trajectory(), off.trajectory());
}

#[test]
fn a_principal_point_told_wrong_is_recovered_and_corrected() {
    let truth = drive(&car().rig, false).0;
    for dx in [1.0, -1.0] {
        let rig = told_cx(dx);
        let (without, _, _) = drive(&rig, false);
        let (with, est, vo) = drive(&rig, true);
        let est = est.unwrap();
        eprintln!(
            "cx {dx:+}: {without:.3} % -> {with:.3} % (true rig {truth:.3} %); {}",
            est.summary()
        );
        // Measured over 40 frames: +0.99 ± 0.03 / -0.91 ± 0.04 px; drift 2.2 % -> 0.28 %,
        // 2.4 % -> 0.58 % (the true rig 0.07 %).
        assert!(
            (est.disparity_offset_px - dx).abs() < 0.15,
            "{}",
            est.summary()
        );
        assert!(est.disparity_offset_sigma_px < 0.1, "{}", est.summary());
        // Measured: first applied at frame 7, the eighth pair (selfcal.min_pairs).
        assert!(est.corrections > 0 && est.first_applied_at.is_some_and(|f| f < 15));
        assert!(with < without / 3.0, "{with} vs {without}");
        assert!(est.warning().is_some_and(|w| w.contains("corrected")));
        // The refined rig moves the offset into the right cx: given back with the correction
        // off, it drives as the true rig does, but for the estimate's error (measured: 0.068 %
        // and 0.180 %, the latter 0.09 px off).
        let refined = vo.refined_rig();
        assert!(
            (refined.right.cx - car().rig.right.cx).abs() < 0.15,
            "{}",
            refined.right.cx
        );
        let (again, _, _) = drive(&refined, false);
        eprintln!("refined rig, correction off: {again:.3} %");
        assert!(again < truth + 0.3, "{again} vs {truth}");
    }
}

#[test]
fn a_convergence_told_wrong_is_corrected() {
    let (without, _, _) = drive(&told_yaw(0.1), false);
    let (with, est, _) = drive(&told_yaw(0.1), true);
    let est = est.unwrap();
    eprintln!("yaw 0.1°: {without:.3} % -> {with:.3} %; {}", est.summary());
    // Measured over 40 frames: 0.107° ± 0.004° estimated (a turn is not quite a constant
    // offset); drift 3.7 % -> 1.1 %.
    assert!(
        (est.convergence_deg - 0.1).abs() < 0.01,
        "{}",
        est.summary()
    );
    assert!(with < without / 2.5, "{with} vs {without}");
}
