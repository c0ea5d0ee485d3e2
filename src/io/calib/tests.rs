use super::*;
use crate::geometry::camera::Distortion;

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const OPENCV: &str = "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\nK1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 319.5, 0., 500., 239.5, 0., 0., 1. ]\nD1: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.1, 0.01, 0., 0., 0. ]\nK2: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 505., 0., 320.5, 0., 505., 240.5, 0., 0., 1. ]\nD2: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.12, 0.02, 0., 0., 0. ]\nR: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]\nT: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ -0.12, 0., 0. ]\n";

const KALIBR: &str = "cam0:\n  camera_model: pinhole\n  intrinsics: [458.654, 457.296, 367.215, 248.375]\n  distortion_model: radtan\n  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n  resolution: [752, 480]\n  rostopic: /cam0/image_raw\ncam1:\n  T_cn_cnm1:\n  - [0.9999972, -0.0023171, -0.0002343, -0.1100741]\n  - [0.0023174, 0.9999834, 0.0053433, 0.0003993]\n  - [0.0002219, -0.0053439, 0.9999857, -0.000853]\n  - [0.0, 0.0, 0.0, 1.0]\n  camera_model: pinhole\n  intrinsics: [457.587, 456.134, 379.999, 255.238]\n  distortion_model: radtan\n  distortion_coeffs: [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]\n  resolution: [752, 480]\n";

fn ros(name: &str, tx: f64) -> String {
    format!("image_width: 640\nimage_height: 480\ncamera_name: {name}\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.05, 0.01, 0, 0, 0]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [0.9998477, 0, 0.0174524, 0, 1, 0, -0.0174524, 0, 0.9998477]\nprojection_matrix:\n  rows: 3\n  cols: 4\n  data: [480, 0, 320, {tx}, 0, 480, 240, 0, 0, 0, 1, 0]\n")
}

