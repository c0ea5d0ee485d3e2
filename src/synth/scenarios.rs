//! Rendered drives with several rigs, so that every default is tried on more than one camera:
//! the paper's toed-in rover closing in on brick boxes over gravel, a KITTI-like car, a
//! handheld 5 cm depth camera in a room, and a 1 m-baseline 1920x1080 rig. Each returns a
//! [`SyntheticSequence`] (ground truth included) from the deterministic renderer; `frames`
//! sets the length. [`score`] runs the odometry over one and compares every step with the
//! truth.

use std::time::Instant;

use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3};

use super::render::SyntheticSequence;
use super::render::{paper_mounts, paper_rig, render_sequence_until, Pattern, RenderParams, Scene};
use crate::base::error::Result;
use crate::geometry::camera::StereoRig;
use crate::geometry::pose::{iso_from_rt, rot_x, rot_y, Motion, Pose};
use crate::io::eval::{evaluate, Evaluation};
use crate::params::Params;
use crate::pipeline::{CheckCounts, StereoOdometry};

/// A rectified rig from intrinsics (constants known to be valid).
fn rectified(f: f64, baseline: f64, width: usize, height: usize) -> StereoRig {
    let k = Matrix3::new(
        f,
        0.0,
        (width as f64 - 1.0) / 2.0,
        0.0,
        f,
        (height as f64 - 1.0) / 2.0,
        0.0,
        0.0,
        1.0,
    );
    match StereoRig::rectified(&k, baseline, width, height) {
        Ok(r) => r,
        Err(e) => unreachable!("constant rig is valid: {e}"),
    }
}

fn render(
    scene: &Scene,
    rig: &StereoRig,
    mount: &Isometry3<f64>,
    poses: &[Isometry3<f64>],
    noise: f64,
    stop: &dyn Fn() -> bool,
) -> SyntheticSequence {
    render_sequence_until(
        scene,
        rig,
        mount,
        poses,
        &RenderParams {
            supersample: 1,
            noise_sigma: noise,
            noise_seed: 3,
        },
        stop,
    )
}

/// A rendered scenario before rendering: the scene (in the rover's frame), the rig, the left
/// camera's mount on the rover and the rover's poses.
struct Setup {
    scene: Scene,
    rig: StereoRig,
    mount: Isometry3<f64>,
    poses: Vec<Isometry3<f64>>,
}

impl Setup {
    fn render(&self) -> SyntheticSequence {
        self.render_until(&|| false)
    }

    fn render_until(&self, stop: &dyn Fn() -> bool) -> SyntheticSequence {
        render(&self.scene, &self.rig, &self.mount, &self.poses, 1.0, stop)
    }
}

/// The scene of the rendered scenario `name` (`paper`, `car`, `handheld`, `wide`) and the pose
/// of the left camera in it at the first frame (`T_scene_left`): what a test needs to trace
/// the true depth behind a pixel (see [`Scene::distance`]). `None` for another name.
pub fn first_frame_truth(name: &str) -> Option<(Scene, Isometry3<f64>)> {
    let s = match name {
        "paper" => paper_rover_setup(1),
        "car" => car_setup(1),
        "handheld" => handheld_setup(1),
        "wide" => wide_baseline_setup(1),
        _ => return None,
    };
    let t = s.poses[0] * s.mount;
    Some((s.scene, t))
}

/// The paper's toed-in rig (1392x1040, f = 1828 px, 20 cm baseline, 24.7 cm above the ground;
/// cm) driving 3 cm per frame over gravel towards brick-textured boxes, with a slight
/// curve and bob: the front box starts 160 cm ahead and ends at 160 - 3 (frames - 1) cm
/// (37 frames: 52 cm, within 2.6 baselines).
pub fn paper_rover(frames: usize) -> SyntheticSequence {
    paper_rover_setup(frames).render()
}

/// [`paper_rover`], asking `stop` before each frame (see [`render_sequence_until`]).
pub fn paper_rover_until(frames: usize, stop: &dyn Fn() -> bool) -> SyntheticSequence {
    paper_rover_setup(frames).render_until(stop)
}

/// The paper's rig closing in on a wall: the rover of [`paper_rover`] (3 cm a frame, the same
/// curve and bob) over the same gravel towards a gravel-faced wall 160 cm ahead, turned
/// `slant_deg` about the vertical from facing the rover (0: square on), so that frame
/// `frames - 1` is 160 - 3 (frames - 1) cm from it along the path (41 frames: 40 cm, two
/// baselines). Unlike the bricks of [`paper_rover`]'s boxes, whose texture is magnified past
/// its detail below about 50 cm, gravel keeps detail at that range, as a real surface does.
pub fn paper_approach(frames: usize, slant_deg: f64) -> SyntheticSequence {
    paper_approach_setup(frames, slant_deg).render()
}

