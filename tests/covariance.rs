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
