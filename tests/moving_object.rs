//! Independently moving objects in view: a textured box driving ahead at the camera's speed
//! (a lead vehicle: no image motion) or crossing the view must not bias the motion while the
//! static scene keeps the majority of the matches; RANSAC rejects the box's matches. A box
//! that holds most of the matches is followed, and dropped once it leaves the view.

use nalgebra::{Isometry3, Matrix3, Vector3};
use stereovo::geometry::pose::{iso_from_rt, rot_x};
use stereovo::io::eval::{evaluate, Evaluation};
use stereovo::synth::{paper_scene, RenderParams};
use stereovo::{Params, Pose, PoseEstimate, StereoOdometry, StereoRig};

/// A box in the scene: its minimum corner and size (cm).
type BoxAt = Option<(Vector3<f64>, Vector3<f64>)>;

/// Drives `frames` frames 1.5 cm forward through the paper's scene (rectified 640x480 rig,
/// f = 600 px, 20 cm baseline, pitched 10° down), with the textured box `box_at(i)` in frame
/// i. Every frame must be `ok`; `each` sees each estimate with the left camera's pose in the
/// scene and the box. Returns the evaluation.
fn drive(
    frames: usize,
    box_at: impl Fn(usize) -> BoxAt,
    mut each: impl FnMut(&PoseEstimate, &Isometry3<f64>, BoxAt),
) -> Evaluation {
    let k = Matrix3::new(600.0, 0.0, 319.5, 0.0, 600.0, 239.5, 0.0, 0.0, 1.0);
    let rig = StereoRig::rectified(&k, 20.0, 640, 480).unwrap();
    let mount = iso_from_rt(&rot_x(-10f64.to_radians()), &Vector3::zeros());
    let mut vo = StereoOdometry::new(&rig, &Params::default()).unwrap();
    let mut poses = Vec::new();
    let mut first: Option<Isometry3<f64>> = None;
    for i in 0..frames {
        let mut scene = paper_scene();
        let object = box_at(i);
        if let Some((min, size)) = object {
            scene.add_box(min, size, 77, 2.0);
        }
        let rover = Vector3::new(0.0, 0.0, -20.0 + 1.5 * i as f64);
        let t_w_l = iso_from_rt(&Matrix3::identity(), &rover) * mount;
        let p = RenderParams {
            supersample: 2,
            noise_sigma: 0.5,
            noise_seed: 9 + i as u64 * 1000,
        };
        let (l, r) = scene.render_stereo(&rig, &t_w_l, &p);
        let f = *first.get_or_insert(t_w_l);
        poses.push(Pose(f.inverse() * t_w_l));
        if let Some(e) = vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap() {
            assert!(e.ok(), "frame {i}: {e:?}");
            each(&e, &t_w_l, object);
        }
    }
    evaluate(&poses, vo.trajectory()).unwrap()
}

/// 8 frames, optionally with a 30 x 24 x 10 cm box 65 cm ahead that moves by `object` per
/// frame. Returns the evaluation and (matches, inliers, inliers on the box) per frame.
fn drive_with_box(object: Option<Vector3<f64>>) -> (Evaluation, Vec<(usize, usize, usize)>) {
    let size = Vector3::new(30.0, 24.0, 10.0);
    let box_at =
        |i: usize| object.map(|step| (Vector3::new(-15.0, -9.0, 45.0) + step * i as f64, size));
    let mut counts = Vec::new();
    let ev = drive(8, box_at, |e, t_w_l, object| {
        // Inlier points (current left camera) that lie on the box, 1 cm margin.
        let on_box = object.map_or(0, |(min, size)| {
            e.points
                .iter()
                .filter(|p| {
                    let w = t_w_l.transform_point(&nalgebra::Point3::new(p[0], p[1], p[2]));
                    (0..3).all(|a| w[a] > min[a] - 1.0 && w[a] < min[a] + size[a] + 1.0)
                })
                .count()
        });
        counts.push((e.num_matches, e.num_inliers, on_box));
    });
    (ev, counts)
}

#[test]
fn moving_objects_do_not_bias_the_motion() {
    let runs = [
        ("static scene", drive_with_box(None)),
        (
            "lead box",
            drive_with_box(Some(Vector3::new(0.0, 0.0, 1.5))),
        ),
        (
            "crossing box",
            drive_with_box(Some(Vector3::new(2.0, 0.0, 0.0))),
        ),
    ];
    for (name, (ev, counts)) in &runs {
        println!(
            "{name}: drift {:.4} %, final rot {:.4} deg, (matches, inliers, on box) {counts:?}",
            ev.final_drift_percent, ev.final_rotation_error_deg
        );
    }
    // Measured with the defaults (the sliding window on): drift 0.223 % (static), 0.140 %
    // (lead), 0.154 % (crossing); final rotation 0.008, 0.002, 0.006 deg (frame to frame:
    // 0.225, 0.122, 0.221 %; 0.011, 0.009, 0.006 deg). The window's landmarks are screened by
    // the reprojection gate and the Huber cost, not by the front end's consensus: with the
    // fixed 2 px gate alone (`window.gate_spread = 0`) the crossing box's silhouette, followed
    // 1-2 px off, got in and its final rotation error was 0.035 deg. 43 % / 40 % of the first
    // pair's matches rejected; inliers on the box: none for the lead box, at most 2 of ~240 a
    // frame for the crossing one (on its silhouette, where patches mix box and background).
    // A larger box (34 x 27 cm, 62 % of the matches) wins the consensus and the estimate
    // follows it, as any majority vote must.
    for (name, (ev, counts)) in &runs {
        assert!(ev.final_drift_percent < 0.5, "{name}: {ev:?}");
        assert!(ev.final_rotation_error_deg < 0.02, "{name}: {ev:?}");
        assert!(
            counts.iter().all(|c| 100 * c.2 <= 3 * c.1),
            "{name}: inliers on the box: {counts:?}"
        );
        if *name != "static scene" {
            let (m, k, _) = counts[0];
            assert!(
                m - k >= m / 4,
                "{name}: box matches not rejected: {counts:?}"
            );
        }
    }
}

#[test]
fn the_motion_recovers_once_a_dominant_moving_object_leaves() {
    // A 34 x 27 cm box holding most of the matches drives ahead at the camera's speed for five
    // frames, then leaves the view sideways (12 cm a frame). With the hand-tuned KITTI pixel
    // ranges the consensus followed the box while it dominated (steps 0.33, 0.33, 0, 0, 0 cm
    // for 1.5 cm; 9.0 cm on the swerve). With the ranges derived from this rig (41 px buckets,
    // 300 px of disparity) the static scene keeps the majority: measured steps 1.495-1.505 cm
    // on every frame, so every step is asserted within 1 % (no ok step may be off by 10 %).
    let box_at = |i: usize| {
        let swerve = 12.0 * i.saturating_sub(5) as f64;
        let min = Vector3::new(-17.0 + swerve, -10.5, 45.0 + 1.5 * i as f64);
        Some((min, Vector3::new(34.0, 27.0, 10.0)))
    };
    let mut steps = Vec::new();
    drive(14, box_at, |e, _, _| {
        steps.push(e.motion.translation().norm())
    });
    println!("estimated steps (cm, truth 1.5): {steps:?}");
    assert!(steps.iter().all(|s| (s - 1.5).abs() < 0.015), "{steps:?}");
}
