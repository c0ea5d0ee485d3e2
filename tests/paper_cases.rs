//! End to end on the project's synthetic reproduction of the paper's experiment: its toed-in
//! rig (pitched 10° down, yawed 5° inward, 20 cm baseline), a textured ground with boxes at
//! 90-150 cm, and the paper's four motions. The paper reports 0.3-0.7 cm and ~0.5° errors; the
//! requirement here is <= 0.02 cm and <= 0.01°.

use nalgebra::Isometry3;
use stereovo::geometry::pose::rotation_angle_deg;
use stereovo::synth::{
    paper_cases, paper_mounts, paper_rig, paper_scene, render_sequence, RenderParams,
};
use stereovo::{estimate_pose, Params};

fn run_case(motion: &Isometry3<f64>, params: &Params) -> (f64, f64, usize) {
    let rig = paper_rig();
    let (t_rover_left, _) = paper_mounts();
    let seq = render_sequence(
        &paper_scene(),
        &rig,
        &t_rover_left,
        &[Isometry3::identity(), *motion],
        &RenderParams::default(),
    );
    let est = estimate_pose(
        &seq.left[0].view().unwrap(),
        &seq.right[0].view().unwrap(),
        &seq.left[1].view().unwrap(),
        &seq.right[1].view().unwrap(),
        &rig,
        params,
    )
    .unwrap();
    assert!(est.ok(), "{:?}", est);
    let truth = seq.poses[1].to_motion();
    let d = est.motion.0.inverse() * truth.0;
    let terr = d.translation.vector.norm();
    let rerr = rotation_angle_deg(&d.rotation.to_rotation_matrix().into_inner());
    (terr, rerr, est.num_inliers)
}

#[test]
fn paper_cases_meet_accuracy_targets() {
    let params = Params::paper_rig();
    for (name, m) in paper_cases() {
        let (t, r, n) = run_case(&m, &params);
        println!("{name:28} translation error {t:.5} cm  rotation error {r:.5} deg  inliers {n}");
        assert!(t <= 0.02, "{name}: translation error {t} cm");
        assert!(r <= 0.01, "{name}: rotation error {r} deg");
    }
}

/// Raw distorted images go in directly: the distortion is folded into the rectification map.
/// Rendered through radial-tangential lenses, the paper's cases must stay within the same
/// targets as undistorted images.
#[test]
fn distorted_cameras_give_the_same_poses() {
    use stereovo::geometry::camera::Distortion;
    let mut rig = paper_rig();
    rig.left = rig
        .left
        .with_distortion(Distortion::RadTan {
            k1: -0.12,
            k2: 0.04,
            p1: 8e-4,
            p2: -5e-4,
            k3: 0.0,
        })
        .unwrap();
    rig.right = rig
        .right
        .with_distortion(Distortion::RadTan {
            k1: -0.1,
            k2: 0.03,
            p1: -6e-4,
            p2: 4e-4,
            k3: 0.0,
        })
        .unwrap();
    assert!(!rig.is_rectified());
    let (t_rover_left, _) = paper_mounts();
    let params = Params::paper_rig();
    for (name, m) in paper_cases().into_iter().skip(1).step_by(2) {
        let seq = render_sequence(
            &paper_scene(),
            &rig,
            &t_rover_left,
            &[Isometry3::identity(), m],
            &RenderParams::default(),
        );
        let (l0, r0, l1, r1) = (
            seq.left[0].view().unwrap(),
            seq.right[0].view().unwrap(),
            seq.left[1].view().unwrap(),
            seq.right[1].view().unwrap(),
        );
        let est = estimate_pose(&l0, &r0, &l1, &r1, &rig, &params).unwrap();
        assert!(est.ok(), "{name}: {est:?}");
        let d = est.motion.0.inverse() * seq.poses[1].to_motion().0;
        let (t, r) = (
            d.translation.vector.norm(),
            rotation_angle_deg(&d.rotation.to_rotation_matrix().into_inner()),
        );
        println!("distorted {name:28} translation error {t:.5} cm  rotation error {r:.5} deg");
        assert!(t <= 0.02 && r <= 0.01, "{name}: {t} cm, {r} deg");
    }
}
