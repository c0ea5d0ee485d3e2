//! How honest `PoseEstimate::covariance` is on rendered rigs with exact ground truth: the mean
//! normalised estimation error squared of the `ok` frames (6 for a consistent covariance).
//! `cargo run --release --example nees` gives the full table (per axis, chained windows).

use stereovo::synth::scenarios::{car, covariance_nees, handheld, paper_rover, wide_baseline};
use stereovo::Params;

fn mean_p95(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    assert!(n >= 20, "too few ok frames: {n}");
    (
        v.iter().sum::<f64>() / n as f64,
        v[(n * 95 / 100).min(n - 1)],
    )
}

#[test]
fn the_covariance_is_consistent_on_the_rover_the_car_and_the_handheld_rig() {
    // Measured, 40 frames: rover mean 7.0 (p95 16.5), car 6.2 (p95 27), handheld 4.9 (p95
    // 15.5); without the consider term for errors common to a frame's points, the rover and
    // the car gave 14 and 16.
    for (name, seq) in [
        ("rover", paper_rover(40)),
        ("car", car(40)),
        ("handheld", handheld(40)),
    ] {
        let (mean, p95) = mean_p95(covariance_nees(&seq, &Params::default()).unwrap());
        eprintln!("{name}: mean NEES {mean:.2}, p95 {p95:.2}");
        assert!((4.0..9.0).contains(&mean), "{name}: mean NEES {mean}");
        assert!(p95 < 35.0, "{name}: p95 {p95}");
    }
}

#[test]
fn the_wide_baseline_rig_is_still_optimistic_by_what_was_measured() {
    // Measured, 40 frames: mean 16.6, p95 44 (23 and 60 without the consider term): its
    // lateral translation and yaw errors are about 2.5x larger than their sigmas, from an
    // error the model does not have yet. The bound keeps it from getting worse unnoticed.
    let (mean, p95) = mean_p95(covariance_nees(&wide_baseline(40), &Params::default()).unwrap());
    eprintln!("wide: mean NEES {mean:.2}, p95 {p95:.2}");
    assert!(mean < 20.0 && p95 < 55.0, "wide: mean {mean}, p95 {p95}");
}
