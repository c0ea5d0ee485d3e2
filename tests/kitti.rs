//! The real KITTI subset (51 frames, 59.9 m) read from ../shared/data or $STEREOVO_KITTI_DIR.
//! Skipped when absent, except under CI=true where absence is a failure. Bounds are loose
//! regression guards; the measured figures are printed (run with --nocapture).

use std::path::PathBuf;

use stereovo::base::image::load_gray;
use stereovo::io::calib::load_rig;
use stereovo::io::eval::{evaluate, evaluate_range, Evaluation};
use stereovo::io::trajectory::load_trajectory;
use stereovo::{Params, StereoOdometry, TrackingStatus};

mod shared_data;

fn kitti_dir() -> Option<PathBuf> {
    shared_data::shared_data(
        "STEREOVO_KITTI_DIR",
        "kitti_odometry/KITTI_sequence_1",
        "calib.txt",
        "KITTI data",
    )
}

/// The whole sequence's evaluation, frames 12-50's (the ground truth's frames 1-12 are
/// interpolated, see scripts/kitti_crosscheck.py), and the statuses.
fn run(d: &std::path::Path, params: &Params) -> (Evaluation, Evaluation, Vec<TrackingStatus>) {
    let first = load_gray(&d.join("image_l/000000.png")).unwrap();
    let rig = load_rig(
        &d.join("calib.txt"),
        None,
        Some((first.width(), first.height())),
    )
    .unwrap();
    let mut vo = StereoOdometry::new(&rig, params).unwrap();
    for i in 0..51 {
        let l = load_gray(&d.join(format!("image_l/{i:06}.png"))).unwrap();
        let r = load_gray(&d.join(format!("image_r/{i:06}.png"))).unwrap();
        vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap();
    }
    let (gt, _) = load_trajectory(&d.join("poses.txt")).unwrap();
    (
        evaluate(&gt, vo.trajectory()).unwrap(),
        evaluate_range(&gt, vo.trajectory(), 12, 50).unwrap(),
        vo.statuses().to_vec(),
    )
}

#[test]
fn kitti_sequence_accuracy() {
    let Some(d) = kitti_dir() else { return };
    let (ev, tail, statuses) = run(&d, &Params::default());
    println!("full pipeline:\n{ev}\nframes 12-50:\n{tail}");
    assert!(
        statuses.iter().all(|s| *s == TrackingStatus::Ok),
        "{statuses:?}"
    );
    // Measured with the defaults (the sliding window): 0.844 % / 0.0401 deg per frame /
    // 0.916 deg final; frame to frame 0.787 % / 0.0397 / 0.793 (libviso2: 1.04 % / 0.054 /
    // 1.58); re-detecting every frame gives 0.83 %. The bounds sit between these figures and
    // libviso2's.
    assert!(ev.final_drift_percent < 1.0, "{}", ev.final_drift_percent);
    assert!(
        ev.mean_rpe_rotation_deg < 0.05,
        "{}",
        ev.mean_rpe_rotation_deg
    );
    assert!(
        ev.final_rotation_error_deg < 1.2,
        "{}",
        ev.final_rotation_error_deg
    );
    assert!((ev.path_length - 59.86).abs() < 0.1);
    // Frames 12-50, where the ground truth is not interpolated: measured 0.466 % and
    // 0.0177 deg per frame (frame to frame 0.586 %, 0.0177).
    assert!(
        tail.final_drift_percent < 0.8,
        "{}",
        tail.final_drift_percent
    );
    assert!(
        tail.mean_rpe_rotation_deg < 0.025,
        "{}",
        tail.mean_rpe_rotation_deg
    );
}
