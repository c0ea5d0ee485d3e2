//! Deterministic synthetic stereo renderer: ray-casts textured planes and boxes through any
//! `StereoRig` (lens distortion included) along a list of poses. Textures are procedural:
//! soft-edged random blocks at several scales (X- and L-junction corners at many sizes) over
//! smooth value noise, all from integer hashes, so every run renders the same bytes. Each pixel
//! averages an n x n grid of rays (anti-aliasing); optional Gaussian-like pixel noise is hashed
//! from (frame seed, pixel). It feeds the tests, benches and `stereovo demo`.

use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;

use crate::base::image::GrayImage;
use crate::geometry::camera::{Camera, StereoRig};
use crate::geometry::pose::{iso_from_rt, rot_x, rot_y, Pose};

/// Geometry of a textured surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Infinite plane through `origin` spanned by the orthogonal unit axes `u`, `v`.
    Plane {
        /// A point of the surface (the quad's corner).
        origin: Vector3<f64>,
        /// First axis (unit for a plane, the edge for a quad).
        u: Vector3<f64>,
        /// Second axis, orthogonal to `u`.
        v: Vector3<f64>,
    },
    /// Rectangle with corner `origin` and orthogonal edge vectors `u`, `v`.
    Quad {
        /// A point of the surface (the quad's corner).
        origin: Vector3<f64>,
        /// First axis (unit for a plane, the edge for a quad).
        u: Vector3<f64>,
        /// Second axis, orthogonal to `u`.
        v: Vector3<f64>,
    },
}

/// What a surface's texture looks like.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Pattern {
    /// Soft-edged random blocks at several scales over smooth noise (`scale` per coarse
    /// block): corners of every size, nothing repeats.
    #[default]
    Blocks,
    /// A brick wall: bricks of `scale` x `scale`/3 in half-offset courses, light mortar
    /// joints, each brick a little different: strongly periodic along both axes.
    Bricks,
    /// Gravel: stones of about `scale` across, scattered one per cell, over dark sand:
    /// fine, statistically repetitive texture.
    Gravel,
}

/// A textured surface: shape, texture seed and texture scale (world units per coarse block).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// Where the surface is.
    pub shape: Shape,
    /// Seed of its texture.
    pub seed: u64,
    /// Texture scale (world units per coarse block).
    pub scale: f64,
    /// Brightness gain (1 = neutral), so faces of a box differ like lit faces do.
    pub gain: f64,
    /// What the texture looks like.
    pub pattern: Pattern,
}

/// A scene of textured surfaces.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// The surfaces; the nearest hit along a ray is seen.
    pub surfaces: Vec<Surface>,
    /// Grey level of rays that hit nothing.
    pub background: u8,
}

/// Rendering options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderParams {
    /// Rays per pixel along each axis.
    pub supersample: usize,
    /// Standard deviation of the pixel noise in grey levels (0 = none).
    pub noise_sigma: f64,
    /// Seed of the pixel noise.
    pub noise_seed: u64,
}

impl Default for RenderParams {
    fn default() -> Self {
        Self {
            supersample: 2,
            noise_sigma: 0.0,
            noise_seed: 1,
        }
    }
}

