//! Shared test fixture: a synthetic drive through the paper's scene.

use nalgebra::{Isometry3, Matrix3, Vector3};
use stereovo::geometry::pose::{iso_from_rt, rot_x, rot_y};
use stereovo::synth::{paper_scene, render_sequence, RenderParams, SyntheticSequence};
use stereovo::StereoRig;

/// A rectified 640x480 rig (f = 600 px, 20 cm baseline, units cm, pitched 10° down) driving
/// `n` frames: frame i at yaw i·`yaw_deg` and position (0, 0, -20) + i·`step`; rendered with
/// 2x supersampling and sensor noise sigma 0.5 seeded by `seed`.
pub fn synthetic_drive(
    n: usize,
    yaw_deg: f64,
    step: Vector3<f64>,
    seed: u64,
) -> (StereoRig, SyntheticSequence) {
    let k = Matrix3::new(600.0, 0.0, 319.5, 0.0, 600.0, 239.5, 0.0, 0.0, 1.0);
    let rig = StereoRig::rectified(&k, 20.0, 640, 480).unwrap();
    let mount = iso_from_rt(&rot_x(-10f64.to_radians()), &Vector3::zeros());
    let poses: Vec<Isometry3<f64>> = (0..n)
        .map(|i| {
            iso_from_rt(
                &rot_y((yaw_deg * i as f64).to_radians()),
                &(Vector3::new(0.0, 0.0, -20.0) + step * i as f64),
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
            noise_seed: seed,
        },
    );
    (rig, seq)
}