#[test]
fn opencv_kalibr_and_ros_formats() {
    let dir = std::env::temp_dir().join(format!("stereovo-calib-fmt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = write(&dir, "stereo.yml", OPENCV);
    assert_eq!(detect_format(&p, OPENCV), CalibFormat::OpenCv);
    let rig = load_rig(&p, None, None).unwrap();
    assert!((rig.baseline() - 0.12).abs() < 1e-12 && rig.right.fx == 505.0 && !rig.is_rectified());
    assert!(matches!(rig.left.distortion, Distortion::RadTan { k1, .. } if k1 == -0.1));

    let p = write(&dir, "camchain.yaml", KALIBR);
    assert_eq!(detect_format(&p, KALIBR), CalibFormat::Kalibr);
    let rig = load_rig(&p, None, None).unwrap();
    assert!((rig.baseline() - 0.1100775).abs() < 1e-4);
    assert_eq!((rig.left.width, rig.left.height), (752, 480));

    let (l, r) = (
        write(&dir, "left.yaml", &ros("left", 0.0)),
        write(&dir, "right.yaml", &ros("right", -48.0)),
    );
    let rig = load_ros_pair(&l, &r).unwrap();
    assert!((rig.baseline() - 0.1).abs() < 1e-9, "{}", rig.baseline());
    assert!(load_rig(&l, None, None)
        .unwrap_err()
        .to_string()
        .contains("load_ros_pair"));
    let bad_r = write(&dir, "right_bad.yaml", &ros("right", 48.0));
    let e = load_ros_pair(&l, &bad_r).unwrap_err().to_string();
    assert!(
        e.contains("right_bad.yaml") && e.contains("projection_matrix"),
        "{e}"
    );
}

#[test]
fn yaml_errors_name_file_line_and_field() {
    let dir = std::env::temp_dir().join(format!("stereovo-calib-err-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = OPENCV.replace("data: [ -0.12, 0., 0. ]", "data: [ -0.12, 0. ]");
    let e = load_rig(&write(&dir, "s.yml", &bad), None, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("s.yml:") && e.contains("`T`") && e.contains("3 numbers"),
        "{e}"
    );
    let bad = KALIBR.replace(
        "intrinsics: [458.654, 457.296, 367.215, 248.375]",
        "intrinsics: [458.654, 457.296]",
    );
    let e = load_rig(&write(&dir, "c.yaml", &bad), None, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("c.yaml:3") && e.contains("cam0.intrinsics"),
        "{e}"
    );
    let bad = OPENCV.replace("K2:", "Kx:");
    let e = load_rig(&write(&dir, "m.yml", &bad), None, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("K2") && e.contains("missing"), "{e}");
}

const KITTI: &str = "7.070912e+02 0 6.018873e+02 0 0 7.070912e+02 1.831104e+02 0 0 0 1 0\n7.070912e+02 0 6.018873e+02 -3.798145e+02 0 7.070912e+02 1.831104e+02 0 0 0 1 0";

#[test]
fn kitti_unlabelled_and_labelled() {
    let a = parse_kitti(KITTI, "calib.txt", 1226, 370).unwrap();
    assert!((a.baseline() - 0.53715).abs() < 1e-4);
    let labelled = KITTI
        .lines()
        .enumerate()
        .map(|(i, l)| format!("P{i}: {l}"))
        .collect::<Vec<_>>()
        .join("\n")
        + "\nP2: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 1 0 0 0 0 1 0 0 0 0 1 0";
    let b = parse_kitti(&labelled, "calib.txt", 1226, 370).unwrap();
    assert_eq!(a, b);
}

#[test]
fn kitti_errors_name_line_and_field() {
    let bad = KITTI.replace("-3.798145e+02", "abc");
    let e = parse_kitti(&bad, "c.txt", 1226, 370)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("c.txt:2") && e.contains("P1") && e.contains("abc"),
        "{e}"
    );
    let e = parse_kitti(KITTI.lines().next().unwrap(), "c.txt", 1226, 370)
        .unwrap_err()
        .to_string();
    assert!(e.contains("P1") && e.contains("missing"), "{e}");
    let swapped = KITTI.lines().rev().collect::<Vec<_>>().join("\n");
    assert!(parse_kitti(&swapped, "c.txt", 1226, 370)
        .unwrap_err()
        .to_string()
        .contains("baseline"));
}

#[test]
fn rig_toml_roundtrip_and_yaml() {
    let rig = crate::synth::paper_rig();
    let text = rig_to_toml(&rig);
    let dir = std::env::temp_dir().join(format!("stereovo-calib-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("rig.toml");
    std::fs::write(&p, &text).unwrap();
    let back = load_rig(&p, None, None).unwrap();
    assert!(
        (back.t_right_left.to_homogeneous() - rig.t_right_left.to_homogeneous()).amax() < 1e-12
    );
    assert_eq!(back.left, rig.left);
    let yaml = "left: {width: 640, height: 480, fx: 500, fy: 500}\nright: {width: 640, height: 480, fx: 500, fy: 500, distortion: {model: radtan, coeffs: [-0.1, 0.01, 0, 0]}}\nT_right_left: [[1,0,0,-0.1],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n";
    let py = dir.join("rig.yaml");
    std::fs::write(&py, yaml).unwrap();
    let r = load_rig(&py, None, None).unwrap();
    assert!(!r.is_rectified());
    assert_eq!(r.left.cx, 319.5);
    std::fs::write(&py, "left: {width: 640, height: 480, fx: -5, fy: 500}\nright: {width: 640, height: 480, fx: 500, fy: 500}\nT_right_left: [[1,0,0,-0.1],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n").unwrap();
    let e = load_rig(&py, None, None).unwrap_err().to_string();
    assert!(e.contains("left.fx") && e.contains("> 0"), "{e}");
    std::fs::write(
        &py,
        "left: {width: 640, height: 480, fx: 5, fy: 500}\nright: {width: 640\n",
    )
    .unwrap();
    assert!(matches!(
        load_rig(&py, None, None),
        Err(Error::Parse { .. })
    ));
}
