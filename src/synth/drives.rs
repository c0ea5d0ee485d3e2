//! Long rendered drives, rendered one frame at a time so that a drive of thousands of frames
//! needs no more memory than one pair: a KITTI-like car over more than a kilometre (two 90°
//! turns and a gentler curve, climbs and descents, speed changes, boxes near the road,
//! facades behind them and large far structure, pixel noise, exposure changing from frame to
//! frame) and the paper's rover over gravel among brick boxes. Each frame sees only the
//! surfaces in range of the camera, so rendering costs the same at frame 10 as at frame 1,000.
//!
//! The ground is one plane: on the car's climbs the camera rises above the road rather than
//! the road rising with it; what the odometry sees is the same motion.

use nalgebra::{Isometry3, Vector3};

use super::render::{paper_mounts, paper_rig, Pattern, RenderParams, Scene, Shape, Surface};
use crate::base::image::GrayImage;
use crate::base::rng::SplitMix64;
use crate::geometry::camera::StereoRig;
use crate::geometry::pose::{iso_from_rt, rot_x, rot_y, Pose};

/// A drive rendered on demand: [`Drive::frame`] renders pair `i`.
#[derive(Debug, Clone)]
pub struct Drive {
    /// The rig the images are rendered through.
    pub rig: StereoRig,
    /// Pose of left camera i in left camera 0 (`T_0_i`), physical axes: the ground truth.
    pub poses: Vec<Pose>,
    scene: Scene,
    /// For each surface, the centre of the closed box it bounds (`None` for the ground): a
    /// face turned away from the camera is hidden by the box's other faces and not traced.
    solids: Vec<Option<Vector3<f64>>>,
    /// `T_scene_left` of each frame.
    cams: Vec<Isometry3<f64>>,
    /// Surfaces beyond this distance from the camera are not traced.
    range: f64,
    /// Exposure gain of each frame.
    gains: Vec<f64>,
    noise_sigma: f64,
}

impl Drive {
    /// Frames in the drive.
    pub fn len(&self) -> usize {
        self.cams.len()
    }

    /// Whether the drive has no frame.
    pub fn is_empty(&self) -> bool {
        self.cams.is_empty()
    }

    /// Length of the true path (the rig's units).
    pub fn path_length(&self) -> f64 {
        self.poses
            .windows(2)
            .map(|w| (w[1].0.translation.vector - w[0].0.translation.vector).norm())
            .sum()
    }

    /// Renders stereo pair `i` (left, right); `None` past the end.
    pub fn frame(&self, i: usize) -> Option<(GrayImage, GrayImage)> {
        let cam = self.cams.get(i)?;
        let scene = self.visible(cam);
        let (mut l, mut r) = scene.render_stereo(
            &self.rig,
            cam,
            &RenderParams {
                supersample: 1,
                noise_sigma: self.noise_sigma,
                noise_seed: 3u64.wrapping_add(i as u64 * 1000),
            },
        );
        let g = self.gains[i];
        for px in l.data.iter_mut().chain(r.data.iter_mut()) {
            *px = (*px as f64 * g).round().clamp(0.0, 255.0) as u8;
        }
        Some((l, r))
    }

    /// The surfaces within range of `cam` and not wholly outside its view (behind it, or
    /// beyond one side of the left camera's frustum, widened to cover the right camera).
    fn visible(&self, cam: &Isometry3<f64>) -> Scene {
        let inv = cam.inverse();
        let c = &self.rig.left;
        let b = self.rig.t_right_left.translation.vector.norm();
        // Half-widths of the frustum as slopes x/z, y/z, with a margin of the baseline.
        let sx = (c.width as f64 / c.fx).max(0.1);
        let sy = (c.height as f64 / c.fy).max(0.1);
        let eye = cam.translation.vector;
        let surfaces = self
            .scene
            .surfaces
            .iter()
            .zip(&self.solids)
            .filter(|(s, solid)| match s.shape {
                Shape::Plane { .. } => true,
                Shape::Quad { origin, u, v } => {
                    let mid = origin + (u + v) * 0.5;
                    if let Some(centre) = solid {
                        let n = u.cross(&v);
                        let out = if n.dot(&(mid - centre)) >= 0.0 { n } else { -n };
                        if out.dot(&(eye - mid)) <= 0.0 {
                            return false;
                        }
                    }
                    let corners = [origin, origin + u, origin + v, origin + u + v];
                    let c = inv.transform_point(&(origin + (u + v) * 0.5).into());
                    let reach = (u + v).norm() * 0.5;
                    let q = corners.map(|p| inv.transform_point(&p.into()).coords);
                    let outside = |f: &dyn Fn(&Vector3<f64>) -> bool| q.iter().all(f);
                    c.coords.norm() - reach < self.range
                        && !outside(&|p| p.z <= 0.0)
                        && !outside(&|p| p.x > sx * p.z + 2.0 * b)
                        && !outside(&|p| p.x < -sx * p.z - 2.0 * b)
                        && !outside(&|p| p.y > sy * p.z + b)
                        && !outside(&|p| p.y < -sy * p.z - b)
                }
            })
            .map(|(s, _)| *s)
            .collect();
        Scene {
            surfaces,
            background: self.scene.background,
        }
    }
}

