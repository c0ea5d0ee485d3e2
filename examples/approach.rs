//! The near field: the paper's rig closing in, 3 cm a frame, to `--frames` frames (41: 40 cm,
//! two baselines), on the brick box 160 cm ahead (`scenarios::paper_rover`, the default) or,
//! with `--slant DEG`, on a gravel-faced wall turned DEG from square on
//! (`scenarios::paper_approach`). One line per frame: the distance ahead, the status (and
//! why not `ok`), the stereo features, matches and inliers, the step's length error and
//! rotation error against the truth, and the drift so far (the position error over the path
//! so far), with the defaults (the window on) and frame to frame. Frames not `ok` are placed
//! at constant velocity, as in a run. `--toe DEG` tells the estimators the right camera turned
//! DEG further about its vertical axis than it is (the images keep the true rig).
//!
//! `cargo run --release --example approach [-- --frames N] [--slant DEG] [--toe DEG]
//! [--threads N]`

mod common;

use stereovo::geometry::pose::rotation_angle_deg;
use stereovo::synth::scenarios;
use stereovo::{Params, Result, StereoOdometry};

/// The front box's face (the wall's centre line), cm ahead of the rover's start.
const BOX_CM: f64 = 160.0;
/// The rover's step (cm a frame).
const STEP_CM: f64 = 3.0;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let frames: usize = common::parsed(&args, "--frames").unwrap_or(41).max(2);
    let threads: usize = common::parsed(&args, "--threads").unwrap_or(1);
    let seq = match common::parsed::<f64>(&args, "--slant") {
        Some(deg) => scenarios::paper_approach(frames, deg),
        None => scenarios::paper_rover(frames),
    };
    let mut rig = seq.rig;
    if let Some(deg) = common::parsed::<f64>(&args, "--toe") {
        // A turn of the right camera about its own y axis: applied after T_right_left.
        let q =
            nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::y() * deg.to_radians());
        rig.t_right_left = nalgebra::Isometry3::from_parts(
            (q * rig.t_right_left.translation.vector).into(),
            q * rig.t_right_left.rotation,
        );
    }
    let mut on = Params::default();
    on.threads = threads;
    let mut off = on;
    off.window.size = 0;
    let mut vos = [
        StereoOdometry::new(&rig, &on)?,
        StereoOdometry::new(&rig, &off)?,
    ];
    println!("| frame | box ahead | window: status, features / matches / inliers, step length, step rotation, drift so far | frame to frame: the same |");
    println!("| --- | --- | --- | --- |");
    let mut rows = vec![String::new(); frames];
    for (k, vo) in vos.iter_mut().enumerate() {
        // Each frame's status and counts as it comes; the steps from the final trajectory
        // (the window refines the poses it holds).
        let mut seen = vec![None; frames];
        for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
            if let Some(e) = vo.process(&l.view()?, &r.view()?)? {
                let status = if e.ok() {
                    "ok".to_string()
                } else {
                    format!("{:?} ({})", e.status, e.reason)
                };
                seen[i] = Some((status, e.num_features, e.num_matches, e.num_inliers));
            }
        }
        let t = vo.trajectory();
        let mut path = 0.0;
        for i in 1..frames {
            let Some((status, feats, matches, inliers)) = &seen[i] else {
                continue;
            };
            let g = seq.poses[i - 1].0.inverse() * seq.poses[i].0;
            path += g.translation.vector.norm();
            let s = t[i - 1].0.inverse() * t[i].0;
            let dl = 100.0 * (s.translation.vector.norm() / g.translation.vector.norm() - 1.0);
            let dr = rotation_angle_deg(
                &(s.rotation.to_rotation_matrix().into_inner()
                    * g.rotation.to_rotation_matrix().into_inner().transpose()),
            );
            let drift = 100.0
                * (t[i].0.translation.vector - seq.poses[i].0.translation.vector).norm()
                / path;
            if k == 1 {
                rows[i] += " | ";
            }
            rows[i] += &format!(
                "{status}, {feats} / {matches} / {inliers}, {dl:+.2} %, {dr:.4}°, {drift:.3} %"
            );
        }
    }
    for (i, row) in rows.iter().enumerate().skip(1) {
        println!("| {i} | {:.0} cm | {row} |", BOX_CM - STEP_CM * i as f64);
    }
    Ok(())
}