#[inline]
fn hash3(a: i64, b: i64, seed: u64) -> f64 {
    let mut h = seed ^ 0x9E3779B97F4A7C15;
    for v in [a as u64, b as u64] {
        h ^= v.wrapping_mul(0xBF58476D1CE4E5B9);
        h = (h ^ (h >> 31)).wrapping_mul(0x94D049BB133111EB);
        h ^= h >> 29;
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}

#[inline]
fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Value noise on a lattice of `cell` units with an interpolation profile `fade`.
#[inline]
fn lattice(s: f64, t: f64, cell: f64, seed: u64, fade: impl Fn(f64) -> f64) -> f64 {
    let (x, y) = (s / cell, t / cell);
    let (ix, iy) = (x.floor(), y.floor());
    let (fx, fy) = (fade(x - ix), fade(y - iy));
    let (ix, iy) = (ix as i64, iy as i64);
    let a = hash3(ix, iy, seed);
    let b = hash3(ix + 1, iy, seed);
    let c = hash3(ix, iy + 1, seed);
    let d = hash3(ix + 1, iy + 1, seed);
    let top = a + (b - a) * fx;
    let bot = c + (d - c) * fx;
    top + (bot - top) * fy
}

/// Texture value in [0, 1] at surface coordinates (s, t).
fn texture(s: f64, t: f64, scale: f64, seed: u64) -> f64 {
    // Soft blocks: the lattice value is held over most of the cell and blends near its edges.
    let block = |f: f64| smoothstep(0.4, 0.6, f);
    let smooth = |f: f64| f * f * f * (f * (f * 6.0 - 15.0) + 10.0);
    0.45 * lattice(s, t, scale, seed, block)
        + 0.25
            * lattice(
                s + 0.37 * scale,
                t + 0.11 * scale,
                0.45 * scale,
                seed ^ 0xA5,
                block,
            )
        + 0.2 * lattice(s, t, 0.3 * scale, seed ^ 0x5A, smooth)
        + 0.1 * lattice(s, t, 0.15 * scale, seed ^ 0x33, smooth)
}

/// Brick wall texture in [0, 1]: courses of height `scale`/3, bricks `scale` long, offset by
/// half a brick every other course; joints 1/12 of a course wide.
fn bricks(s: f64, t: f64, scale: f64, seed: u64) -> f64 {
    let (bw, bh) = (scale, scale / 3.0);
    let row = (t / bh).floor();
    let shift = if (row as i64).rem_euclid(2) == 1 {
        0.5 * bw
    } else {
        0.0
    };
    let col = ((s + shift) / bw).floor();
    let (fs, ft) = ((s + shift) / bw - col, t / bh - row);
    let joint = bh / 12.0;
    let (ds, dt) = ((fs.min(1.0 - fs)) * bw, (ft.min(1.0 - ft)) * bh);
    let smooth = |f: f64| f * f * f * (f * (f * 6.0 - 15.0) + 10.0);
    let grain = 0.08 * lattice(s, t, 0.05 * scale, seed ^ 0x77, smooth);
    // A soft edge on the joints, as a rendered (not aliased) line.
    let mortar = 1.0 - smoothstep(0.5 * joint, joint, ds.min(dt));
    let brick = 0.3 + 0.25 * hash3(col as i64, row as i64, seed) + grain;
    brick + (0.8 - brick) * mortar
}

/// Gravel texture in [0, 1]: in every `scale`-sized cell one stone (a soft disc of hashed
/// position, radius and brightness) over dark, fine-grained sand.
fn gravel(s: f64, t: f64, scale: f64, seed: u64) -> f64 {
    let smooth = |f: f64| f * f * f * (f * (f * 6.0 - 15.0) + 10.0);
    let mut v = 0.15 + 0.1 * lattice(s, t, 0.2 * scale, seed ^ 0x19, smooth);
    let (cs, ct) = ((s / scale).floor() as i64, (t / scale).floor() as i64);
    for dj in -1..=1 {
        for di in -1..=1 {
            let (i, j) = (cs + di, ct + dj);
            let px = (i as f64 + hash3(i, j, seed)) * scale;
            let py = (j as f64 + hash3(i, j, seed ^ 0x3C)) * scale;
            let rad = scale * (0.35 + 0.25 * hash3(i, j, seed ^ 0x5D));
            let d = ((s - px).powi(2) + (t - py).powi(2)).sqrt();
            let cover = 1.0 - smoothstep(0.8 * rad, rad, d);
            if cover > 0.0 {
                // Stones are lit from above: brighter towards one side.
                let shade = 0.1 * (py - t) / rad;
                let stone = 0.45 + 0.4 * hash3(i, j, seed ^ 0x7E) + shade;
                v += (stone - v) * cover;
            }
        }
    }
    v.clamp(0.0, 1.0)
}

impl Scene {
    /// Adds an infinite plane through `origin` spanned by `u`, `v`, with the default
    /// [`Pattern::Blocks`] texture.
    pub fn add_plane(
        &mut self,
        origin: Vector3<f64>,
        u: Vector3<f64>,
        v: Vector3<f64>,
        seed: u64,
        scale: f64,
    ) {
        self.add_plane_with(origin, u, v, seed, scale, Pattern::Blocks);
    }

    /// As [`Scene::add_plane`] with the given texture pattern.
    #[allow(clippy::too_many_arguments)]
    pub fn add_plane_with(
        &mut self,
        origin: Vector3<f64>,
        u: Vector3<f64>,
        v: Vector3<f64>,
        seed: u64,
        scale: f64,
        pattern: Pattern,
    ) {
        self.surfaces.push(Surface {
            shape: Shape::Plane {
                origin,
                u: u.normalize(),
                v: v.normalize(),
            },
            seed,
            scale,
            gain: 1.0,
            pattern,
        });
    }

    /// Adds an axis-aligned box (in the scene frame) from its minimum corner and size, with the
    /// default [`Pattern::Blocks`] texture.
    pub fn add_box(&mut self, min: Vector3<f64>, size: Vector3<f64>, seed: u64, scale: f64) {
        self.add_box_with(min, size, seed, scale, Pattern::Blocks);
    }

    /// As [`Scene::add_box`] with the given texture pattern on every face.
    pub fn add_box_with(
        &mut self,
        min: Vector3<f64>,
        size: Vector3<f64>,
        seed: u64,
        scale: f64,
        pattern: Pattern,
    ) {
        let (ex, ey, ez) = (
            Vector3::x() * size.x,
            Vector3::y() * size.y,
            Vector3::z() * size.z,
        );
        let faces = [
            (min, ex, ey, 1.0),      // front (facing -z)
            (min + ez, ex, ey, 0.8), // back
            (min, ez, ey, 0.85),     // left side
            (min + ex, ez, ey, 0.9), // right side
            (min, ex, ez, 1.1),      // top (y is down: min.y is the top)
            (min + ey, ex, ez, 0.7), // bottom
        ];
        for (k, (o, u, v, gain)) in faces.into_iter().enumerate() {
            self.surfaces.push(Surface {
                shape: Shape::Quad { origin: o, u, v },
                seed: seed.wrapping_add(k as u64 * 7919),
                scale,
                gain,
                pattern,
            });
        }
    }

    /// Grey value (0..255, unquantised) seen along a ray, or the background.
    pub fn trace(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> f64 {
        self.hit(origin, dir).1
    }

    /// Ray parameter t of the nearest surface along `origin + t dir` (infinite when the ray
    /// meets none): the ground truth of a depth.
    pub fn distance(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> f64 {
        self.hit(origin, dir).0
    }

    /// (t, grey value) of the nearest surface along the ray; (infinity, background) if none.
    fn hit(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> (f64, f64) {
        let mut best_t = f64::INFINITY;
        let mut val = self.background as f64;
        for s in &self.surfaces {
            let (o, u, v, bounded) = match s.shape {
                Shape::Plane { origin, u, v } => (origin, u, v, false),
                Shape::Quad { origin, u, v } => (origin, u, v, true),
            };
            let n = u.cross(&v);
            let den = dir.dot(&n);
            if den.abs() < 1e-12 {
                continue;
            }
            let t = (o - origin).dot(&n) / den;
            if !(t > 1e-9 && t < best_t) {
                continue;
            }
            let p = origin + dir * t - o;
            let (a, b) = if bounded {
                let (a, b) = (p.dot(&u) / u.norm_squared(), p.dot(&v) / v.norm_squared());
                if !(0.0..=1.0).contains(&a) || !(0.0..=1.0).contains(&b) {
                    continue;
                }
                (a * u.norm(), b * v.norm())
            } else {
                (p.dot(&u), p.dot(&v))
            };
            best_t = t;
            let tex = match s.pattern {
                Pattern::Blocks => texture(a, b, s.scale, s.seed),
                Pattern::Bricks => bricks(a, b, s.scale, s.seed),
                Pattern::Gravel => gravel(a, b, s.scale, s.seed),
            };
            val = (25.0 + 210.0 * tex * s.gain).clamp(0.0, 255.0);
        }
        (best_t, val)
    }

    /// Renders what `cam`, posed at `t_world_cam`, sees into `out`.
    pub fn render_into(
        &self,
        cam: &Camera,
        t_world_cam: &Isometry3<f64>,
        p: &RenderParams,
        out: &mut GrayImage,
    ) {
        let (w, h) = (cam.width, cam.height);
        out.resize(w, h);
        let n = p.supersample.max(1);
        let rot = t_world_cam.rotation.to_rotation_matrix().into_inner();
        let origin = t_world_cam.translation.vector;
        out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, px) in row.iter_mut().enumerate() {
                let mut acc = 0.0;
                for sy in 0..n {
                    for sx in 0..n {
                        // Sub-samples spread over the pixel, centred on (x, y).
                        let u = x as f64 - 0.5 + (sx as f64 + 0.5) / n as f64;
                        let v = y as f64 - 0.5 + (sy as f64 + 0.5) / n as f64;
                        let ray = rot * cam.unproject(u, v);
                        acc += self.trace(&origin, &ray);
                    }
                }
                let mut val = acc / (n * n) as f64;
                if p.noise_sigma > 0.0 {
                    // Sum of four uniforms: close to Gaussian, exactly reproducible.
                    let s: f64 = (0..4)
                        .map(|k| hash3(x as i64 * 4 + k, y as i64, p.noise_seed) - 0.5)
                        .sum();
                    val += s * p.noise_sigma * 3f64.sqrt();
                }
                *px = val.round().clamp(0.0, 255.0) as u8;
            }
        });
    }

    /// Renders a stereo pair with the left camera at `t_world_left`.
    pub fn render_stereo(
        &self,
        rig: &StereoRig,
        t_world_left: &Isometry3<f64>,
        p: &RenderParams,
    ) -> (GrayImage, GrayImage) {
        let mut l = GrayImage::default();
        let mut r = GrayImage::default();
        let t_world_right = t_world_left * rig.t_right_left.inverse();
        self.render_into(&rig.left, t_world_left, p, &mut l);
        let pr = RenderParams {
            noise_seed: p.noise_seed.wrapping_mul(31).wrapping_add(7),
            ..*p
        };
        self.render_into(&rig.right, &t_world_right, &pr, &mut r);
        (l, r)
    }
}

/// The paper's rig: Basler scout (f = 0.85 cm, 4.65 µm pixels, 1392 x 1040), baseline 20 cm,
/// each camera pitched 10° down and yawed 5° inward. Units: cm.
pub fn paper_rig() -> StereoRig {
    // Constructed from constants known to be valid.
    let cam = Camera {
        fx: 0.85 / 0.465e-3,
        fy: 0.85 / 0.465e-3,
        cx: 695.5,
        cy: 519.5,
        width: 1392,
        height: 1040,
        distortion: Default::default(),
    };
    let (t_rover_l, t_rover_r) = paper_mounts();
    StereoRig {
        left: cam,
        right: cam,
        t_right_left: t_rover_r.inverse() * t_rover_l,
    }
}

/// Poses of the paper's left and right cameras in the rover frame (origin at the left camera,
/// x right, y down, z forward; ground at y = +24.7 cm).
pub fn paper_mounts() -> (Isometry3<f64>, Isometry3<f64>) {
    let pitch = rot_x(-10f64.to_radians());
    let l = iso_from_rt(&(rot_y(5f64.to_radians()) * pitch), &Vector3::zeros());
    let r = iso_from_rt(
        &(rot_y(-5f64.to_radians()) * pitch),
        &Vector3::new(20.0, 0.0, 0.0),
    );
    (l, r)
}

/// The paper's scene in the rover frame at the reference time: a textured ground 24.7 cm below
/// the cameras, boxes 90-150 cm ahead, a back wall at 260 cm. Units: cm.
pub fn paper_scene() -> Scene {
    let mut s = Scene {
        background: 20,
        ..Default::default()
    };
    s.add_plane(
        Vector3::new(0.0, 24.7, 0.0),
        Vector3::x(),
        Vector3::z(),
        11,
        3.0,
    );
    s.add_box(
        Vector3::new(-45.0, -20.0, 90.0),
        Vector3::new(28.0, 44.7, 25.0),
        21,
        3.5,
    );
    s.add_box(
        Vector3::new(5.0, -5.0, 110.0),
        Vector3::new(30.0, 29.7, 30.0),
        31,
        3.0,
    );
    s.add_box(
        Vector3::new(40.0, -30.0, 125.0),
        Vector3::new(35.0, 54.7, 25.0),
        41,
        4.0,
    );
    s.add_box(
        Vector3::new(-20.0, 0.0, 135.0),
        Vector3::new(20.0, 24.7, 15.0),
        51,
        2.5,
    );
    s.add_plane(
        Vector3::new(0.0, 0.0, 260.0),
        Vector3::x(),
        Vector3::y(),
        61,
        6.0,
    );
    s
}

/// A rendered sequence with ground truth.
#[derive(Debug, Clone)]
pub struct SyntheticSequence {
    /// The rig the images were rendered through.
    pub rig: StereoRig,
    /// Left images, one per pose.
    pub left: Vec<GrayImage>,
    /// Right images, one per pose.
    pub right: Vec<GrayImage>,
    /// Pose of left camera i in left camera 0 (`T_0_i`), physical axes.
    pub poses: Vec<Pose>,
}

/// Renders `scene` through `rig` with the rover (whose frame holds the scene and the camera
/// mounts) at each of `rover_poses` (`T_scene_rover`); ground truth is the left camera's path.
pub fn render_sequence(
    scene: &Scene,
    rig: &StereoRig,
    t_rover_left: &Isometry3<f64>,
    rover_poses: &[Isometry3<f64>],
    p: &RenderParams,
) -> SyntheticSequence {
    render_sequence_until(scene, rig, t_rover_left, rover_poses, p, &|| false)
}

/// [`render_sequence`], asking `stop` before each frame: when it says stop, the frames
/// rendered so far are returned (a caller that stops knows the sequence is short).
pub fn render_sequence_until(
    scene: &Scene,
    rig: &StereoRig,
    t_rover_left: &Isometry3<f64>,
    rover_poses: &[Isometry3<f64>],
    p: &RenderParams,
    stop: &dyn Fn() -> bool,
) -> SyntheticSequence {
    let mut seq = SyntheticSequence {
        rig: *rig,
        left: vec![],
        right: vec![],
        poses: vec![],
    };
    let mut first: Option<Isometry3<f64>> = None;
    for (i, tr) in rover_poses.iter().enumerate() {
        if stop() {
            break;
        }
        let t_w_l = tr * t_rover_left;
        let (l, r) = scene.render_stereo(
            rig,
            &t_w_l,
            &RenderParams {
                noise_seed: p.noise_seed.wrapping_add(i as u64 * 1000),
                ..*p
            },
        );
        seq.left.push(l);
        seq.right.push(r);
        let f = *first.get_or_insert(t_w_l);
        seq.poses.push(Pose(f.inverse() * t_w_l));
    }
    seq
}

/// The paper's four experiments as rover motions (reference pose = identity): 5 cm sideways;
/// 5 cm sideways + 5 cm forward; 5° yaw; 4° pitch + 5° yaw.
pub fn paper_cases() -> Vec<(&'static str, Isometry3<f64>)> {
    let id = nalgebra::Matrix3::identity();
    vec![
        (
            "translate x 5 cm",
            iso_from_rt(&id, &Vector3::new(5.0, 0.0, 0.0)),
        ),
        (
            "translate x 5 cm + z 5 cm",
            iso_from_rt(&id, &Vector3::new(5.0, 0.0, 5.0)),
        ),
        (
            "yaw 5 deg",
            iso_from_rt(&rot_y(5f64.to_radians()), &Vector3::zeros()),
        ),
        (
            "pitch 4 deg + yaw 5 deg",
            iso_from_rt(
                &(rot_y(5f64.to_radians()) * rot_x(4f64.to_radians())),
                &Vector3::zeros(),
            ),
        ),
    ]
}

/// The embedded demo: the paper's rig driving a gentle curve through the paper's scene
/// (`n` frames, 2 cm forward and 0.3° of yaw per frame, slight bob), with mild pixel noise.
pub fn demo_sequence(n: usize) -> SyntheticSequence {
    demo_sequence_until(n, &|| false)
}

/// [`demo_sequence`], asking `stop` before each frame (see [`render_sequence_until`]).
pub fn demo_sequence_until(n: usize, stop: &dyn Fn() -> bool) -> SyntheticSequence {
    let rig = paper_rig();
    let (t_rover_left, _) = paper_mounts();
    let mut poses = Vec::with_capacity(n);
    let mut yaw = 0.0f64;
    let mut pos = Vector3::new(0.0, 0.0, -30.0);
    for i in 0..n {
        poses.push(iso_from_rt(
            &(rot_y(yaw) * rot_x(0.003 * (i as f64 * 0.7).sin())),
            &(pos + Vector3::new(0.0, 0.15 * (i as f64 * 0.9).sin(), 0.0)),
        ));
        yaw += 0.3f64.to_radians();
        pos += rot_y(yaw) * Vector3::new(0.0, 0.0, 2.0);
    }
    render_sequence_until(
        &paper_scene(),
        &rig,
        &t_rover_left,
        &poses,
        &RenderParams {
            noise_sigma: 1.0,
            supersample: 1,
            ..Default::default()
        },
        stop,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rendering_is_deterministic_and_textured() {
        let rig = paper_rig();
        let (l, _) = paper_mounts();
        let p = RenderParams {
            supersample: 1,
            noise_sigma: 2.0,
            noise_seed: 5,
        };
        let mut cam = rig.left;
        cam.width = 160;
        cam.height = 120;
        cam.cx = 79.5;
        cam.cy = 59.5;
        cam.fx = 210.0;
        cam.fy = 210.0;
        let scene = paper_scene();
        let mut a = GrayImage::default();
        let mut b = GrayImage::default();
        scene.render_into(&cam, &l, &p, &mut a);
        scene.render_into(&cam, &l, &p, &mut b);
        assert_eq!(a, b);
        let mean = a.as_slice().iter().map(|&v| v as f64).sum::<f64>() / a.as_slice().len() as f64;
        let var = a
            .as_slice()
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / a.as_slice().len() as f64;
        assert!(var.sqrt() > 20.0, "texture contrast {}", var.sqrt());
    }
}
