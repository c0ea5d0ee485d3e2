//! Recordings opened from one path (`stereovo run SOURCE`): an EuRoC/TUM-VI ASL folder written
//! here from the renderer, through radial-tangential lenses and a toed-in right camera, must
//! give the same trajectory as the equivalent image-folder run; EuRoC's own sensor.yaml files
//! (../shared/data/euroc_calib) parse to their documented values.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Vector3};
use stereovo::base::image::save_gray;
use stereovo::cli::main_with_args;
use stereovo::geometry::camera::{Camera, Distortion};
use stereovo::geometry::pose::{iso_from_rt, rot_x, rot_y};
use stereovo::io::calib::{load_asl_rig, parse_asl_camera, rig_to_toml};
use stereovo::io::trajectory::load_trajectory;
use stereovo::synth::{paper_scene, render_sequence, RenderParams};
use stereovo::StereoRig;

mod shared_data;

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("stereovo-rec-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A sensor.yaml as EuRoC writes it (`%YAML:1.0`, T_BS under `data:`, row-major).
fn sensor_yaml(cam: &Camera, t_bs: &Isometry3<f64>) -> String {
    let m = t_bs.to_homogeneous();
    let data: Vec<String> = (0..4)
        .flat_map(|r| (0..4).map(move |c| (r, c)))
        .map(|(r, c)| format!("{:?}", m[(r, c)]))
        .collect();
    let Distortion::RadTan { k1, k2, p1, p2, .. } = cam.distortion else {
        panic!("radtan expected")
    };
    format!(
        "%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\ncomment: test\n\n\
         T_BS:\n  cols: 4\n  rows: 4\n  data: [{}]\n\nrate_hz: 20\nresolution: [{}, {}]\n\
         camera_model: pinhole\nintrinsics: [{:?}, {:?}, {:?}, {:?}] #fu, fv, cu, cv\n\
         distortion_model: radial-tangential\ndistortion_coefficients: [{k1:?}, {k2:?}, {p1:?}, {p2:?}]\n",
        data.join(", "),
        cam.width,
        cam.height,
        cam.fx,
        cam.fy,
        cam.cx,
        cam.cy
    )
}

/// Two 640x480 cameras through radial-tangential lenses (the left one with `k3`), their
/// principal points off centre and focal lengths 0.7 % apart, as real pairs are.
fn radtan_cameras(k3: f64) -> (Camera, Camera) {
    let k = |f: f64| Camera::new(f, f, 319.5 + 2.0, 239.5 - 1.5, 640, 480).unwrap();
    let left = k(600.0)
        .with_distortion(Distortion::RadTan {
            k1: -0.12,
            k2: 0.03,
            p1: 4e-4,
            p2: -3e-4,
            k3,
        })
        .unwrap();
    let right = k(604.0)
        .with_distortion(Distortion::RadTan {
            k1: -0.1,
            k2: 0.02,
            p1: -2e-4,
            p2: 5e-4,
            k3: 0.0,
        })
        .unwrap();
    (left, right)
}

/// `n` frames of the paper's scene seen by `rig` pitched 10° down, walking forward 2 units and
/// sideways 0.2 a frame while turning 0.3°.
fn render_walk(rig: &StereoRig, n: usize, seed: u64) -> stereovo::synth::SyntheticSequence {
    let mount = iso_from_rt(&rot_x(-10f64.to_radians()), &Vector3::zeros());
    let poses: Vec<Isometry3<f64>> = (0..n)
        .map(|i| {
            iso_from_rt(
                &rot_y((0.3 * i as f64).to_radians()),
                &Vector3::new(0.2 * i as f64, 0.0, -20.0 + 2.0 * i as f64),
            )
        })
        .collect();
    render_sequence(
        &paper_scene(),
        rig,
        &mount,
        &poses,
        &RenderParams {
            supersample: 2,
            noise_sigma: 0.5,
            noise_seed: seed,
        },
    )
}

/// `stereovo run --calib rig.toml --left drive/image_00/data --right drive/image_01/data`
/// with `rig` written to `root/rig.toml`; its trajectory.
fn run_folders(root: &Path, rig: &StereoRig, drive: &Path) -> Vec<stereovo::geometry::pose::Pose> {
    std::fs::write(root.join("rig.toml"), rig_to_toml(rig)).unwrap();
    let b = root.join("b.txt");
    let code = main_with_args(args(&[
        "stereovo",
        "run",
        "-q",
        "--calib",
        root.join("rig.toml").to_str().unwrap(),
        "--left",
        drive.join("image_00/data").to_str().unwrap(),
        "--right",
        drive.join("image_01/data").to_str().unwrap(),
        "--out",
        b.to_str().unwrap(),
    ]));
    assert_eq!(code, 0);
    load_trajectory(&b).unwrap().0
}

fn args(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

#[test]
fn an_asl_folder_runs_like_the_image_folders() {
    let (left, right) = radtan_cameras(0.0);
    // Right camera 11 cm to the right, toed in by 1°, as X_right = T X_left.
    let t_right_left = iso_from_rt(&rot_y(-1f64.to_radians()), &Vector3::new(-11.0, 0.0, 0.0));
    let rig = StereoRig::from_isometry(left, right, t_right_left).unwrap();
    // The body (IMU) frame is rotated against the cameras, as on the EuRoC MAV.
    let t_bs0 = iso_from_rt(
        &Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        &Vector3::new(-2.0, -6.0, 1.0),
    );
    let t_bs1 = t_bs0 * t_right_left.inverse();
    let n = 6;
    let seq = render_walk(&rig, n, 5);
    let dir = tmpdir("asl");
    let mav = dir.join("mav0");
    for (c, cam, t_bs, imgs) in [
        ("cam0", &rig.left, &t_bs0, &seq.left),
        ("cam1", &rig.right, &t_bs1, &seq.right),
    ] {
        let d = mav.join(c);
        std::fs::create_dir_all(d.join("data")).unwrap();
        std::fs::write(d.join("sensor.yaml"), sensor_yaml(cam, t_bs)).unwrap();
        let mut csv = String::from("#timestamp [ns],filename\n");
        for (i, img) in imgs.iter().enumerate() {
            // 20 Hz; cam1 stamped 1 ms later, as unsynchronised cameras are.
            let t = 1_403_715_273_262_142_976i64
                + 50_000_000 * i as i64
                + (c == "cam1") as i64 * 1_000_000;
            save_gray(img, &d.join(format!("data/{t}.png"))).unwrap();
            csv.push_str(&format!("{t},{t}.png\n"));
        }
        std::fs::write(d.join("data.csv"), csv).unwrap();
    }
    let asl_out = dir.join("asl.txt");
    let code = main_with_args(args(&[
        "stereovo",
        "run",
        "-q",
        dir.to_str().unwrap(),
        "--out",
        asl_out.to_str().unwrap(),
        "--format",
        "tum",
    ]));
    assert_eq!(code, 0);
    // The same images as two folders, with the calibration the ASL files give.
    let parsed =
        load_asl_rig(&mav.join("cam0/sensor.yaml"), &mav.join("cam1/sensor.yaml")).unwrap();
    let d = (parsed.t_right_left.translation.vector - t_right_left.translation.vector).norm();
    assert!(d < 1e-12, "T_right_left from the two T_BS: off by {d}");
    std::fs::write(dir.join("rig.toml"), rig_to_toml(&parsed)).unwrap();
    let folder_out = dir.join("folder.txt");
    let code = main_with_args(args(&[
        "stereovo",
        "run",
        "-q",
        "--calib",
        dir.join("rig.toml").to_str().unwrap(),
        "--left",
        mav.join("cam0/data").to_str().unwrap(),
        "--right",
        mav.join("cam1/data").to_str().unwrap(),
        "--out",
        folder_out.to_str().unwrap(),
    ]));
    assert_eq!(code, 0);
    let (a, stamps) = load_trajectory(&asl_out).unwrap();
    let (b, _) = load_trajectory(&folder_out).unwrap();
    assert_eq!(a.len(), n);
    for (pa, pb) in a.iter().zip(&b) {
        // TUM keeps 9 decimals: the same poses to that.
        assert!((pa.0.translation.vector - pb.0.translation.vector).norm() < 1e-8);
        assert!(pa.0.rotation.angle_to(&pb.0.rotation) < 1e-8);
    }
    // The TUM times are the cam0 stamps, in seconds.
    let stamps = stamps.unwrap();
    assert!((stamps[1] - stamps[0] - 0.05).abs() < 1e-6 && stamps[0] > 1.4e9);
    // And the calibration is right: the path follows the ground truth (units cm).
    let ev = stereovo::io::eval::evaluate(&seq.poses, &a).unwrap();
    assert!(ev.final_drift_percent < 1.0, "{ev}");
    // EuRoC's ground truth is the body in a world frame: T_W_B = T_W_cam0 T_BS0⁻¹, here with
    // the world 1 m off and turned, stamped as cam0. `stereovo eval` turns it back into cam0
    // poses through T_BS, associates by time and re-bases on the first match.
    let world = iso_from_rt(&rot_y(0.7), &Vector3::new(100.0, -3.0, 7.0));
    let gt_dir = mav.join("state_groundtruth_estimate0");
    std::fs::create_dir_all(&gt_dir).unwrap();
    let mut csv = String::from("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []\n");
    for (i, p) in seq.poses.iter().enumerate() {
        let t_wb = world * p.0 * t_bs0.inverse();
        let (t, q) = (t_wb.translation.vector, t_wb.rotation);
        let ns = 1_403_715_273_262_142_976i64 + 50_000_000 * i as i64;
        csv.push_str(&format!(
            "{ns},{:?},{:?},{:?},{:?},{:?},{:?},{:?},0,0,0\n",
            t.x, t.y, t.z, q.w, q.i, q.j, q.k
        ));
    }
    std::fs::write(gt_dir.join("data.csv"), csv).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_stereovo"))
        .args(["eval", "--gt"])
        .arg(gt_dir.join("data.csv"))
        .arg("--est")
        .arg(&asl_out)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert_eq!(out.status.code(), Some(0), "{text}");
    assert!(text.contains(&format!("associated {n} poses")), "{text}");
    let drift: f64 = text
        .lines()
        .find(|l| l.contains("final drift"))
        .and_then(|l| l.split_whitespace().find_map(|w| w.parse().ok()))
        .unwrap();
    assert!(
        (drift - ev.final_drift_percent).abs() < 1e-3,
        "{text} vs {ev}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_folder_that_is_not_a_recording_names_what_it_expects() {
    let dir = tmpdir("none");
    let code = main_with_args(args(&[
        "stereovo",
        "run",
        dir.to_str().unwrap(),
        "--out",
        "/tmp/x.txt",
    ]));
    assert_eq!(code, 1);
    let e = stereovo::io::recording::open_recording(&dir)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("mav0/cam0/data.csv") && e.contains("--calib"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `$STEREOVO_EUROC_CALIB_DIR`, else beside the KITTI data (`$STEREOVO_KITTI_DIR/../..`), else
/// ../shared/data/euroc_calib. Skipped when absent (only the KITTI data is required under CI).
fn euroc_dir() -> Option<PathBuf> {
    let candidates = [
        std::env::var("STEREOVO_EUROC_CALIB_DIR")
            .ok()
            .map(PathBuf::from),
        std::env::var("STEREOVO_KITTI_DIR")
            .ok()
            .map(|k| Path::new(&k).join("../../euroc_calib")),
        Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/euroc_calib")),
    ];
    let found = candidates
        .iter()
        .flatten()
        .find(|d| d.join("cam0_sensor.yaml").exists())
        .cloned();
    if found.is_none() {
        eprintln!("skipping: no EuRoC calibration (set STEREOVO_EUROC_CALIB_DIR)");
    }
    found
}

#[test]
fn euroc_sensor_yaml_parses_to_its_documented_values() {
    let Some(d) = euroc_dir() else { return };
    let text = std::fs::read_to_string(d.join("cam0_sensor.yaml")).unwrap();
    let c0 = parse_asl_camera(&text, "cam0_sensor.yaml").unwrap();
    assert_eq!((c0.camera.width, c0.camera.height), (752, 480));
    assert_eq!(
        (c0.camera.fx, c0.camera.fy, c0.camera.cx, c0.camera.cy),
        (458.654, 457.296, 367.215, 248.375)
    );
    assert_eq!(
        c0.camera.distortion,
        Distortion::RadTan {
            k1: -0.28340811,
            k2: 0.07395907,
            p1: 0.00019359,
            p2: 1.76187114e-05,
            k3: 0.0
        }
    );
    assert_eq!(c0.rate_hz, Some(20.0));
    assert!(
        (c0.t_body_cam.translation.vector
            - Vector3::new(-0.0216401454975, -0.064676986768, 0.00981073058949))
        .norm()
            < 1e-12
    );
    let rig = load_asl_rig(&d.join("cam0_sensor.yaml"), &d.join("cam1_sensor.yaml")).unwrap();
    // Documented: baseline about 0.110 m, cam1 to the right of cam0 (x_right = x_left - b).
    // The expected values are inv(T_BS1) T_BS0 computed with numpy from the two files:
    // t = (-0.110074, 0.000399, -0.000854), a 0.818° rotation, mostly about x.
    let t = rig.t_right_left.translation.vector;
    assert!(
        (rig.baseline() - 0.110078).abs() < 1e-6,
        "{}",
        rig.baseline()
    );
    assert!(
        (t - Vector3::new(-0.110074, 0.000399, -0.000854)).norm() < 2e-6,
        "{t}"
    );
    let angle = rig.t_right_left.rotation.angle().to_degrees();
    assert!((angle - 0.8184).abs() < 1e-3, "{angle}");
}

/// A KITTI odometry sequence folder (labelled P0..P3 and Tr lines, image_0/image_1, times.txt)
/// written from the renderer runs like its image folders, with the times.txt stamps.
#[test]
fn a_kitti_odometry_folder_runs_like_the_image_folders() {
    let k = Matrix3::new(600.0, 0.0, 319.5, 0.0, 600.0, 239.5, 0.0, 0.0, 1.0);
    let rig = StereoRig::rectified(&k, 0.54, 640, 480).unwrap();
    let mount = iso_from_rt(&rot_x(-5f64.to_radians()), &Vector3::zeros());
    // A KITTI-like rig with a 0.54-unit baseline in the paper scene (units cm): ~16 px of
    // disparity at 20 units.
    let poses: Vec<Isometry3<f64>> = (0..5)
        .map(|i| {
            iso_from_rt(
                &rot_y((0.2 * i as f64).to_radians()),
                &Vector3::new(0.0, 0.0, -20.0 + 1.5 * i as f64),
            )
        })
        .collect();
    let seq = render_sequence(
        &paper_scene(),
        &rig,
        &mount,
        &poses,
        &RenderParams {
            supersample: 2,
            noise_sigma: 0.5,
            noise_seed: 9,
        },
    );
    let dir = tmpdir("kitti");
    let fx = |p: f64| format!("{p:.12e}");
    let p = |tx: f64| format!("{} 0 319.5 {} 0 600 239.5 0 0 0 1 0", fx(600.0), fx(tx));
    std::fs::write(
        dir.join("calib.txt"),
        format!(
            "P0: {}\nP1: {}\nP2: {}\nP3: {}\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n",
            p(0.0),
            p(-600.0 * 0.54),
            p(0.0),
            p(-600.0 * 0.54)
        ),
    )
    .unwrap();
    let mut times = String::new();
    for (side, imgs) in [("image_0", &seq.left), ("image_1", &seq.right)] {
        std::fs::create_dir_all(dir.join(side)).unwrap();
        for (i, img) in imgs.iter().enumerate() {
            save_gray(img, &dir.join(format!("{side}/{i:06}.png"))).unwrap();
        }
    }
    for i in 0..seq.left.len() {
        times.push_str(&format!("{:.6e}\n", 0.1036 * i as f64));
    }
    std::fs::write(dir.join("times.txt"), times).unwrap();
    let (a, b) = (dir.join("a.txt"), dir.join("b.txt"));
    let code = main_with_args(args(&[
        "stereovo",
        "run",
        "-q",
        dir.to_str().unwrap(),
        "--out",
        a.to_str().unwrap(),
        "--format",
        "tum",
    ]));
    assert_eq!(code, 0);
    let code = main_with_args(args(&[
        "stereovo",
        "run",
        "-q",
        "--calib",
        dir.join("calib.txt").to_str().unwrap(),
        "--left",
        dir.join("image_0").to_str().unwrap(),
        "--right",
        dir.join("image_1").to_str().unwrap(),
        "--out",
        b.to_str().unwrap(),
        "--format",
        "tum",
        "--times",
        dir.join("times.txt").to_str().unwrap(),
    ]));
    assert_eq!(code, 0);
    assert_eq!(
        std::fs::read_to_string(&a).unwrap(),
        std::fs::read_to_string(&b).unwrap()
    );
    let (est, stamps) = load_trajectory(&a).unwrap();
    assert!((stamps.unwrap()[2] - 0.2072).abs() < 1e-9);
    let ev = stereovo::io::eval::evaluate(&seq.poses, &est).unwrap();
    assert!(ev.final_drift_percent < 1.0, "{ev}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The shared KITTI folder as a recording gives the --calib/--left/--right run's trajectory.
#[test]
fn the_kitti_subset_as_a_recording() {
    let Some(d) = shared_data::shared_data(
        "STEREOVO_KITTI_DIR",
        "kitti_odometry/KITTI_sequence_1",
        "calib.txt",
        "KITTI data",
    ) else {
        return;
    };
    let dir = tmpdir("kitti-subset");
    let (a, b) = (dir.join("a.txt"), dir.join("b.txt"));
    assert_eq!(
        main_with_args(args(&[
            "stereovo",
            "run",
            "-q",
            d.to_str().unwrap(),
            "--out",
            a.to_str().unwrap()
        ])),
        0
    );
    assert_eq!(
        main_with_args(args(&[
            "stereovo",
            "run",
            "-q",
            "--calib",
            d.join("calib.txt").to_str().unwrap(),
            "--left",
            d.join("image_l").to_str().unwrap(),
            "--right",
            d.join("image_r").to_str().unwrap(),
            "--out",
            b.to_str().unwrap(),
        ])),
        0
    );
    let text = std::fs::read_to_string(&a).unwrap();
    assert_eq!(text.lines().count(), 51);
    assert_eq!(text, std::fs::read_to_string(&b).unwrap());
    let _ = std::fs::remove_dir_all(&dir);
}

/// A KITTI raw `_sync` drive (image_00/data, image_01/data, timestamps.txt) under a date folder
/// with calib_cam_to_cam.txt runs like its image folders; without the calibration beside it,
/// the error names what is missing.
#[test]
fn a_kitti_raw_drive_runs_like_the_image_folders() {
    let (rig, seq) = {
        let k = Matrix3::new(600.0, 0.0, 319.5, 0.0, 600.0, 239.5, 0.0, 0.0, 1.0);
        let rig = StereoRig::rectified(&k, 20.0, 640, 480).unwrap();
        let mount = iso_from_rt(&rot_x(-10f64.to_radians()), &Vector3::zeros());
        let poses: Vec<Isometry3<f64>> = (0..4)
            .map(|i| {
                iso_from_rt(
                    &rot_y((0.3 * i as f64).to_radians()),
                    &Vector3::new(0.0, 0.0, -20.0 + 2.0 * i as f64),
                )
            })
            .collect();
        let seq = render_sequence(
            &paper_scene(),
            &rig,
            &mount,
            &poses,
            &RenderParams {
                supersample: 2,
                noise_sigma: 0.5,
                noise_seed: 4,
            },
        );
        (rig, seq)
    };
    let root = tmpdir("raw");
    let date = root.join("2011_09_26");
    let drive = date.join("2011_09_26_drive_0001_sync");
    let mut stamps = String::new();
    for i in 0..seq.left.len() {
        stamps.push_str(&format!(
            "2011-09-26 13:02:{:012.9}\n",
            25.0 + 0.1036 * i as f64
        ));
    }
    for (cam, imgs) in [("image_00", &seq.left), ("image_01", &seq.right)] {
        std::fs::create_dir_all(drive.join(cam).join("data")).unwrap();
        for (i, img) in imgs.iter().enumerate() {
            save_gray(img, &drive.join(format!("{cam}/data/{i:010}.png"))).unwrap();
        }
        std::fs::write(drive.join(cam).join("timestamps.txt"), &stamps).unwrap();
    }
    let out = drive.join("est.txt");
    let run = |src: &Path| {
        main_with_args(args(&[
            "stereovo",
            "run",
            "-q",
            src.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--format",
            "tum",
        ]))
    };
    // No calibration beside the drive yet.
    let e = stereovo::io::recording::open_recording(&drive)
        .unwrap_err()
        .to_string();
    assert!(e.contains("calib_cam_to_cam.txt"), "{e}");
    assert_eq!(run(&drive), 1);
    let p = |tx: f64| {
        format!("6.000000e+02 0.000000e+00 3.195000e+02 {tx:e} 0.000000e+00 6.000000e+02 2.395000e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00")
    };
    std::fs::write(
        date.join("calib_cam_to_cam.txt"),
        format!(
            "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\nS_00: 1.392000e+03 5.120000e+02\n\
             S_rect_00: 6.400000e+02 4.800000e+02\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_00: {}\n\
             S_rect_01: 6.400000e+02 4.800000e+02\nP_rect_01: {}\n",
            p(0.0),
            p(-600.0 * 20.0)
        ),
    )
    .unwrap();
    let rec = stereovo::io::recording::open_recording(&drive).unwrap();
    assert_eq!((rec.kind, rec.pairs.len()), ("kitti_raw", 4));
    assert!((rec.rig.baseline() - rig.baseline()).abs() < 1e-12);
    assert!(
        (rec.pairs[1].time - rec.pairs[0].time - 0.1036).abs() < 1e-6 && rec.pairs[0].time > 1.3e9
    );
    assert_eq!(run(&drive), 0);
    let (est, _) = load_trajectory(&out).unwrap();
    let ev = stereovo::io::eval::evaluate(&seq.poses, &est).unwrap();
    assert!(ev.final_drift_percent < 1.0, "{ev}");
    // The same images as two folders with the same calibration: the same trajectory.
    let folder = run_folders(&root, &rec.rig, &drive);
    for (pa, pb) in est.iter().zip(&folder) {
        assert!((pa.0.translation.vector - pb.0.translation.vector).norm() < 1e-8);
    }
    let _ = std::fs::remove_dir_all(&root);
}

/// A KITTI raw `_extract` drive: raw images through radial-tangential lenses, a toed-in right
/// camera 1 ms late and one right frame too many, calibrated by K_0x/D_0x/S_0x/R_0x/T_0x (with
/// a camera 0 that is not the reference, T_00 ≠ I). It pairs by time, reports the extra frame,
/// and runs like the same images as two folders with the same rig.
#[test]
fn a_kitti_raw_extract_drive_pairs_by_time_and_runs_like_the_image_folders() {
    let (left, right) = radtan_cameras(0.001);
    let t_right_left = iso_from_rt(&rot_y(-1f64.to_radians()), &Vector3::new(-11.0, 0.0, 0.2));
    let rig = StereoRig::from_isometry(left, right, t_right_left).unwrap();
    // KITTI's reference is camera 0 of the rig of four; give camera 0 a pose of its own.
    let t00 = iso_from_rt(&rot_x(0.2f64.to_radians()), &Vector3::new(1.0, -2.0, 3.0));
    let t01 = t_right_left * t00;
    let seq = render_walk(&rig, 5, 6);
    let root = tmpdir("extract");
    let date = root.join("2011_09_26");
    let drive = date.join("2011_09_26_drive_0002_extract");
    let n = seq.left.len();
    for (cam, imgs, lag_ms, extra) in [
        ("image_00", &seq.left, 0.0, false),
        ("image_01", &seq.right, 1.0, true),
    ] {
        std::fs::create_dir_all(drive.join(cam).join("data")).unwrap();
        let mut stamps = String::new();
        let frames = n + extra as usize;
        for i in 0..frames {
            let img = &imgs[i.min(n - 1)];
            save_gray(img, &drive.join(format!("{cam}/data/{i:010}.png"))).unwrap();
            stamps.push_str(&format!(
                "2011-09-26 13:02:{:012.9}\n",
                25.0 + 0.1036 * i as f64 + lag_ms * 1e-3
            ));
        }
        std::fs::write(drive.join(cam).join("timestamps.txt"), &stamps).unwrap();
    }
    let nums = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.12e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let cam_lines = |c: &str, cam: &Camera, t: &Isometry3<f64>| {
        let Distortion::RadTan { k1, k2, p1, p2, k3 } = cam.distortion else {
            panic!("radtan expected")
        };
        let r = t.rotation.to_rotation_matrix();
        let r: Vec<f64> = (0..9).map(|i| r[(i / 3, i % 3)]).collect();
        let kk = cam.k();
        let kk: Vec<f64> = (0..9).map(|i| kk[(i / 3, i % 3)]).collect();
        let tv = t.translation.vector;
        format!(
            "S_{c}: 6.400000e+02 4.800000e+02\nK_{c}: {}\nD_{c}: {}\nR_{c}: {}\nT_{c}: {}\n",
            nums(&kk),
            nums(&[k1, k2, p1, p2, k3]),
            nums(&r),
            nums(&[tv.x, tv.y, tv.z])
        )
    };
    std::fs::write(
        date.join("calib_cam_to_cam.txt"),
        format!(
            "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n{}{}",
            cam_lines("00", &rig.left, &t00),
            cam_lines("01", &rig.right, &t01)
        ),
    )
    .unwrap();
    let rec = stereovo::io::recording::open_recording(&drive).unwrap();
    assert_eq!((rec.kind, rec.pairs.len()), ("kitti_raw", n));
    assert_eq!(rec.unpaired.len(), 1, "{:?}", rec.unpaired);
    assert!(rec.unpaired[0].starts_with("image_01: "));
    let d = rec.rig.t_right_left.inverse() * t_right_left;
    assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9);
    assert_eq!(rec.rig.left.distortion, rig.left.distortion);
    let out = root.join("est.txt");
    let code = main_with_args(args(&[
        "stereovo",
        "run",
        "-q",
        drive.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(code, 0);
    let (est, _) = load_trajectory(&out).unwrap();
    let ev = stereovo::io::eval::evaluate(&seq.poses, &est).unwrap();
    assert!(ev.final_drift_percent < 2.0, "{ev}");
    // The same images as two folders (without the extra right frame), the same rig.
    std::fs::remove_file(drive.join(format!("image_01/data/{n:010}.png"))).unwrap();
    let folder = run_folders(&root, &rec.rig, &drive);
    assert_eq!(folder.len(), est.len());
    for (pa, pb) in est.iter().zip(&folder) {
        assert!((pa.0.translation.vector - pb.0.translation.vector).norm() < 1e-8);
    }
    let _ = std::fs::remove_dir_all(&root);
}
