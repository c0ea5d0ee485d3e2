//! The self-calibration (issue "self-calibration"): the car rig rendered with its true
//! calibration and estimated with the right camera told wrong: its principal point moved, or
//! the camera turned about its vertical axis (the convergence), its x axis (pitch) or its
//! optical axis (roll). The rows' correction of the first pair recovers pitch, roll and cy;
//! the disparity offset recovers cx and the convergence; the drift falls; with the true rig nothing changes, bit for
//! bit; the refined rig, saved and given back with the correction off, drives as the true rig
//! does. The short version of `examples/told_wrong`; bounds from its measurements, stated
//! beside each.

use std::sync::OnceLock;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use stereovo::io::eval::evaluate;
use stereovo::synth::{scenarios, SyntheticSequence};
use stereovo::{CalibrationEstimate, Params, StereoOdometry, StereoRig, TrackingStatus};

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

/// `a` is `b` but for the baseline's rounding (a turned rig's length is the told one's to an
/// ulp or two).
fn assert_same_rig(a: &StereoRig, b: &StereoRig) {
    assert_eq!((a.left, a.right), (b.left, b.right));
    assert_eq!(a.t_right_left.rotation, b.t_right_left.rotation);
    let d = a.t_right_left.translation.vector - b.t_right_left.translation.vector;
    assert!(d.norm() < 1e-12, "{a:?} vs {b:?}");
}

fn told_cx(dx: f64) -> StereoRig {
    let mut r = car().rig;
    r.right.cx += dx;
    r
}

/// The car rig with its right camera turned by `deg` about its own `axis` (its centre kept).
fn told_turned(axis: Vector3<f64>, deg: f64) -> StereoRig {
    turned(&car().rig, axis, deg)
}

/// `rig` with its right camera turned by `deg` about its own `axis` (its centre kept).
fn turned(rig: &StereoRig, axis: Vector3<f64>, deg: f64) -> StereoRig {
    let mut r = *rig;
    let q = UnitQuaternion::from_scaled_axis(axis * deg.to_radians());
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
    // Measured: no part of the row fit beyond 3 sigmas (the yaw -0.0015° ± 0.0046°).
    assert!(est.rows.is_none(), "{}", est.summary());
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
        // Measured over 40 frames: +1.01 ± 0.03 / -0.93 ± 0.03 px; drift 2.16 % -> 0.042 %,
        // 2.40 % -> 0.288 % (the true rig 0.068 %).
        assert!(
            (est.disparity_offset_px - dx).abs() < 0.15,
            "{}",
            est.summary()
        );
        assert!(est.disparity_offset_sigma_px < 0.1, "{}", est.summary());
        // Measured: first applied at frame 3, the third pair (selfcal.min_pairs); the
        // disparities' growth is not confirmed by the rows (no turn), so the offset is
        // applied as a constant, and read as the right cx.
        assert!(est.corrections > 0 && est.first_applied_at.is_some_and(|f| f < 15));
        assert_eq!(est.applied_curvature_px, 0.0, "{}", est.summary());
        assert!((est.cx_error_px - dx).abs() < 0.2, "{}", est.summary());
        assert!(with < without / 3.0, "{with} vs {without}");
        assert!(est.warning().is_some_and(|w| w.contains("corrected")));
        // The refined rig moves the offset into the right cx: given back with the correction
        // off, it drives as the true rig does, but for the estimate's error (measured: 0.064 %
        // and 0.230 %: -0.925 px read for -1 px leaves 0.08 px, 0.15 % on this rig).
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
    let truth = drive(&car().rig, false).0;
    let (without, _, _) = drive(&told_turned(Vector3::y(), 0.1), false);
    let (with, est, vo) = drive(&told_turned(Vector3::y(), 0.1), true);
    let est = est.unwrap();
    eprintln!("yaw 0.1°: {without:.3} % -> {with:.3} %; {}", est.summary());
    // Measured over 40 frames: the disparities' growth reads 0.0879° ± 0.0040° (a little
    // short of the turn, as on every render), the rows' x·y term 0.1027° ± 0.0053°, which
    // confirms it; drift 3.70 % -> 0.062 % (the true rig 0.068 %; 0.136 % when the window's
    // odometry edges measured before a correction kept their old scale). The rows' x·y term
    // is not applied on its own: no rows' correction.
    assert!(est.convergence_confirmed, "{}", est.summary());
    assert!(
        (est.convergence_deg - 0.1).abs() < 0.02,
        "{}",
        est.summary()
    );
    assert!(est.applied_curvature_px > 0.5, "{}", est.summary());
    assert!(est.cx_error_px.abs() < 0.3, "{}", est.summary());
    assert!(with < without / 10.0, "{with} vs {without}");
    // The target: within 1.25 times the true rig's drift.
    assert!(with <= 1.25 * truth, "{with} vs {truth}");
    assert!(est.rows.is_none(), "{}", est.summary());
    // The refined rig turns the right camera back: given back with the correction off, it
    // drives as the true rig does but for the estimate's error.
    let refined = vo.refined_rig();
    let (again, _, _) = drive(&refined, false);
    eprintln!("refined rig, correction off: {again:.3} %");
    assert!(again < truth + 0.3, "{again} vs {truth}");
}