fn paper_approach_setup(frames: usize, slant_deg: f64) -> Setup {
    let mut s = rover_ground();
    let t = slant_deg.to_radians();
    s.add_plane_with(
        Vector3::new(0.0, 0.0, 160.0),
        Vector3::new(t.cos(), 0.0, t.sin()),
        Vector3::y(),
        21,
        1.5,
        Pattern::Gravel,
    );
    rover_setup(s, frames)
}

/// The paper rover's scene before its boxes: gravel 24.7 cm below the camera, a dark
/// background.
fn rover_ground() -> Scene {
    let mut s = Scene {
        background: 20,
        ..Default::default()
    };
    s.add_plane_with(
        Vector3::new(0.0, 24.7, 0.0),
        Vector3::x(),
        Vector3::z(),
        11,
        1.5,
        Pattern::Gravel,
    );
    s
}

fn paper_rover_setup(frames: usize) -> Setup {
    let mut s = rover_ground();
    s.add_box_with(
        Vector3::new(-25.0, -20.0, 160.0),
        Vector3::new(50.0, 44.7, 30.0),
        21,
        21.0,
        Pattern::Bricks,
    );
    s.add_box_with(
        Vector3::new(40.0, -10.0, 200.0),
        Vector3::new(40.0, 34.7, 30.0),
        31,
        21.0,
        Pattern::Bricks,
    );
    s.add_box_with(
        Vector3::new(-80.0, -30.0, 230.0),
        Vector3::new(40.0, 54.7, 30.0),
        41,
        6.0,
        Pattern::Blocks,
    );
    s.add_plane_with(
        Vector3::new(0.0, 0.0, 400.0),
        Vector3::x(),
        Vector3::y(),
        61,
        21.0,
        Pattern::Bricks,
    );
    rover_setup(s, frames)
}

/// The paper's rig on the rover in `scene`, driving 3 cm a frame with a slight curve and bob.
fn rover_setup(scene: Scene, frames: usize) -> Setup {
    let poses: Vec<Isometry3<f64>> = (0..frames)
        .map(|i| {
            let f = i as f64;
            iso_from_rt(
                &(rot_y((0.1 * f).to_radians()) * rot_x(0.002 * (0.8 * f).sin())),
                &Vector3::new(0.02 * f * f / 10.0, 0.1 * (0.9 * f).sin(), 3.0 * f),
            )
        })
        .collect();
    Setup {
        scene,
        rig: paper_rig(),
        mount: paper_mounts().0,
        poses,
    }
}

/// A KITTI-like car rig (1241x376, f = 718.9 px, 0.54 m baseline, 1.65 m above the road; m)
/// driving 1 m per frame through a street with brick walls 7 m to either side and parked
/// cars, turning 0.5° per frame.
pub fn car(frames: usize) -> SyntheticSequence {
    car_setup(frames).render()
}

/// [`car`], asking `stop` before each frame (see [`render_sequence_until`]).
pub fn car_until(frames: usize, stop: &dyn Fn() -> bool) -> SyntheticSequence {
    car_setup(frames).render_until(stop)
}

/// The KITTI-like rectified rig of [`car`] and [`super::drives::car_drive`].
pub(crate) fn kitti_like_rig() -> StereoRig {
    rectified(718.856, 0.537, 1241, 376)
}

fn car_setup(frames: usize) -> Setup {
    let rig = kitti_like_rig();
    let mut s = Scene {
        background: 40,
        ..Default::default()
    };
    s.add_plane(
        Vector3::new(0.0, 1.65, 0.0),
        Vector3::x(),
        Vector3::z(),
        5,
        0.6,
    );
    for (x, seed) in [(-7.0, 7), (7.0, 8)] {
        s.add_plane_with(
            Vector3::new(x, 0.0, 0.0),
            Vector3::z(),
            Vector3::y(),
            seed,
            0.5,
            Pattern::Bricks,
        );
    }
    for k in 0..8 {
        let z = 6.0 + 7.0 * k as f64;
        let x = if k % 2 == 0 { -4.5 } else { 2.8 };
        s.add_box(
            Vector3::new(x, 0.15, z),
            Vector3::new(1.7, 1.5, 4.2),
            100 + k,
            0.4,
        );
    }
    let poses: Vec<Isometry3<f64>> = (0..frames)
        .map(|i| {
            let yaw = (0.5 * i as f64).to_radians();
            iso_from_rt(
                &rot_y(yaw),
                &Vector3::new(-0.004 * (i * i) as f64, 0.0, i as f64),
            )
        })
        .collect();
    Setup {
        scene: s,
        rig,
        mount: Isometry3::identity(),
        poses,
    }
}