/// A path sampled at each frame: position and heading (yaw about the scene's y axis).
fn integrate(speeds: &[f64], yaw_rate: impl Fn(f64) -> f64) -> Vec<(Vector3<f64>, f64, f64)> {
    // (position on the ground plane, yaw, arc length)
    let mut out = Vec::with_capacity(speeds.len());
    let (mut p, mut yaw, mut s) = (Vector3::zeros(), 0.0f64, 0.0);
    for &ds in speeds {
        out.push((p, yaw, s));
        // Midpoint rule over the step.
        let steps = 10;
        for _ in 0..steps {
            let h = ds / steps as f64;
            let mid = yaw + 0.5 * h * yaw_rate(s);
            p += rot_y(mid) * Vector3::z() * h;
            yaw += h * yaw_rate(s + 0.5 * h);
            s += h;
        }
    }
    out
}

/// Whether `c` (ground-plane x, z) is at least `clear` from every path point.
fn clear_of(path: &[(Vector3<f64>, f64, f64)], c: &Vector3<f64>, clear: f64) -> bool {
    path.iter()
        .all(|(p, _, _)| ((p.x - c.x).powi(2) + (p.z - c.z).powi(2)).sqrt() >= clear)
}

/// Adds a box of `size` (along the road, across, height) standing on the ground at `y_ground`,
/// centred at ground position `c`, turned by `yaw`.
#[allow(clippy::too_many_arguments)]
fn add_turned_box(
    s: &mut Scene,
    c: &Vector3<f64>,
    yaw: f64,
    size: (f64, f64, f64),
    y_ground: f64,
    seed: u64,
    scale: f64,
    pattern: Pattern,
) {
    let r = rot_y(yaw);
    let (along, across) = (r * Vector3::z() * size.0, r * Vector3::x() * size.1);
    let up = Vector3::new(0.0, -size.2, 0.0);
    let base = Vector3::new(c.x, y_ground, c.z) - along * 0.5 - across * 0.5;
    let faces = [
        (base, across, up, 1.0),
        (base + along, across, up, 0.8),
        (base, along, up, 0.85),
        (base + across, along, up, 0.9),
        (base + up, across, along, 1.1),
    ];
    for (k, (o, u, v, gain)) in faces.into_iter().enumerate() {
        s.surfaces.push(Surface {
            shape: Shape::Quad { origin: o, u, v },
            seed: seed.wrapping_add(k as u64 * 7919),
            scale,
            gain,
            pattern,
        });
    }
}

/// The centre of the box each surface belongs to, from the way [`add_turned_box`] adds them:
/// five quads in a row whose seeds step by 7919. Any other surface is not a closed box's.
fn solids_of(scene: &Scene) -> Vec<Option<Vector3<f64>>> {
    let sf = &scene.surfaces;
    let mut out = Vec::with_capacity(sf.len());
    let mut k = 0;
    while k < sf.len() {
        let is_box = k + 5 <= sf.len()
            && (0..5).all(|i| {
                matches!(sf[k + i].shape, Shape::Quad { .. })
                    && sf[k + i].seed == sf[k].seed.wrapping_add(i as u64 * 7919)
            });
        if !is_box {
            out.push(None);
            k += 1;
            continue;
        }
        // Faces 0 (front: origin = base, u = across, v = up) and 1 (back: base + along) span
        // the box: its centre is halfway between their centres.
        let centre = |i: usize| match sf[k + i].shape {
            Shape::Quad { origin, u, v } => origin + (u + v) * 0.5,
            Shape::Plane { origin, .. } => origin,
        };
        let c = (centre(0) + centre(1)) * 0.5;
        out.extend(std::iter::repeat_n(Some(c), 5));
        k += 5;
    }
    out
}

