//! Every default on several rigs (issue: never confidently wrong). The same `Params::default()`
//! runs the paper's toed-in rover closing to 52 cm (2.6 baselines) of brick boxes over gravel,
//! a KITTI-like car, a 5 cm handheld depth camera with a box at 0.4-0.5 m, and a 1 m-baseline
//! 1920x1080 rig with a box at 4 m (350 px of disparity): every frame must be `ok`, and no
//! `ok` step may be off by more than 10 % of the step or 0.2°. The self-check is shown to
//! turn confident wrong motions into `degenerate` frames when the search range is too narrow.
//!
//! Bounds come from `cargo run --release --example rig_table` (measured 2026-12-15, stated
//! beside each bound), with about 3x headroom.

use std::sync::OnceLock;

use stereovo::eval::evaluate;
use stereovo::scenarios::{self, step_error};
use stereovo::synth::SyntheticSequence;
use stereovo::{Params, Pose, StereoOdometry};

/// What a run gives: drift (%), mean per-frame rotation error (deg), the worst `ok` step
/// (fraction, deg), the number of `ok` steps beyond 10 % / 0.2°, and the frames not `ok`.
#[derive(Debug)]
struct Run {
    drift: f64,
    rot: f64,
    #[allow(dead_code)] // printed with the run
    worst: (f64, f64),
    bad_ok: usize,
    not_ok: usize,
}

fn run(seq: &SyntheticSequence, params: &Params) -> Run {
    let mut vo = StereoOdometry::new(&seq.rig, params).unwrap();
    let (mut worst, mut bad_ok, mut not_ok) = ((0.0f64, 0.0f64), 0, 0);
    for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
        let Some(e) = vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap() else {
            continue;
        };
        if !e.ok() {
            not_ok += 1;
            continue;
        }
        let g = Pose(seq.poses[i - 1].0.inverse() * seq.poses[i].0).to_motion();
        let (dt, dr) = step_error(&g, &e.motion);
        worst = (worst.0.max(dt), worst.1.max(dr));
        bad_ok += (dt > 0.1 || dr > 0.2) as usize;
    }
    let ev = evaluate(&seq.poses, vo.trajectory()).unwrap();
    Run {
        drift: ev.final_drift_percent,
        rot: ev.mean_rpe_rotation_deg,
        worst,
        bad_ok,
        not_ok,
    }
}

fn paper() -> &'static SyntheticSequence {
    static S: OnceLock<SyntheticSequence> = OnceLock::new();
    S.get_or_init(|| scenarios::paper_rover(37))
}

fn assert_good(name: &str, r: &Run, drift: f64, rot: f64) {
    eprintln!("{name}: {r:?}");
    assert_eq!(r.not_ok, 0, "{name}: every frame must be ok: {r:?}");
    assert_eq!(r.bad_ok, 0, "{name}: an ok step is wrong: {r:?}");
    assert!(r.drift < drift, "{name}: drift {r:?}");
    assert!(r.rot < rot, "{name}: rotation {r:?}");
}

#[test]
fn paper_rover_closing_on_bricks_with_defaults() {
    // Measured: drift 0.048 %, 0.0028°/frame, worst step 0.9 % / 0.020°.
    assert_good("paper", &run(paper(), &Params::default()), 0.15, 0.01);
}

#[test]
fn kitti_like_car_with_defaults() {
    // Measured: drift 0.018 %, 0.0058°/frame, worst step 0.3 % / 0.015°.
    assert_good(
        "car",
        &run(&scenarios::car(20), &Params::default()),
        0.06,
        0.02,
    );
}

#[test]
fn handheld_depth_camera_with_defaults() {
    // Measured: drift 0.097 %, 0.0024°/frame, worst step 1.0 % / 0.013°.
    assert_good(
        "handheld",
        &run(&scenarios::handheld(25), &Params::default()),
        0.3,
        0.01,
    );
}

#[test]
fn wide_baseline_rig_with_defaults() {
    // Measured: drift 0.029 %, 0.0015°/frame, worst step 0.1 % / 0.003°.
    assert_good(
        "wide",
        &run(&scenarios::wide_baseline(12), &Params::default()),
        0.1,
        0.006,
    );
}

#[test]
fn self_check_refuses_confident_wrong_motions() {
    // A disparity range that stops at 180 px cannot reach the box once it is nearer than
    // 203 cm: aliased matches on the bricks then give motions up to 6x the step. Without the
    // check 8 such frames were reported ok (measured: worst 588 % / 2.7°, drift 256 %); with
    // it none is, and the drift stays at 1.5 %.
    // The other ranges as the old KITTI pixel defaults had them.
    let mut p = Params::default();
    p.stereo.max_disparity = Some(180);
    p.temporal.search_radius = Some(220);
    p.temporal.search_radius_predicted = Some(40);
    p.harris.bucket_size = Some(50);
    p.check.enabled = false;
    let unchecked = run(paper(), &p);
    eprintln!("unchecked: {unchecked:?}");
    assert!(
        unchecked.bad_ok >= 3,
        "the case must be hard: {unchecked:?}"
    );
    p.check.enabled = true;
    let checked = run(paper(), &p);
    eprintln!("checked: {checked:?}");
    assert_eq!(checked.bad_ok, 0, "{checked:?}");
    assert!(checked.drift < 5.0, "{checked:?}");
}

#[test]
fn paper_rig_preset_is_what_the_defaults_derive() {
    let vo = StereoOdometry::new(&paper().rig, &Params::default()).unwrap();
    let preset = StereoOdometry::new(&paper().rig, &Params::paper_rig()).unwrap();
    assert_eq!(vo.params(), preset.params());
}