/// A handheld 5 cm-baseline depth camera (848x480, f = 425 px; m) in a room: a carpet 1.3 m
/// below, brick walls, a textured box whose front is 0.4 m away at the start; the hand moves
/// 1 cm per frame sideways and forward and shakes by about half a degree.
pub fn handheld(frames: usize) -> SyntheticSequence {
    handheld_setup(frames).render()
}

fn handheld_setup(frames: usize) -> Setup {
    let rig = rectified(425.0, 0.05, 848, 480);
    let mut s = Scene {
        background: 30,
        ..Default::default()
    };
    s.add_plane_with(
        Vector3::new(0.0, 1.3, 0.0),
        Vector3::x(),
        Vector3::z(),
        13,
        0.03,
        Pattern::Gravel,
    );
    s.add_plane_with(
        Vector3::new(0.0, 0.0, 3.0),
        Vector3::x(),
        Vector3::y(),
        14,
        0.25,
        Pattern::Bricks,
    );
    for (x, seed) in [(-2.0, 15), (2.0, 16)] {
        s.add_plane(
            Vector3::new(x, 0.0, 0.0),
            Vector3::z(),
            Vector3::y(),
            seed,
            0.3,
        );
    }
    s.add_box(
        Vector3::new(-0.15, -0.1, 0.4),
        Vector3::new(0.3, 0.3, 0.3),
        17,
        0.05,
    );
    s.add_box(
        Vector3::new(0.3, 0.1, 1.2),
        Vector3::new(0.5, 1.2, 0.5),
        18,
        0.12,
    );
    let poses: Vec<Isometry3<f64>> = (0..frames)
        .map(|i| {
            let f = i as f64;
            let shake = rot_y((0.5 * (1.3 * f).sin()).to_radians())
                * rot_x((0.4 * (0.9 * f + 1.0).sin()).to_radians());
            iso_from_rt(
                &shake,
                &Vector3::new(-0.007 * f, 0.002 * (0.7 * f).sin(), -0.1 - 0.007 * f),
            )
        })
        .collect();
    Setup {
        scene: s,
        rig,
        mount: Isometry3::identity(),
        poses,
    }
}

/// A 1 m-baseline rig (1920x1080, f = 1400 px; m) 2.5 m above the ground, driving 1.5 m per
/// frame with buildings 30-80 m ahead and boxes from 4 m (350 px of disparity) to 15 m.
pub fn wide_baseline(frames: usize) -> SyntheticSequence {
    wide_baseline_setup(frames).render()
}

fn wide_baseline_setup(frames: usize) -> Setup {
    let rig = rectified(1400.0, 1.0, 1920, 1080);
    let mut s = Scene {
        background: 60,
        ..Default::default()
    };
    s.add_plane(
        Vector3::new(0.0, 2.5, 0.0),
        Vector3::x(),
        Vector3::z(),
        21,
        0.8,
    );
    s.add_box_with(
        Vector3::new(-20.0, -15.0, 40.0),
        Vector3::new(18.0, 17.5, 10.0),
        22,
        2.0,
        Pattern::Bricks,
    );
    s.add_box_with(
        Vector3::new(5.0, -25.0, 70.0),
        Vector3::new(30.0, 27.5, 10.0),
        23,
        4.0,
        Pattern::Blocks,
    );
    s.add_box(
        Vector3::new(-3.5, 0.5, 4.0 + 1.5 * frames as f64),
        Vector3::new(2.0, 2.0, 2.0),
        24,
        0.3,
    );
    s.add_box(
        Vector3::new(2.0, 0.0, 12.0),
        Vector3::new(2.5, 2.5, 2.5),
        25,
        0.4,
    );
    s.add_box(
        Vector3::new(-6.0, -1.0, 25.0),
        Vector3::new(3.0, 3.5, 3.0),
        26,
        0.6,
    );
    let poses: Vec<Isometry3<f64>> = (0..frames)
        .map(|i| {
            let f = i as f64;
            iso_from_rt(
                &rot_y((0.3 * f).to_radians()),
                &Vector3::new(0.0, 0.0, 1.5 * f),
            )
        })
        .collect();
    Setup {
        scene: s,
        rig,
        mount: Isometry3::identity(),
        poses,
    }
}

/// What a run of [`StereoOdometry`] over a rendered sequence gives.
#[derive(Debug, Clone)]
#[non_exhaustive]
pub struct Score {
    /// Drift, RPE and ATE against the ground truth.
    pub evaluation: Evaluation,
    /// The worst step reported `ok`: (translation error / true step length, rotation error
    /// in degrees).
    pub worst_ok_step: (f64, f64),
    /// Steps reported `ok` that are off by more than 10 % of the step or 0.2°.
    pub wrong_ok_steps: usize,
    /// Frames not `ok`.
    pub not_ok: usize,
    /// How often each self-check fired.
    pub checks: CheckCounts,
    /// Median time of `StereoOdometry::process` (ms).
    pub median_ms: f64,
    /// The parameters in use (pixel ranges resolved for the rig).
    pub params: Params,
}

