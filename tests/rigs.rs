//! Every default on several rigs (issue: never confidently wrong). The same `Params::default()`
//! runs the paper's toed-in rover closing to 52 cm (2.6 baselines) of brick boxes over gravel,
//! a KITTI-like car, a 5 cm handheld depth camera with a box at 0.4-0.5 m, and a 1 m-baseline
//! 1920x1080 rig with a box at 4 m (350 px of disparity): every frame must be `ok`, and no
//! `ok` step may be off by more than 10 % of the step or 0.2°. The self-check is shown to
//! turn confident wrong motions into `degenerate` frames when the search range is too narrow.
//!
//! Bounds come from `cargo run --release --example rig_table` (measured 2026-12-18 with the
//! defaults, the sliding window on, stated beside each bound with frame to frame's figure),
//! with about 3x headroom.

use std::sync::OnceLock;

use stereovo::synth::scenarios::{self, score, Score};
use stereovo::synth::SyntheticSequence;
use stereovo::{Params, StereoOdometry};

fn paper() -> &'static SyntheticSequence {
    static S: OnceLock<SyntheticSequence> = OnceLock::new();
    S.get_or_init(|| scenarios::paper_rover(37))
}

fn assert_good(name: &str, r: &Score, drift: f64, rot: f64) {
    let ev = &r.evaluation;
    eprintln!("{name}: {r:?}");
    assert_eq!(r.not_ok, 0, "{name}: every frame must be ok: {r:?}");
    assert_eq!(r.wrong_ok_steps, 0, "{name}: an ok step is wrong: {r:?}");
    assert!(ev.final_drift_percent < drift, "{name}: drift {r:?}");
    assert!(ev.mean_rpe_rotation_deg < rot, "{name}: rotation {r:?}");
}

#[test]
fn paper_rover_closing_on_bricks_with_defaults() {
    // Measured: drift 0.038 %, 0.0025°/frame, worst step 1.1 % / 0.025° (frame to frame:
    // 0.033 %, 0.0026°).
    let r = score(paper(), &Params::default()).unwrap();
    assert_good("paper", &r, 0.15, 0.01);
}

#[test]
fn kitti_like_car_with_defaults() {
    // Measured: drift 0.045 %, 0.0060°/frame, worst step 0.4 % / 0.017° (frame to frame:
    // 0.021 %, 0.0064°).
    let r = score(&scenarios::car(20), &Params::default()).unwrap();
    assert_good("car", &r, 0.15, 0.02);
}

#[test]
fn handheld_depth_camera_with_defaults() {
    // Measured: drift 0.020 %, 0.0019°/frame, worst step 0.8 % / 0.008° (frame to frame:
    // 0.089 %, 0.0019°).
    let r = score(&scenarios::handheld(25), &Params::default()).unwrap();
    assert_good("handheld", &r, 0.3, 0.01);
}

#[test]
fn wide_baseline_rig_with_defaults() {
    // Measured: drift 0.034 %, 0.0017°/frame, worst step 0.1 % / 0.004° (frame to frame:
    // 0.030 %, 0.0015°).
    let r = score(&scenarios::wide_baseline(12), &Params::default()).unwrap();
    assert_good("wide", &r, 0.1, 0.006);
}

#[test]
fn self_check_refuses_confident_wrong_motions() {
    // A disparity range that stops at 180 px cannot reach the box once it is nearer than
    // 203 cm: aliased matches on the bricks then give motions up to 6x the step. Without the
    // check 8 such frames were reported ok (measured: worst 588 % / 2.7°, drift 256 %); with
    // it none is, and the drift stays at 1.5 %.
    // The other ranges as fixed KITTI pixel ranges have them.
    let mut p = Params::default();
    p.stereo.max_disparity = Some(180);
    p.temporal.search_radius = Some(220);
    p.temporal.search_radius_predicted = Some(40);
    p.harris.bucket_size = Some(50);
    p.check.enabled = false;
    let unchecked = score(paper(), &p).unwrap();
    eprintln!("unchecked: {unchecked:?}");
    assert!(
        unchecked.wrong_ok_steps >= 3,
        "the case must be hard: {unchecked:?}"
    );
    p.check.enabled = true;
    let checked = score(paper(), &p).unwrap();
    eprintln!("checked: {checked:?}");
    assert_eq!(checked.wrong_ok_steps, 0, "{checked:?}");
    assert!(checked.evaluation.final_drift_percent < 5.0, "{checked:?}");
}

#[test]
fn paper_rig_preset_is_what_the_defaults_derive() {
    let vo = StereoOdometry::new(&paper().rig, &Params::default()).unwrap();
    let preset = StereoOdometry::new(&paper().rig, &Params::paper_rig()).unwrap();
    assert_eq!(vo.params(), preset.params());
}
