//! How honest `PoseEstimate::covariance` is on rendered rigs with exact ground truth: the mean
//! normalised estimation error squared of the `ok` frames (6 for a consistent covariance), per
//! frame and chained over 10 frames as the ROS node's `odom` carries it.
//! `cargo run --release --example nees` gives the full table (per axis, chained windows).

use stereovo::synth::scenarios::{
    car, chained_nees, covariance_nees, handheld, paper_rover, wide_baseline,
};
use stereovo::Params;

fn mean_p95(v: Vec<f64>) -> (f64, f64) {
    assert!(v.len() >= 20, "too few ok frames: {}", v.len());
    mean_p95_of(v)
}

fn mean_p95_of(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    (
        v.iter().sum::<f64>() / n as f64,
        v[(n * 95 / 100).min(n - 1)],
    )
}

#[test]
fn the_covariance_is_consistent_on_every_rendered_rig() {
    // A consistent covariance: mean NEES within [4, 9] (6 expected) and a 95th percentile of
    // at most 16 (12.6 expected) on each rig; 60 frames, since the 95th percentile of 40 is
    // one frame. Measured (deterministic renders): rover 5.12 / 14.0, car 4.24 / 11.2,
    // handheld 4.55 / 12.5, wide 7.26 / 15.5. Without the residuals' sandwich estimate (the
    // model and the consider term alone): 7.0 / 16.5, 7.2 / 30.8, 5.1 / 15.5, 14.4 / 35.5.
    for (name, seq) in [
        ("rover", paper_rover(60)),
        ("car", car(60)),
        ("handheld", handheld(60)),
        ("wide", wide_baseline(60)),
    ] {
        let (mean, p95) = mean_p95(covariance_nees(&seq, &Params::default()).unwrap());
        eprintln!("{name}: mean NEES {mean:.2}, p95 {p95:.2}");
        assert!((4.0..9.0).contains(&mean), "{name}: mean NEES {mean}");
        assert!(p95 <= 16.0, "{name}: p95 {p95}");
    }
}

#[test]
fn the_chained_covariance_holds_the_systematic_drift() {
    // The covariance chained over 10 frames as `odom` carries it (each window chained from its
    // own first frame, windows ending every 5 frames: 6-10 a rig), against the pose error over
    // the window. Errors the same in every frame (`PoseEstimate::systematic_factor`) add up
    // before they are squared. Measured, mean NEES (p95), with / without the systematic part:
    // rover 5.23 (12.2) / 19.0 (26.9), car 0.78 (1.5) / 3.22 (9.4), handheld 4.73 (8.9) /
    // 6.87 (12.2), wide 6.63 (20.1) / 26.8 (58.2). The car's first 60 frames drift less than
    // the defaults allow for (pessimistic, the safe side). Bounds: no rig optimistic by more
    // than 1.7x in the mean (a mean of at most 10) or pessimistic beyond 12x (at least 0.5);
    // without the systematic part the rover and the wide rig are 3-4x optimistic.
    let no_systematic = {
        let mut p = Params::default();
        p.motion.principal_point_sigma = 0.0;
        p.motion.baseline_sigma = 0.0;
        p.motion.rotation_sigma = 0.0;
        p.motion.rotation_drift_sigma = 0.0;
        p
    };
    for (name, seq) in [
        ("rover", paper_rover(60)),
        ("car", car(60)),
        ("handheld", handheld(60)),
        ("wide", wide_baseline(60)),
    ] {
        let v = chained_nees(&seq, &Params::default(), 10).unwrap();
        let n = v.len();
        assert!(n >= 6, "{name}: {n} windows");
        let (mean, p95) = mean_p95_of(v);
        let (mean0, p950) = mean_p95_of(chained_nees(&seq, &no_systematic, 10).unwrap());
        eprintln!(
            "{name}: {n} windows, mean NEES {mean:.2}, p95 {p95:.2}; \
             without the systematic part {mean0:.2}, {p950:.2}"
        );
        assert!(
            (0.5..10.0).contains(&mean),
            "{name}: chained mean NEES {mean}"
        );
        assert!(p95 <= 30.0, "{name}: chained p95 {p95}");
        assert!(
            mean <= mean0,
            "{name}: {mean} with the systematic part, {mean0} without"
        );
        if name == "rover" || name == "wide" {
            assert!(mean0 > 15.0, "{name}: without the systematic part {mean0}");
        }
    }
}