/// Runs `params` over `seq` and scores every step against the ground truth.
pub fn score(seq: &SyntheticSequence, params: &Params) -> Result<Score> {
    let mut vo = StereoOdometry::new(&seq.rig, params)?;
    let (mut worst, mut wrong, mut not_ok) = ((0.0f64, 0.0f64), 0, 0);
    let mut checks = CheckCounts::default();
    let mut ms = Vec::with_capacity(seq.left.len());
    for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
        let t0 = Instant::now();
        let est = vo.process(&l.view()?, &r.view()?)?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        let Some(e) = est else { continue };
        checks.add(&e.check);
        if !e.ok() {
            not_ok += 1;
            continue;
        }
        let g = Pose(seq.poses[i - 1].0.inverse() * seq.poses[i].0).to_motion();
        let (dt, dr) = step_error(&g, &e.motion);
        worst = (worst.0.max(dt), worst.1.max(dr));
        wrong += (dt > 0.1 || dr > 0.2) as usize;
    }
    ms.sort_by(f64::total_cmp);
    Ok(Score {
        evaluation: evaluate(&seq.poses, vo.trajectory())?,
        worst_ok_step: worst,
        wrong_ok_steps: wrong,
        not_ok,
        checks,
        median_ms: ms.get(ms.len() / 2).copied().unwrap_or(f64::NAN),
        params: *vo.params(),
    })
}

/// `(translation error / true step length, rotation error in degrees)` of motion `e` against
/// the true motion `g`.
fn step_error(g: &Motion, e: &Motion) -> (f64, f64) {
    let dt = (e.translation() - g.translation()).norm() / g.translation().norm().max(1e-12);
    let dr = crate::geometry::pose::rotation_angle_deg(&(e.rotation() * g.rotation().transpose()));
    (dt, dr)
}

/// The NEES of the covariance chained over windows of `w` frames (`io::odom::chained_windows`:
/// each window chained afresh from its first frame, as an `odom` started there would carry it)
/// against the pose of its last frame in its first, over `seq` with the sliding window off
/// (as [`covariance_nees`]).
pub fn chained_nees(seq: &SyntheticSequence, params: &Params, w: usize) -> Result<Vec<f64>> {
    let mut params = *params;
    params.window.size = 0;
    let mut vo = StereoOdometry::new(&seq.rig, &params)?;
    let mut steps: Vec<crate::io::odom::ChainStep> = Vec::new();
    for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
        steps.push(match vo.process(&l.view()?, &r.view()?)? {
            None => (i, None),
            Some(e) => (e.reference_frame, e.measured()),
        });
    }
    let traj = vo.trajectory();
    let mut out = Vec::new();
    for (start, end, c) in crate::io::odom::chained_windows(&steps, traj, w) {
        out.extend(nees(traj, &seq.poses, start, end, &c));
    }
    Ok(out)
}

/// xiᵀ C⁻¹ xi for the pose of frame `end` in frame `start`, xi = log(est⁻¹ T_true) to first
/// order (translation, rotation vector); `None` when C is singular.
fn nees(traj: &[Pose], truth: &[Pose], start: usize, end: usize, c: &Matrix6<f64>) -> Option<f64> {
    let est = traj[start].0.inverse() * traj[end].0;
    let d = est.inverse() * (truth[start].0.inverse() * truth[end].0);
    let (t, w) = (d.translation.vector, d.rotation.scaled_axis());
    let xi = nalgebra::Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z);
    c.try_inverse().map(|ci| (xi.transpose() * ci * xi)[0])
}

/// The normalised estimation error squared xiᵀ C⁻¹ xi of every `ok` frame's covariance C over
/// `seq`, with xi = log(pose⁻¹ T_true) to first order (translation, rotation vector) against
/// the frame's reference. A consistent covariance gives a mean of 6 (χ², 6 degrees of freedom).
/// The covariance is the front end's measurement's, so this runs with the sliding window off
/// (`window.size = 0`): the window would refine the reference frame's pose after it.
pub fn covariance_nees(seq: &SyntheticSequence, params: &Params) -> Result<Vec<f64>> {
    let mut params = *params;
    params.window.size = 0;
    let mut vo = StereoOdometry::new(&seq.rig, &params)?;
    let mut out = Vec::new();
    for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
        let Some(e) = vo.process(&l.view()?, &r.view()?)? else {
            continue;
        };
        let (true, Some(c)) = (e.ok(), e.covariance) else {
            continue;
        };
        // The covariance is the measurement's against the reference frame (`pose` is the
        // step from the previous frame, which differs while a keyframe is kept).
        out.extend(nees(vo.trajectory(), &seq.poses, e.reference_frame, i, &c));
    }
    Ok(out)
}
