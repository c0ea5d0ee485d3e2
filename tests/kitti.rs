//! The real KITTI subset (51 frames, 59.9 m) read from ../shared/data or $STEREOVO_KITTI_DIR.
//! Skipped when absent, except under CI=true where absence is a failure. Bounds are loose
//! regression guards; the measured figures are printed (run with --nocapture).

use std::path::PathBuf;

use stereovo::calib::load_rig;
use stereovo::eval::evaluate;
use stereovo::image::load_gray;
use stereovo::trajectory::load_trajectory;
use stereovo::{Params, StereoOdometry, TrackingStatus};

fn kitti_dir() -> Option<PathBuf> {
    let d = std::env::var("STEREOVO_KITTI_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../shared/data/kitti_odometry/KITTI_sequence_1")
        });
    if d.join("calib.txt").exists() {
        return Some(d);
    }
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!(
            "KITTI data missing at {} (required under CI=true)",
            d.display()
        );
    }
    eprintln!("skipping: KITTI data not found at {}", d.display());
    None
}

fn run(d: &std::path::Path, params: &Params) -> (stereovo::eval::Evaluation, Vec<TrackingStatus>) {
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
        vo.statuses().to_vec(),
    )
}

#[test]
fn kitti_sequence_accuracy() {
    let Some(d) = kitti_dir() else { return };
    let (ev, statuses) = run(&d, &Params::default());
    println!("full pipeline:\n{ev}");
    assert!(
        statuses.iter().all(|s| *s == TrackingStatus::Ok),
        "{statuses:?}"
    );
    // Measured ~0.96 % / 0.042 deg per frame; libviso2 scores 1.04 % / 0.054.
    assert!(ev.final_drift_percent < 2.0, "{}", ev.final_drift_percent);
    assert!(
        ev.mean_rpe_rotation_deg < 0.08,
        "{}",
        ev.mean_rpe_rotation_deg
    );
    assert!((ev.path_length - 59.86).abs() < 0.1);
}
