//! The near field (issue "hard motion"): the paper's rig (20 cm baseline, toed in) closing in
//! 3 cm a frame to 40 cm, two baselines, where the disparity reaches 914 px of the 1392 px
//! image and the stereo overlap shrinks to a third of it. On a surface with detail at that
//! range, square on and turned 50°, every frame is measured; on the brick box of the rover
//! scene, whose texture is magnified past its detail below about 50 cm (Harris finds some ten
//! corners in the overlap there, at full, half or quarter resolution), the frames go
//! `lost` from 46 cm, never a wrong `ok`. Tolerances: the measured figures (beside each
//! bound, printed with --nocapture) with room for the renderer's and the platform's noise.

use stereovo::geometry::pose::rotation_angle_deg;
use stereovo::io::eval::evaluate;
use stereovo::synth::scenarios;
use stereovo::synth::SyntheticSequence;
use stereovo::{Params, StereoOdometry, StereoRig};

/// Runs the defaults over `seq` with its own rig: (frames `ok`, final drift %, the worst `ok` step's length
/// error as a fraction of the true step and its rotation error in degrees, statuses).
fn run(seq: &SyntheticSequence) -> (usize, f64, (f64, f64), Vec<String>) {
    run_told(seq, &seq.rig)
}

/// [`run`], the estimator told `rig`.
fn run_told(seq: &SyntheticSequence, rig: &StereoRig) -> (usize, f64, (f64, f64), Vec<String>) {
    let mut vo = StereoOdometry::new(rig, &Params::default()).unwrap();
    let mut ok = Vec::new();
    let mut statuses = Vec::new();
    for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
        if let Some(e) = vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap() {
            statuses.push(format!("{i}: {:?}", e.status));
            if e.ok() {
                ok.push(i);
            }
        }
    }
    let t = vo.trajectory();
    let mut worst = (0.0f64, 0.0f64);
    for &i in &ok {
        let g = seq.poses[i - 1].0.inverse() * seq.poses[i].0;
        let s = t[i - 1].0.inverse() * t[i].0;
        let dl = (s.translation.vector.norm() / g.translation.vector.norm() - 1.0).abs();
        let dr = rotation_angle_deg(
            &(s.rotation.to_rotation_matrix().into_inner()
                * g.rotation.to_rotation_matrix().into_inner().transpose()),
        );
        worst = (worst.0.max(dl), worst.1.max(dr));
    }
    let drift = evaluate(&seq.poses, t).unwrap().final_drift_percent;
    (ok.len(), drift, worst, statuses)
}

/// Asserts that the estimator told `rig` measures every frame of `seq` (41 frames), with a
/// final drift below `max_drift` (%) and every step within `max_step` (fraction of the true
/// step, degrees).
fn measured_in_every_frame(
    label: &str,
    seq: &SyntheticSequence,
    rig: &StereoRig,
    max_drift: f64,
    max_step: (f64, f64),
) {
    let (ok, drift, worst, statuses) = run_told(seq, rig);
    eprintln!(
        "{label}, 160 -> 40 cm: {ok}/40 ok, drift {drift:.4} %, worst ok step {:.3} % / {:.4}°",
        100.0 * worst.0,
        worst.1
    );
    assert_eq!(ok, 40, "{label}: {statuses:?}");
    assert!(drift < max_drift, "{label}: drift {drift} %");
    assert!(
        worst.0 < max_step.0 && worst.1 < max_step.1,
        "{label}: {worst:?}"
    );
}

#[test]
fn closing_in_on_a_wall_to_two_baselines_is_measured_in_every_frame() {
    // Measured: 40/40 ok both; drift 0.014 % (square on) and 0.040 % (50°), the issue's
    // target 0.3 %; the worst step 0.08 % / 0.0064° and 0.11 % / 0.0045°.
    for slant in [0.0, 50.0] {
        let seq = scenarios::paper_approach(41, slant);
        let label = format!("wall turned {slant}°");
        measured_in_every_frame(&label, &seq, &seq.rig, 0.1, (0.005, 0.02));
    }
}

#[test]
fn closing_in_with_the_toe_in_told_a_tenth_of_a_degree_wrong_stays_within_the_target() {
    let seq = scenarios::paper_approach(41, 50.0);
    // The right camera told turned 0.1° further in about its own vertical axis.
    let mut rig = seq.rig;
    let q =
        nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::y() * 0.1f64.to_radians());
    rig.t_right_left = nalgebra::Isometry3::from_parts(
        (q * rig.t_right_left.translation.vector).into(),
        q * rig.t_right_left.rotation,
    );
    // Measured: 40/40 ok, drift 0.083 % (frame to frame 0.160 %; the true rig 0.040 %), the
    // first step 0.62 % short, before the self-calibration's first correction; bound: the
    // issue's target.
    let label = "wall turned 50°, toe-in told +0.1°";
    measured_in_every_frame(label, &seq, &rig, 0.3, (0.02, 0.02));
}

#[test]
fn the_brick_box_below_fifty_centimetres_is_reported_not_measured() {
    let seq = scenarios::paper_rover(41);
    let (ok, drift, worst, statuses) = run(&seq);
    eprintln!(
        "brick box, 160 -> 40 cm: {ok}/40 ok, drift {drift:.4} %, worst ok step {:.3} % / {:.4}°; {statuses:?}",
        100.0 * worst.0,
        worst.1
    );
    // Measured: frames 1-37 ok (to 49 cm; 37 with the multi-scale features followed, which
    // before them was few_matches), 38-40 lost; the worst ok step 0.23 % / 0.025° (frame 35,
    // 55 cm). A wrong `ok` is a step more than 10 % or 0.2° off.
    assert!(ok >= 36, "{statuses:?}");
    assert!(worst.0 < 0.1 && worst.1 < 0.2, "{worst:?}");
}