/// The KITTI-like car rig (1241x376, f = 718.9 px, 0.54 m baseline; m) over `frames` frames
/// at 0.7-1.4 m a frame (1.05 m on average: 1,000 frames drive about 1.05 km): 200 m
/// straight, a 90° left turn, a straight, a 90° right turn, a 30° curve; the camera climbs
/// and descends 0.8 m over 400 m with its pitch following the grade, 1.65 m above the road on
/// the level. Boxes stand 5-10 m either side of the road every 9 m, facades 15-22 m away every
/// 25 m, and blocks of 20-40 m 60-120 m away (laid out along the first 1.4 km: a drive of
/// up to about 1,200 frames has structure all the way); pixel noise σ = 1, exposure ±6 %.
pub fn car_drive(frames: usize) -> Drive {
    let speeds: Vec<f64> = (0..frames)
        .map(|i| 1.05 + 0.35 * (std::f64::consts::TAU * i as f64 / 310.0).sin())
        .collect();
    let turn = |s: f64, start: f64, len: f64, angle: f64| {
        if (start..start + len).contains(&s) {
            angle.to_radians() / len
        } else {
            0.0
        }
    };
    let yaw_rate = move |s: f64| {
        turn(s, 200.0, 60.0, -90.0) + turn(s, 480.0, 60.0, 90.0) + turn(s, 760.0, 100.0, 30.0)
    };
    let path = integrate(&speeds, yaw_rate);
    let grade = |s: f64| 0.8 * (std::f64::consts::TAU * s / 400.0).sin();
    let dgrade =
        |s: f64| 0.8 * std::f64::consts::TAU / 400.0 * (std::f64::consts::TAU * s / 400.0).cos();
    let h = 1.65;
    let mut scene = Scene {
        background: 60,
        ..Default::default()
    };
    scene.add_plane_with(
        Vector3::new(0.0, h, 0.0),
        Vector3::x(),
        Vector3::z(),
        5,
        0.6,
        Pattern::Gravel,
    );
    // The scene is laid out along the first 1,400 m of the road whatever the number of
    // frames, so that a short drive is the start of the long one.
    let total = (path.last().map_or(0.0, |p| p.2) + 150.0).max(1400.0);
    let mut rng = SplitMix64::new(2026);
    // Structure placed along the path extended 150 m past its end, so the last frames see
    // some; each piece kept clear of every point of the path.
    let ext = integrate(&vec![1.0; total as usize + 1], yaw_rate);
    let along = |s: f64| ext[(s as usize).min(ext.len() - 1)];
    let mut s = 4.0;
    let mut seed = 100;
    while s < total {
        for side in [-1.0, 1.0] {
            let (p, yaw, _) = along(s + rng.uniform() * 4.0);
            let off = side * (5.0 + 5.0 * rng.uniform());
            let c = p + rot_y(yaw) * Vector3::x() * off;
            let size = (
                2.0 + 4.0 * rng.uniform(),
                1.5 + 1.5 * rng.uniform(),
                1.2 + 2.8 * rng.uniform(),
            );
            if clear_of(&ext, &c, 4.0) {
                let pattern = if seed % 4 == 0 {
                    Pattern::Bricks
                } else {
                    Pattern::Blocks
                };
                add_turned_box(&mut scene, &c, yaw, size, h, seed, 0.4, pattern);
            }
            seed += 1;
        }
        s += 9.0;
    }
    let mut rng = SplitMix64::new(2027);
    let mut s = 10.0;
    while s < total {
        for side in [-1.0, 1.0] {
            let (p, yaw, _) = along(s);
            let c = p + rot_y(yaw) * Vector3::x() * side * (15.0 + 7.0 * rng.uniform());
            if clear_of(&ext, &c, 12.0) {
                let size = (18.0, 1.0, 6.0 + 6.0 * rng.uniform());
                add_turned_box(&mut scene, &c, yaw, size, h, seed, 1.2, Pattern::Bricks);
            }
            seed += 1;
        }
        s += 25.0;
    }
    let mut rng = SplitMix64::new(2028);
    let mut s = 0.0;
    while s < total + 100.0 {
        for side in [-1.0, 1.0] {
            let (p, yaw, _) = along(s.min(total));
            let c = p + rot_y(yaw) * Vector3::new(side * (60.0 + 60.0 * rng.uniform()), 0.0, 40.0);
            if clear_of(&ext, &c, 40.0) {
                let w = 20.0 + 20.0 * rng.uniform();
                add_turned_box(
                    &mut scene,
                    &c,
                    yaw,
                    (w, w, 15.0 + 25.0 * rng.uniform()),
                    h,
                    seed,
                    4.0,
                    Pattern::Blocks,
                );
            }
            seed += 1;
        }
        s += 40.0;
    }
    let cams: Vec<Isometry3<f64>> = path
        .iter()
        .map(|(p, yaw, s)| {
            let pitch = dgrade(*s).atan();
            iso_from_rt(
                &(rot_y(*yaw) * rot_x(pitch)),
                &Vector3::new(p.x, -grade(*s), p.z),
            )
        })
        .collect();
    let rig = super::scenarios::kitti_like_rig();
    let gains = (0..frames)
        .map(|i| 1.0 + 0.04 * (i as f64 / 7.0).sin() + 0.02 * (i as f64 * 1.7).sin())
        .collect();
    finish(rig, scene, cams, 150.0, gains)
}

