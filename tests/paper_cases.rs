//! End to end on the project's synthetic reproduction of the paper's experiment: its toed-in
//! rig (pitched 10° down, yawed 5° inward, 20 cm baseline), a textured ground with boxes at
//! 90-150 cm, and the paper's four motions. The paper reports 0.3-0.7 cm and ~0.5° errors; the
//! requirement here is <= 0.02 cm and <= 0.01°.

use nalgebra::Isometry3;
use stereovo::pose::rotation_angle_deg;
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