#[test]
fn a_pitch_or_roll_told_wrong_does_not_lose_the_run() {
    let truth = drive(&car().rig, false).0;
    let ok = |vo: &StereoOdometry| {
        vo.statuses()
            .iter()
            .filter(|&&s| s == TrackingStatus::Ok)
            .count()
    };
    let truth_ok = ok(&drive(&car().rig, false).2);
    for (axis, name) in [(Vector3::x(), "pitch"), (Vector3::z(), "roll")] {
        let rig = told_turned(axis, 0.3);
        let (without, _, lost) = drive(&rig, false);
        let (with, est, vo) = drive(&rig, true);
        let rows = est.and_then(|e| e.rows).expect("a rows' correction");
        eprintln!(
            "{name} 0.3°: {without:.3} % ({} ok) -> {with:.3} % ({} ok; true rig {truth:.3} %, {truth_ok} ok); {}",
            ok(&lost),
            ok(&vo),
            rows.summary()
        );
        // Measured over 60 frames: pitch -0.3002° ± 0.0005° (4.0 px of rows; the run without
        // it is lost from the first pair), roll -0.3005° ± 0.0008° (3.3 px; 23 % drift
        // without); both within 3 sigmas of the rectified pair, which then drives as the
        // true rig.
        let (got, sigma) = if name == "pitch" {
            (rows.pitch_deg, rows.pitch_sigma_deg)
        } else {
            (rows.roll_deg, rows.roll_sigma_deg)
        };
        assert!((got + 0.3).abs() < 0.01, "{}", rows.summary());
        assert!(sigma < 0.005, "{}", rows.summary());
        assert!(rows.rows_after_px.abs() < 0.1, "{}", rows.summary());
        assert_eq!(ok(&vo), truth_ok);
        assert!(with <= 1.25 * truth + 0.01, "{with} vs {truth}");
        assert!(ok(&lost) < truth_ok || without > 10.0 * truth);
        // The first pair's health says what was corrected.
        let warning = vo.calibration_health().and_then(|h| h.warning.clone());
        assert!(
            warning
                .as_deref()
                .is_some_and(|w| w.contains("corrected before the run")),
            "{warning:?}"
        );
    }
}

