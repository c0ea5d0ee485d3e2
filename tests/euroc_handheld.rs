//! The real hand-held EuRoC MH_01 slice (150 raw, unrectified pairs, 2.0 m and 82° of
//! rotation in 7.5 s, up to 2.5° between frames, with blur), read as the ASL recording it is
//! by `stereovo run`, from ../shared/data/euroc_mh01_handheld or
//! $STEREOVO_EUROC_HANDHELD_DIR. Skipped when absent, except under CI=true where absence is a
//! failure. Scored against its laser-tracker ground truth (poses_cam0_kitti.txt); the bounds
//! are issue "hard motion"'s targets where they are met, regression guards where not, with the
//! measured figures beside them (printed with --nocapture).

use std::path::PathBuf;

use stereovo::io::eval::evaluate;
use stereovo::io::trajectory::load_trajectory;

mod shared_data;

fn data_dir() -> Option<PathBuf> {
    shared_data::shared_data(
        "STEREOVO_EUROC_HANDHELD_DIR",
        "euroc_mh01_handheld",
        "poses_cam0_kitti.txt",
        "EuRoC MH_01 slice",
    )
}

#[test]
fn the_hand_held_slice_is_measured_in_every_frame_within_its_targets() {
    let Some(d) = data_dir() else { return };
    let out = std::env::temp_dir().join(format!("stereovo-mh01-{}", std::process::id()));
    std::fs::create_dir_all(&out).unwrap();
    let est = out.join("est.txt");
    let log = out.join("log.csv");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_stereovo"))
        .arg("run")
        .arg(&d)
        .arg("--out")
        .arg(&est)
        .arg("--log")
        .arg(&log)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(0), "{stderr}");
    let (gt, _) = load_trajectory(&d.join("poses_cam0_kitti.txt")).unwrap();
    let (traj, _) = load_trajectory(&est).unwrap();
    assert_eq!(traj.len(), 150);
    let ev = evaluate(&gt, &traj).unwrap();
    // The per-frame log (frame, status, ...) after its header and the first frame (`first`):
    // every later frame is measured.
    let statuses: Vec<String> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .skip(2)
        .filter_map(|l| l.split(',').nth(1).map(str::to_string))
        .collect();
    let ok = statuses.iter().filter(|s| s.as_str() == "ok").count();
    eprintln!(
        "MH_01 hand-held: {ok}/{} ok, drift {:.4} %, {:.5}°/frame (max {:.4}°), final rotation {:.3}°, ATE {:.4} m",
        statuses.len(),
        ev.final_drift_percent,
        ev.mean_rpe_rotation_deg,
        ev.max_rpe_rotation_deg,
        ev.final_rotation_error_deg,
        ev.ate_rmse
    );
    // Only what this test wrote goes: the folder stays if anything else is in it.
    for f in [&est, &log] {
        std::fs::remove_file(f).ok();
    }
    std::fs::remove_dir(&out).ok();
    // Measured: 149/149 ok, drift 0.106 % (the target 0.15 %), 0.00821°/frame (target
    // 0.008°, not met: guarded at the measured figure plus 10 %), final rotation 0.209°.
    assert_eq!(statuses.len(), 149);
    assert_eq!(ok, statuses.len(), "{statuses:?}");
    assert!(ev.final_drift_percent < 0.15, "{}", ev.final_drift_percent);
    assert!(
        ev.mean_rpe_rotation_deg < 0.009,
        "{}",
        ev.mean_rpe_rotation_deg
    );
    assert!(
        ev.final_rotation_error_deg < 0.3,
        "{}",
        ev.final_rotation_error_deg
    );
}