/// The paper's toed-in rig (cm) on a rover over gravel, `frames` frames of 2-4 cm: it wanders
/// (heading ±20° over 150 frames) and turns 90° right around frame 150, among brick and block
/// boxes 30-60 cm in size, 130-330 cm either side of its path every 60 cm and at least 120 cm
/// from any point of it, inside 4 m-high walls 12 m beyond the path's extent.
pub fn rover_drive(frames: usize) -> Drive {
    let speeds: Vec<f64> = (0..frames)
        .map(|i| 3.0 + 1.0 * (std::f64::consts::TAU * i as f64 / 90.0).sin())
        .collect();
    let yaw_rate = |s: f64| {
        let wander = 20f64.to_radians() * std::f64::consts::TAU / 450.0
            * (std::f64::consts::TAU * s / 450.0).cos();
        let turn = if (420.0..540.0).contains(&s) {
            90f64.to_radians() / 120.0
        } else {
            0.0
        };
        wander + turn
    };
    let path = integrate(&speeds, yaw_rate);
    // Laid out along the first 15 m whatever the number of frames (see `car_drive`).
    let total = (path.last().map_or(0.0, |p| p.2) + 300.0).max(1500.0);
    let ext = integrate(&vec![2.0; (total / 2.0) as usize + 1], yaw_rate);
    let h = 24.7;
    let mut scene = Scene {
        background: 20,
        ..Default::default()
    };
    scene.add_plane_with(
        Vector3::new(0.0, h, 0.0),
        Vector3::x(),
        Vector3::z(),
        11,
        1.5,
        Pattern::Gravel,
    );
    let mut rng = SplitMix64::new(7);
    let mut seed = 300;
    for (p, yaw, _) in ext.iter().step_by(30) {
        for side in [-1.0, 1.0] {
            let off = side * (130.0 + 200.0 * rng.uniform());
            let c = p + rot_y(*yaw) * Vector3::new(off, 0.0, 40.0 * rng.uniform());
            if clear_of(&ext, &c, 120.0) {
                let size = (
                    30.0 + 30.0 * rng.uniform(),
                    30.0 + 30.0 * rng.uniform(),
                    25.0 + 35.0 * rng.uniform(),
                );
                let pattern = if seed % 4 == 0 {
                    Pattern::Bricks
                } else {
                    Pattern::Blocks
                };
                add_turned_box(
                    &mut scene,
                    &c,
                    yaw + rng.uniform(),
                    size,
                    h,
                    seed,
                    6.0,
                    pattern,
                );
            }
            seed += 1;
        }
    }
    // Walls of block texture 12 m out around the whole drive, so that no view is of bare
    // gravel alone (the paper's rig looks 10° down: their lower part is what it sees).
    let (lo, hi) = ext.iter().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), (p, _, _)| (lo.inf(p), hi.sup(p)),
    );
    let (x0, x1, z0, z1) = (lo.x - 1200.0, hi.x + 1200.0, lo.z - 1200.0, hi.z + 1200.0);
    let wall = Vector3::new(0.0, -400.0, 0.0);
    for (k, (o, u)) in [
        (Vector3::new(x0, h, z0), Vector3::new(x1 - x0, 0.0, 0.0)),
        (Vector3::new(x0, h, z1), Vector3::new(x1 - x0, 0.0, 0.0)),
        (Vector3::new(x0, h, z0), Vector3::new(0.0, 0.0, z1 - z0)),
        (Vector3::new(x1, h, z0), Vector3::new(0.0, 0.0, z1 - z0)),
    ]
    .into_iter()
    .enumerate()
    {
        scene.surfaces.push(Surface {
            shape: Shape::Quad {
                origin: o,
                u,
                v: wall,
            },
            seed: 900 + k as u64,
            scale: 25.0,
            gain: 1.0,
            pattern: Pattern::Blocks,
        });
    }
    let (mount, _) = paper_mounts();
    let cams = path
        .iter()
        .map(|(p, yaw, _)| iso_from_rt(&rot_y(*yaw), p) * mount)
        .collect();
    let gains = (0..frames)
        .map(|i| 1.0 + 0.04 * (i as f64 / 5.0).sin())
        .collect();
    finish(paper_rig(), scene, cams, 4000.0, gains)
}

fn finish(
    rig: StereoRig,
    scene: Scene,
    cams: Vec<Isometry3<f64>>,
    range: f64,
    gains: Vec<f64>,
) -> Drive {
    let poses = match cams.first() {
        Some(f) => {
            let inv = f.inverse();
            cams.iter().map(|c| Pose(inv * c)).collect()
        }
        None => Vec::new(),
    };
    Drive {
        rig,
        poses,
        solids: solids_of(&scene),
        scene,
        cams,
        range,
        gains,
        noise_sigma: 1.0,
    }
}