#[test]
fn the_papers_rig_told_a_pitch_or_a_roll_is_corrected() {
    // The paper's toed-in rig over bricks and gravel: most of the first pair's matches
    // across the band of rows are wrong (a wall's courses, the ground at a slant), so the
    // rows are fitted from the matches that agree on one plane of rows. A roll leaves the
    // rows right near the image's centre column, where the corners still match on their
    // rows; the turn those matches show starts the search across rows.
    let seq = scenarios::paper_rover(10);
    let run = |rig: &StereoRig| {
        let mut vo = StereoOdometry::new(rig, &Params::default()).unwrap();
        for (l, r) in seq.left.iter().zip(&seq.right) {
            vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap();
        }
        let ok = vo
            .statuses()
            .iter()
            .filter(|&&s| s == TrackingStatus::Ok)
            .count();
        let drift = evaluate(&seq.poses, vo.trajectory())
            .unwrap()
            .final_drift_percent;
        (drift, ok, vo)
    };
    let (truth, truth_ok, _) = run(&seq.rig);
    for (axis, name) in [(Vector3::x(), "pitch"), (Vector3::z(), "roll")] {
        let (with, ok, vo) = run(&turned(&seq.rig, axis, 0.3));
        let rows = vo
            .calibration_estimate()
            .and_then(|e| e.rows)
            .expect("a rows' correction");
        eprintln!(
            "paper, {name} 0.3°: {with:.3} % ({ok} ok; true rig {truth:.3} %, {truth_ok} ok); {}",
            rows.summary()
        );
        // Measured over 10 frames. Pitch: -0.2948° ± 0.0016° from 68 matches (10.8 px of
        // rows), drift 0.063 %; before the fit started from the matches that agree, nothing
        // was corrected and 1 of 30 frames was ok. Roll: -0.3161° ± 0.0045° (in the
        // rectified axes, 5° of toe-in from the camera's own, the truth is -0.2989° of roll
        // and 0.026° of pitch; +0.0281° found), drift 0.047 %; before the search across rows
        // started from the turn on-row matches show, nothing was corrected (0.340 % over 30
        // frames). The true rig: 0.020 %.
        let got = if name == "pitch" {
            rows.pitch_deg
        } else {
            rows.roll_deg
        };
        assert!((got + 0.3).abs() < 0.03, "{}", rows.summary());
        assert!(rows.rows_after_px.abs() < 0.1, "{}", rows.summary());
        assert_eq!(ok, truth_ok);
        assert!(with < 0.3, "{with} vs {truth}");
    }
}

#[test]
fn a_row_shift_told_wrong_is_corrected_as_cy() {
    let truth = drive(&car().rig, false).0;
    let mut rig = car().rig;
    rig.right.cy += 3.0;
    let (with, est, vo) = drive(&rig, true);
    let rows = est.and_then(|e| e.rows).expect("a rows' correction");
    eprintln!(
        "cy +3 px: {with:.3} % (true rig {truth:.3} %); {}",
        rows.summary()
    );
    // Measured: -3.00 ± 0.01 px, and no pitch (a pitch would curve the rows by α·f·y², which
    // the fit does not see). The run without it is lost.
    assert!((rows.cy_px + 3.0).abs() < 0.05, "{}", rows.summary());
    assert_eq!(rows.pitch_deg, 0.0, "{}", rows.summary());
    assert!(rows.rectified);
    assert_same_rig(&vo.refined_rig(), &car().rig);
    assert!(with <= 1.25 * truth + 0.01, "{with} vs {truth}");
}

#[test]
fn the_rows_correction_is_off_with_the_self_calibration() {
    let rig = told_turned(Vector3::z(), 0.3);
    let (_, est, vo) = drive(&rig, false);
    assert!(est.is_none());
    assert_eq!(vo.refined_rig(), rig);
    let warning = vo.calibration_health().and_then(|h| h.warning.clone());
    assert!(warning.is_some_and(|w| !w.contains("corrected")));
}

