//! The sliding window over keyframes on a short piece of the rendered long car drive
//! (`synth::drives::car_drive`): bit-identical across thread counts, final poses that never
//! change afterwards, every frame final at once without it, and a path no worse than the
//! frame-to-frame estimator's.

use stereovo::io::eval::evaluate;
use stereovo::synth::drives::car_drive;
use stereovo::{GrayImage, Params, Pose, StereoOdometry, StereoRig, TrackingStatus};

fn frames(n: usize) -> (StereoRig, Vec<Pose>, Vec<(GrayImage, GrayImage)>) {
    let d = car_drive(n);
    let f = (0..n).filter_map(|i| d.frame(i)).collect();
    (d.rig, d.poses.clone(), f)
}

fn params(window: usize, threads: usize) -> Params {
    let mut p = Params::default();
    p.window.size = window;
    p.threads = threads;
    p
}

/// Runs `p` over the frames; after every frame, checks that the poses already final are
/// the ones they were when they became final.
fn run(rig: &StereoRig, f: &[(GrayImage, GrayImage)], p: &Params) -> StereoOdometry {
    let mut vo = StereoOdometry::new(rig, p).unwrap();
    let mut settled: Vec<Pose> = Vec::new();
    for (l, r) in f {
        vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap();
        let fin = vo.final_frames();
        assert!(fin >= settled.len() && fin <= vo.trajectory().len());
        assert_eq!(
            &vo.trajectory()[..settled.len()],
            &settled[..],
            "a final pose moved"
        );
        settled = vo.trajectory()[..fin].to_vec();
    }
    vo
}

#[test]
fn window_on_a_short_drive() {
    let (rig, gt, f) = frames(36);
    let off = run(&rig, &f, &params(0, 1));
    // Without the window every frame is final as soon as it is processed.
    assert_eq!(off.final_frames(), f.len());
    let on = run(&rig, &f, &params(6, 1));
    assert!(on.statuses().iter().all(|s| *s == TrackingStatus::Ok));
    // The window holds the last keyframes (on this short piece, all of them): the first
    // frame is final, the last ones are not yet.
    let fin = on.final_frames();
    assert!(fin >= 1 && fin < f.len(), "{fin} of {}", f.len());
    // The same result on three threads, bit for bit.
    let on3 = run(&rig, &f, &params(6, 3));
    assert_eq!(on.trajectory(), on3.trajectory());
    let (e_off, e_on) = (
        evaluate(&gt, off.trajectory()).unwrap(),
        evaluate(&gt, on.trajectory()).unwrap(),
    );
    eprintln!("frame-to-frame:\n{e_off}\nwindow:\n{e_on}");
    // Measured on these 36 frames (42 m): see the printout; the window must not be worse.
    assert!(e_on.final_rotation_error_deg <= e_off.final_rotation_error_deg * 1.05);
    assert!(e_on.final_drift_percent <= e_off.final_drift_percent * 1.05);
}
