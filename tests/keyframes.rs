//! The keyframe rule: a vehicle standing still (fresh pixel noise every frame) must not
//! integrate per-frame noise into a drifting path.

use nalgebra::{Isometry3, Matrix3, Vector3};
use stereovo::geometry::pose::{iso_from_rt, rot_x, rotation_angle_deg};
use stereovo::synth::{paper_scene, RenderParams};
use stereovo::{Params, StereoOdometry, StereoRig};

#[test]
fn standing_still_does_not_drift() {
    let k = Matrix3::new(600.0, 0.0, 319.5, 0.0, 600.0, 239.5, 0.0, 0.0, 1.0);
    let rig = StereoRig::rectified(&k, 20.0, 640, 480).unwrap();
    let pose: Isometry3<f64> =
        iso_from_rt(&rot_x(-10f64.to_radians()), &Vector3::new(0.0, 0.0, -20.0));
    let scene = paper_scene();
    // Twelve frames of the same pose, each with its own sensor noise (sigma 2 grey levels).
    let frames: Vec<_> = (0..12)
        .map(|i| {
            scene.render_stereo(
                &rig,
                &pose,
                &RenderParams {
                    supersample: 1,
                    noise_sigma: 2.0,
                    noise_seed: 100 + i,
                },
            )
        })
        .collect();
    let run = |min_flow: f64, track: bool| {
        let mut p = Params::default();
        p.keyframe.min_flow_px = min_flow;
        p.temporal.track = track;
        let mut vo = StereoOdometry::new(&rig, &p).unwrap();
        let mut refs = Vec::new();
        for (l, r) in &frames {
            if let Some(e) = vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap() {
                assert!(e.ok(), "{e:?}");
                refs.push(e.reference_frame);
            }
        }
        let last = vo.trajectory().last().unwrap().0;
        (
            last.translation.vector.norm(),
            rotation_angle_deg(&last.rotation.to_rotation_matrix().into_inner()),
            refs,
        )
    };
    // Re-detected features (no tracking): every chained measurement adds its own noise.
    let (t_kf, r_kf, refs_kf) = run(1.0, false);
    let (t_all, r_all, refs_all) = run(0.0, false);
    println!("keyframes: {t_kf:.5} cm {r_kf:.5} deg, refs {refs_kf:?}; every frame: {t_all:.5} cm {r_all:.5} deg");
    assert!(
        refs_kf.iter().all(|&r| r == 0),
        "all frames measured against frame 0: {refs_kf:?}"
    );
    assert_eq!(refs_all, (0..11).collect::<Vec<_>>());
    // With the keyframe kept, the error is that of one measurement, not of eleven chained ones.
    assert!(
        t_kf <= t_all && r_kf <= r_all + 1e-9,
        "keyframes {t_kf} / {r_kf}, chained {t_all} / {r_all}"
    );
    // Measured: a few thousandths of a cm; bound 10x.
    assert!(t_kf < 0.05, "{t_kf}");
    // With tracking (the default) the chained noise partly telescopes, since consecutive
    // measurements share their observations, so the two modes end close; the keyframe still
    // holds. Measured 0.0020 cm / 0.0005 deg with the defaults (frame to frame 0.0032 cm /
    // 0.0022 deg); bounds about 3x.
    let (t_tr, r_tr, refs_tr) = run(1.0, true);
    println!("tracking with keyframes: {t_tr:.5} cm {r_tr:.5} deg");
    assert!(refs_tr.iter().all(|&r| r == 0), "{refs_tr:?}");
    assert!(t_tr < 0.01 && r_tr < 0.007, "{t_tr} cm {r_tr} deg");
}
