//! Every calibration and trajectory parser on arbitrary text: errors are fine, panics are not.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let _ = stereovo::io::calib::parse_kitti(text, "fuzz.txt", 64, 48);
    let _ = stereovo::io::calib::parse_opencv(text, "fuzz.yml", Some((64, 48)));
    let _ = stereovo::io::calib::parse_kalibr(text, "fuzz.yaml");
    let dir = std::env::temp_dir();
    let p = dir.join(format!("stereovo-fuzz-{}.txt", std::process::id()));
    if std::fs::write(&p, text).is_ok() {
        for fmt in ["toml", "yaml"] {
            let _ = stereovo::io::calib::load_rig(&p, fmt.parse().ok(), Some((64, 48)));
        }
        let _ = stereovo::io::trajectory::load_trajectory(&p);
        let _ = stereovo::io::calib::load_ros_pair(&p, &p);
    }
});
