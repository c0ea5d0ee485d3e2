//! Inputs that cannot fit their calibration: swapped cameras (rectified or toed-in rigs) are
//! refused with an error that names the fix, a calibration whose rows do not agree on these images gives a warning with
//! the numbers, and a KITTI calib.txt used with images of another size is caught by its
//! principal point.

mod common;

use nalgebra::{Matrix3, Vector3};
use stereovo::geometry::pose::{iso_from_rt, rot_x};
use stereovo::io::calib::principal_point_check;
use stereovo::{Error, Params, StereoOdometry, StereoRig};

#[test]
fn swapped_cameras_are_refused_naming_the_fix() {
    let (rig, seq) = common::synthetic_drive(2, 0.0, Vector3::new(0.0, 0.0, 2.0), 1);
    let mut vo = StereoOdometry::new(&rig, &Params::default()).unwrap();
    let err = vo
        .process(&seq.right[0].view().unwrap(), &seq.left[0].view().unwrap())
        .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, Error::InvalidInput(_)), "{err:?}");
    assert!(
        msg.contains("look swapped") && msg.contains("swap"),
        "{msg}"
    );
    // The right order passes, with a clean bill of health.
    let mut vo = StereoOdometry::new(&rig, &Params::default()).unwrap();
    vo.process(&seq.left[0].view().unwrap(), &seq.right[0].view().unwrap())
        .unwrap();
    let h = vo.calibration_health().unwrap();
    eprintln!("correct rig: {h:?}");
    // Measured: row offset 0.003 px, spread 0.010 px, 10 % negative disparities (165 of 255
    // sampled corners measured).
    assert!(h.warning.is_none(), "{h:?}");
    assert!(
        h.row_offset_px.abs() < 0.1 && h.row_spread_px < 0.1,
        "{h:?}"
    );
    assert!(h.negative_fraction < 0.2, "{h:?}");
}

#[test]
fn swapped_toed_in_cameras_are_refused_too() {
    // Each image is rectified by the other camera's rotation, so the disparities are not just
    // negated (measured: 35 % negative, only 61 of 229 corners matched, no row warning);
    // exchanging the images makes them fit again.
    let seq = stereovo::synth::demo_sequence(1);
    let mut vo = StereoOdometry::new(&seq.rig, &Params::default()).unwrap();
    let err = vo
        .process(&seq.right[0].view().unwrap(), &seq.left[0].view().unwrap())
        .unwrap_err()
        .to_string();
    eprintln!("{err}");
    assert!(
        err.contains("look swapped") && err.contains("exchanged"),
        "{err}"
    );
    let mut vo = StereoOdometry::new(&seq.rig, &Params::default()).unwrap();
    vo.process(&seq.left[0].view().unwrap(), &seq.right[0].view().unwrap())
        .unwrap();
    assert!(vo.calibration_health().unwrap().warning.is_none());
}

#[test]
fn a_calibration_whose_rows_disagree_is_reported() {
    let (rig, seq) = common::synthetic_drive(2, 0.0, Vector3::new(0.0, 0.0, 2.0), 1);
    // The calibration claims the right camera is pitched 0.1° against the left: rectifying
    // with it moves the right rows by about f·tan(0.1°) = 1.05 px.
    let t = rig.t_right_left;
    let pitched = iso_from_rt(&rot_x(0.1f64.to_radians()), &Vector3::zeros()) * t;
    let wrong = StereoRig::from_isometry(rig.left, rig.right, pitched).unwrap();
    let mut vo = StereoOdometry::new(&wrong, &Params::default()).unwrap();
    vo.process(&seq.left[0].view().unwrap(), &seq.right[0].view().unwrap())
        .unwrap();
    let h = vo.calibration_health().unwrap();
    eprintln!("pitched calibration: {h:?}");
    let w = h.warning.as_deref().unwrap_or("");
    assert!(w.contains("rows"), "{h:?}");
    assert!((h.row_offset_px.abs() - 1.05).abs() < 0.3, "{h:?}");
}

#[test]
fn principal_point_tells_images_of_another_size() {
    // KITTI's calibration (1226x370) used with images of half the size.
    let k = Matrix3::new(707.09, 0.0, 601.89, 0.0, 707.09, 183.11, 0.0, 0.0, 1.0);
    let full = StereoRig::rectified(&k, 0.537, 1226, 370).unwrap();
    assert_eq!(principal_point_check(&full).unwrap(), None);
    let half = StereoRig::rectified(&k, 0.537, 613, 185).unwrap();
    let w = principal_point_check(&half).unwrap().unwrap_or_default();
    assert!(w.contains("613x185") && w.contains("601.9"), "{w}");
    // A quarter of the size: the principal point is outside the image, an error.
    let quarter = StereoRig::rectified(&k, 0.537, 306, 92).unwrap();
    let e = principal_point_check(&quarter).unwrap_err().to_string();
    assert!(e.contains("outside the 306x92 image"), "{e}");
}

/// A frame that cannot be measured carries the typed failure with its counts, and the
/// status follows from it.
#[test]
fn failures_are_typed_with_their_counts() {
    use stereovo::{estimate_pose, EstimationFailure, GrayImage, TrackingStatus};
    let (rig, seq) = common::synthetic_drive(2, 0.0, Vector3::new(0.0, 0.0, 0.5), 1);
    let (l, r) = (seq.left[0].view().unwrap(), seq.right[0].view().unwrap());
    let black = GrayImage::new(l.width(), l.height());
    let b = black.view().unwrap();
    let est = estimate_pose(&l, &r, &b, &b, &rig, &Params::default()).unwrap();
    assert_eq!(est.status, TrackingStatus::Lost);
    match est.failure {
        Some(EstimationFailure::FewFeatures { frame, found, need }) => {
            assert_eq!((frame, found, need), ("current", 0, 12));
        }
        ref f => panic!("{f:?}"),
    }
    assert_eq!(est.reason, "only 0 stereo features in the current frame");
    assert_eq!(est.failure.as_ref().map(|f| f.kind()), Some("few_features"));
    let ok = estimate_pose(
        &l,
        &r,
        &seq.left[1].view().unwrap(),
        &seq.right[1].view().unwrap(),
        &rig,
        &Params::default(),
    )
    .unwrap();
    assert!(ok.ok() && ok.failure.is_none() && ok.reason.is_empty());
}