#[test]
fn the_frames_chained_before_a_correction_take_its_scale() {
    // cx +3 px: 6 % of scale on this rig. The offset is first applied at frame 3, after that
    // frame's step was measured in the told geometry, between two of the window's keyframes.
    let (with, est, vo) = drive(&told_cx(3.0), true);
    let est = est.unwrap();
    let seq = car();
    let steps = |poses: &mut dyn Iterator<Item = Isometry3<f64>>| {
        let p: Vec<_> = poses.collect();
        p.windows(2)
            .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
            .collect::<Vec<f64>>()
    };
    let got = steps(&mut vo.trajectory().iter().map(|p| p.0));
    let truth = steps(&mut seq.poses.iter().map(|p| p.0));
    let worst = got
        .iter()
        .zip(&truth)
        .take(10)
        .map(|(g, t)| (g / t - 1.0).abs())
        .fold(0.0, f64::max);
    let length = got.iter().sum::<f64>() / truth.iter().sum::<f64>() - 1.0;
    eprintln!(
        "cx +3 px: drift {with:.3} %, path {:+.3} %, worst of the first 10 steps {:.2} %; {}",
        100.0 * length,
        100.0 * worst,
        est.summary()
    );
    // Measured over 40 frames: path -0.047 %, the worst of the first 10 steps 2.0 % off
    // (before the chained frames were rescaled: path -0.24 %, the step into frame 3 6.4 %
    // short, the full error of the told cx).
    assert!(
        est.first_applied_at.is_some_and(|f| f <= 5),
        "{}",
        est.summary()
    );
    assert!(length.abs() < 0.001, "path {:+.3} %", 100.0 * length);
    assert!(worst < 0.03, "a step {:.2} % off", 100.0 * worst);
    // The window held every frame at the first correction: the warning says none was left
    // at the told scale.
    assert_eq!(est.rescaled_from, Some(1), "{}", est.summary());
    let warning = est.warning().unwrap_or_default();
    assert!(
        warning.contains("every frame before it was rescaled with it"),
        "{warning}"
    );
}

#[test]
fn without_the_window_the_warning_names_the_frames_left_at_the_told_scale() {
    let seq = car();
    let mut p = Params::default();
    p.window.size = 0;
    let mut vo = StereoOdometry::new(&told_cx(3.0), &p).unwrap();
    for (l, r) in seq.left.iter().zip(&seq.right) {
        vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap();
    }
    let est = vo.calibration_estimate().unwrap();
    let first = est.first_applied_at.unwrap();
    // Frame to frame, the step the correction comes with is measured at it, and the steps
    // before stay at the told scale.
    assert_eq!(est.rescaled_from, Some(first), "{}", est.summary());
    let warning = est.warning().unwrap_or_default();
    let expected = format!("the frames before {first} carry the calibration's scale error");
    assert!(warning.contains(&expected), "{warning}");
}

#[test]
fn the_steps_reported_before_the_first_correction_take_the_offset_their_pairs_show() {
    // The right camera told 0.3° of convergence off: 10 % of scale at the told offsets. The
    // correction comes with the third pair; the two steps reported before it were 8.9 % and
    // 10.3 % off at the calibration's offsets. Measured at the offset their pairs show: 1.5 %
    // and 1.2 % (examples/told_wrong over the three rigs: 22 such steps changed, all closer,
    // the worst 17.9 % -> 4.4 %, and none with a true rig).
    let seq = car();
    let mut vo = StereoOdometry::new(&told_turned(Vector3::y(), 0.3), &Params::default()).unwrap();
    let mut errors = Vec::new();
    for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
        let est = vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap();
        let Some(e) = est else { continue };
        let truth = seq.poses[i - 1].0.inverse() * seq.poses[i].0;
        let d = e.motion.to_pose().0.inverse() * truth;
        errors.push((
            e.ok(),
            d.translation.vector.norm() / truth.translation.vector.norm(),
        ));
        if vo
            .calibration_estimate()
            .unwrap()
            .first_applied_at
            .is_some()
        {
            break;
        }
    }
    eprintln!("steps up to the first correction (ok, relative error): {errors:?}");
    assert!(errors.len() >= 2, "{errors:?}");
    assert!(errors.iter().all(|&(ok, e)| ok && e < 0.03), "{errors:?}");
}
