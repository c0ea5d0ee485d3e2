//! The back end: a sliding window over keyframes. A frame becomes a keyframe when the image
//! has moved enough since the last one (parallax), too few of that keyframe's features are
//! still tracked, or enough frames have passed. Each keyframe's stereo features are landmarks:
//! an id (the keyframe and the feature), a 3-D point and their observations. At every new
//! keyframe the landmarks of the older keyframes in the window that the last keyframe still
//! saw are followed into it from their own keyframe's template (Lucas-Kanade from where the
//! window predicts them, the front end's checks), so a landmark stays one physical point over
//! its life; then a bundle adjustment ([`crate::motion::window::window_ba`]) refines the
//! keyframes' poses and the landmarks, the oldest keyframe held fixed (a fixed-lag window:
//! nothing is marginalised, so there is no prior to keep consistent). Frames between keyframes
//! keep their measured pose relative to the keyframe before them, plus their share of the
//! correction the window made to the keyframe after them. A frame is final once the keyframe
//! after it is the fixed one or has left the window: its pose no longer changes.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3};

use super::calibration::median;
use super::frame::FrameData;
use super::frontend::Frontend;
use crate::base::error::Result;
use crate::geometry::pose::Pose;
use crate::geometry::triangulate::triangulate;
use crate::geometry::{RectifiedStereo, StereoObs};
use crate::motion::window::{residual_variance, window_ba, PoseEdge, WindowObs, WindowProblem};
use crate::params::WindowParams;

/// The narrowest gate `window.gate_spread` makes (px): about the error of a landmark followed
/// on a clean patch, so that an almost noiseless scene does not lose its landmarks.
const MIN_GATE_PX: f64 = 0.5;

/// The power of its disparity a point's weight takes in [`depth_scale`] for the window's
/// odometry edges at a new geometry, and for the frames chained since its newest keyframe
/// (see [`Window::set_geometry`]).
const EDGE_SCALE_POWER: i32 = 2;
const CHAIN_SCALE_POWER: i32 = 4;

/// A keyframe's feature as a landmark: its point in the world (the trajectory's frame) and
/// where each keyframe saw it (its own first).
#[derive(Debug, Clone)]
struct Landmark {
    /// Index of the feature in its keyframe.
    feature: u32,
    point: Vector3<f64>,
    obs: Vec<(u64, StereoObs)>,
    /// Serial of the last keyframe that saw it.
    last_seen: u64,
}

#[derive(Debug, Clone)]
struct Keyframe {
    serial: u64,
    /// Trajectory index.
    frame: usize,
    data: FrameData,
    /// `T_k_w`: the world into the keyframe's rectified left frame.
    pose: Isometry3<f64>,
    /// Up to `window.landmarks` of the features of `data`, spread over them.
    landmarks: Vec<Landmark>,
    /// The front end's motion from the keyframe before (`T_k_prev`, rectified) with its
    /// information, when every frame between had a covariance.
    edge: Option<(Isometry3<f64>, Matrix6<f64>)>,
    /// Its pose relative to the keyframe before as the front end chained it (`T_prev_k`,
    /// physical): where the frames between are interpolated to.
    rel_prev: Option<Isometry3<f64>>,
}

/// A frame between keyframes: its pose relative to the keyframe before it.
#[derive(Debug, Clone, Copy)]
struct Link {
    frame: usize,
    keyframe: u64,
    /// `T_kf_i` of the physical left camera.
    rel: Isometry3<f64>,
}

/// What a frame tells the window.
pub(super) struct WindowInput<'a> {
    /// Trajectory index of the frame.
    pub(super) frame: usize,
    /// Whether its motion was measured (`ok`).
    pub(super) ok: bool,
    /// Mean flow of its inliers against its reference (px).
    pub(super) mean_flow: f64,
    /// Inliers over the reference's features.
    pub(super) tracked_fraction: f64,
    /// Covariance of the frame's motion (physical left camera), when it has one.
    pub(super) covariance: Option<Matrix6<f64>>,
    /// The frame's processed pair when it became the front end's reference.
    pub(super) data: Option<&'a FrameData>,
}

/// The sliding window (see the module).
#[derive(Debug, Clone)]
pub(super) struct Window {
    params: WindowParams,
    g: RectifiedStereo,
    /// The physical left camera's axes into the rectified left frame's.
    q: UnitQuaternion<f64>,
    keyframes: VecDeque<Keyframe>,
    links: VecDeque<Link>,
    next_serial: u64,
    /// Since the last keyframe: summed flow over the focal length, surviving fraction, frames.
    parallax: f64,
    surviving: f64,
    frames: usize,
    /// Summed covariance (rectified) of the frames' motions since the last keyframe.
    chain_cov: Option<Matrix6<f64>>,
    /// Frames below this index are final.
    final_before: usize,
    /// Frames in the window that repeated the pair before them (ascending): they take the
    /// pose of the frame before and do not count as frames between keyframes.
    repeats: VecDeque<usize>,
}

impl Window {
    /// Works from now on in `g` (the same pair with another disparity offset): the landmarks
    /// are adjusted from their observations at the next keyframe, the poses stay, and the
    /// odometry edges of the keyframes in the window, measured in the previous geometry, take
    /// the scale `g` gives their keyframe's depths ([`depth_scale`], points weighted by d²),
    /// so that the adjustment moves the window's steps to the new scale instead of holding
    /// them at the old one. The frames chained since the newest keyframe (`traj` past it: the
    /// frames before the one being processed, whose step is measured in `g`) take
    /// that keyframe's scale at once, its points weighted by d⁴: the next keyframe's edge is
    /// their chain, and nothing else in the window would move them. (The weights are the
    /// told-wrong table's: d² on the chain too took the hand-held rig's 0.3° of convergence
    /// to a path 0.32 % long; d⁴ on the edges took the car's cx +3 px 0.110 % -> 0.138 %.)
    ///
    /// Returns the first frame whose step takes the new scale: the one after the window's
    /// fixed (oldest) keyframe, or with no keyframe yet the next frame.
    pub(super) fn set_geometry(&mut self, g: RectifiedStereo, traj: &mut [Pose]) -> usize {
        let from = self
            .keyframes
            .front()
            .map_or(traj.len(), |k| (k.frame + 1).min(traj.len()));
        self.rescale(g, traj);
        from
    }

    /// [`Window::set_geometry`]'s work.
    fn rescale(&mut self, g: RectifiedStereo, traj: &mut [Pose]) {
        let old = std::mem::replace(&mut self.g, g);
        for k in &mut self.keyframes {
            if let (Some((z, _)), Some(s)) = (
                &mut k.edge,
                depth_scale(&old, &g, &k.data.feats, EDGE_SCALE_POWER),
            ) {
                z.translation.vector *= s;
            }
        }
        let Some(last) = self.keyframes.back() else {
            return;
        };
        let Some(s) = depth_scale(&old, &g, &last.data.feats, CHAIN_SCALE_POWER) else {
            return;
        };
        let Some(&kf_pose) = traj.get(last.frame) else {
            return;
        };
        let scaled = |rel: &Isometry3<f64>| {
            Isometry3::from_parts((rel.translation.vector * s).into(), rel.rotation)
        };
        for l in self.links.iter_mut().filter(|l| l.keyframe == last.serial) {
            l.rel = scaled(&l.rel);
        }
        for p in traj.iter_mut().skip(last.frame + 1) {
            *p = Pose(kf_pose.0 * scaled(&(kf_pose.0.inverse() * p.0)));
        }
    }

    pub(super) fn new(params: WindowParams, fe: &Frontend) -> Self {
        let q = UnitQuaternion::from_matrix(&fe.r_rect_left());
        Self {
            params,
            g: fe.geometry(),
            q,
            keyframes: VecDeque::new(),
            links: VecDeque::new(),
            next_serial: 0,
            parallax: 0.0,
            surviving: 1.0,
            frames: 0,
            chain_cov: Some(Matrix6::zeros()),
            final_before: 0,
            repeats: VecDeque::new(),
        }
    }

    /// Frames before this index are final: their poses no longer change.
    pub(super) fn final_frames(&self) -> usize {
        self.final_before
    }

    /// Everything is final; the next keyframe starts a new window.
    pub(super) fn flush(&mut self, frames: usize) {
        self.keyframes.clear();
        self.links.clear();
        self.repeats.clear();
        self.final_before = frames;
        self.parallax = 0.0;
        self.surviving = 1.0;
        self.frames = 0;
        self.chain_cov = Some(Matrix6::zeros());
    }

    /// `T_rect_w` of a physical pose `T_w_cam`.
    fn rect_pose(&self, pose: &Pose) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::identity(), self.q) * pose.0.inverse()
    }

    /// The physical pose `T_w_cam` of a rectified `T_rect_w`.
    fn physical_pose(&self, t: &Isometry3<f64>) -> Pose {
        Pose((Isometry3::from_parts(Translation3::identity(), self.q.inverse()) * t).inverse())
    }

    /// Takes in frame `frame`, a repeat of the pair before it: it keeps that frame's pose
    /// (`traj[frame - 1]`, already copied by the frame loop) through every later rewrite, and
    /// the window goes on as if it had not come, so the other frames' poses are those of the
    /// run without it.
    pub(super) fn repeat(&mut self, frame: usize) {
        if self.keyframes.is_empty() {
            self.final_before = self.final_before.max(frame + 1);
        } else {
            self.repeats.push_back(frame);
        }
    }

    /// Frames from `a` to `b` (trajectory indices, a ≤ b), not counting repeats.
    fn steps(&self, a: usize, b: usize) -> usize {
        let repeated = self.repeats.iter().filter(|&&f| f > a && f <= b).count();
        (b - a).saturating_sub(repeated)
    }

    /// Takes in frame `inp.frame`, whose pose `traj[inp.frame]` the frame loop has just
    /// written; at a keyframe, refines the window and rewrites the poses of its frames.
    pub(super) fn push(
        &mut self,
        fe: &mut Frontend,
        traj: &mut [Pose],
        inp: WindowInput<'_>,
    ) -> Result<()> {
        if !inp.ok {
            self.flush(traj.len());
            return Ok(());
        }
        let Some(pose) = traj.get(inp.frame).copied() else {
            return Ok(());
        };
        if self.keyframes.is_empty() {
            match inp.data {
                Some(data) => self.add_keyframe(inp.frame, data.clone(), &pose),
                None => self.final_before = traj.len(),
            }
            return Ok(());
        }
        self.parallax += inp.mean_flow / self.g.fx;
        // The chain's covariance as the sum of the frames' (their small rotations between
        // ignored), rotated into the rectified axes.
        self.chain_cov = match (self.chain_cov, inp.covariance) {
            (Some(acc), Some(c)) => {
                let q = self.q.to_rotation_matrix().into_inner();
                let mut a = Matrix6::zeros();
                a.fixed_view_mut::<3, 3>(0, 0).copy_from(&q);
                a.fixed_view_mut::<3, 3>(3, 3).copy_from(&q);
                Some(acc + a * c * a.transpose())
            }
            _ => None,
        };
        self.surviving *= inp.tracked_fraction.clamp(0.0, 1.0);
        self.frames += 1;
        let p = self.params;
        let due = self.parallax >= p.parallax
            || self.surviving < p.min_tracked_fraction
            || self.frames >= p.max_frames;
        let (Some(data), true) = (inp.data, due) else {
            if let Some(kf) = self.keyframes.back() {
                let kf_pose = self.physical_pose(&kf.pose);
                self.links.push_back(Link {
                    frame: inp.frame,
                    keyframe: kf.serial,
                    rel: kf_pose.0.inverse() * pose.0,
                });
            }
            return Ok(());
        };
        self.add_keyframe(inp.frame, data.clone(), &pose);
        self.observe_older(fe)?;
        while self.keyframes.len() > p.size {
            self.keyframes.pop_front();
        }
        self.adjust();
        self.rewrite(traj);
        Ok(())
    }

    fn add_keyframe(&mut self, frame: usize, data: FrameData, pose: &Pose) {
        let t = self.rect_pose(pose);
        let rel_prev = self
            .keyframes
            .back()
            .map(|prev| self.physical_pose(&prev.pose).0.inverse() * pose.0);
        let edge = match (self.keyframes.back(), self.chain_cov) {
            (Some(prev), Some(c)) => c
                .try_inverse()
                .filter(|i| i.iter().all(|v| v.is_finite()))
                .map(|info| (t * prev.pose.inverse(), (info + info.transpose()) * 0.5)),
            _ => None,
        };
        let inv = t.inverse();
        let serial = self.next_serial;
        self.next_serial += 1;
        // Every k-th feature: the list runs over the image bucket by bucket (the tracks, then
        // the new corners), so a stride keeps the landmarks spread.
        let n = data.feats.len();
        let stride = n.div_ceil(self.params.landmarks.max(1)).max(1);
        let landmarks = data
            .feats
            .iter()
            .enumerate()
            .step_by(stride)
            .map(|(i, f)| Landmark {
                feature: i as u32,
                point: inv.transform_point(&f.p.into()).coords,
                obs: vec![(serial, f.obs)],
                last_seen: serial,
            })
            .collect();
        self.keyframes.push_back(Keyframe {
            serial,
            frame,
            data,
            pose: t,
            landmarks,
            edge,
            rel_prev,
        });
        self.chain_cov = Some(Matrix6::zeros());
        self.parallax = 0.0;
        self.surviving = 1.0;
        self.frames = 0;
    }

    /// Follows into the newest keyframe the landmarks of the older ones that the keyframe
    /// before it still saw, from their own keyframe's images; an observation is kept within
    /// `gate_px` of the window's prediction, and within `gate_spread` times the median error
    /// of all of them.
    fn observe_older(&mut self, fe: &mut Frontend) -> Result<()> {
        let n = self.keyframes.len();
        if n < 2 {
            return Ok(());
        }
        let (older, newest) = self.keyframes.make_contiguous().split_at_mut(n - 1);
        let cur = &newest[0];
        let prev_serial = older[n - 2].serial;
        let g = self.g;
        let affine = self.params.affine;
        // Each landmark found: (keyframe, landmark slot, observation, its largest error
        // against the window's prediction, px).
        let mut seen: Vec<(usize, usize, StereoObs, f64)> = Vec::new();
        for (ki, kf) in older.iter().enumerate() {
            // Landmark indices, and their features' (what tracking follows).
            let (slots, ids): (Vec<usize>, Vec<u32>) = kf
                .landmarks
                .iter()
                .enumerate()
                .filter(|(_, l)| l.last_seen == prev_serial)
                .map(|(i, l)| (i, l.feature))
                .unzip();
            if ids.is_empty() {
                continue;
            }
            // T_cur_kf in the rectified frames, from the window's poses.
            let prior = cur.pose * kf.pose.inverse();
            let found = fe.observe(&kf.data, &ids, &cur.data, &prior, affine)?;
            // `found` is in the order of `ids`: walk both.
            let mut k = 0;
            for (id, c) in found {
                while k < ids.len() && ids[k] != id {
                    k += 1;
                }
                let Some((s, l)) = slots.get(k).and_then(|&s| Some((s, kf.landmarks.get(s)?)))
                else {
                    continue;
                };
                let p = cur.pose.transform_point(&l.point.into()).coords;
                let Some(pr) = crate::geometry::triangulate::project_stereo(&g, &p) else {
                    continue;
                };
                let err = (pr[0] - c.cur_obs.u)
                    .abs()
                    .max((pr[1] - c.cur_obs.v).abs())
                    .max((pr[2] - c.cur_obs.ur).abs());
                seen.push((ki, s, c.cur_obs, err));
            }
        }
        // The gate: `gate_px`, narrowed to `gate_spread` times the median error of this
        // keyframe's re-observations.
        let (spread, widest) = (self.params.gate_spread, self.params.gate_px);
        let gate = match median(seen.iter().map(|s| s.3).collect()) {
            Some(m) if spread > 0.0 && m.is_finite() => {
                (spread * m).clamp(MIN_GATE_PX.min(widest), widest)
            }
            _ => widest,
        };
        let serial = cur.serial;
        for (ki, s, o, err) in seen {
            if err <= gate {
                if let Some(l) = older.get_mut(ki).and_then(|k| k.landmarks.get_mut(s)) {
                    l.obs.push((serial, o));
                    l.last_seen = serial;
                }
            }
        }
        Ok(())
    }

    /// The bundle adjustment of the window's keyframes and the landmarks two of them saw.
    fn adjust(&mut self) {
        let first = match self.keyframes.front() {
            Some(k) => k.serial,
            None => return,
        };
        let mut poses: Vec<Isometry3<f64>> = self.keyframes.iter().map(|k| k.pose).collect();
        let mut points = Vec::new();
        let mut owners = Vec::new();
        let mut obs = Vec::new();
        for (ki, kf) in self.keyframes.iter().enumerate() {
            for (li, l) in kf.landmarks.iter().enumerate() {
                let in_window = || l.obs.iter().filter(|(s, _)| *s >= first);
                if in_window().count() < 2 {
                    continue;
                }
                let j = points.len();
                points.push(l.point);
                owners.push((ki, li));
                for (s, o) in in_window() {
                    obs.push(WindowObs {
                        frame: (s - first) as usize,
                        point: j,
                        obs: *o,
                    });
                }
            }
        }
        let mut edges: Vec<PoseEdge> = self
            .keyframes
            .iter()
            .enumerate()
            .skip(1)
            .filter_map(|(b, k)| {
                k.edge.map(|(z, information)| PoseEdge {
                    a: b - 1,
                    b,
                    z,
                    information,
                })
            })
            .collect();
        let p = self.params;
        // The edges' information is the front end's (σ² H⁻¹)⁻¹, in units of its own residual
        // variance; the landmarks' residuals carry unit weight. Scaling the edges by the
        // landmarks' residual variance puts both in the same units; `edge_weight` then
        // allows for the chain's errors being correlated from frame to frame.
        if p.odometry_edges && !edges.is_empty() {
            let s2 = residual_variance(&self.g, &obs, &poses, &points)
                .filter(|v| *v > 0.0 && v.is_finite())
                .unwrap_or(1.0);
            for e in &mut edges {
                e.information *= s2 * p.edge_weight;
            }
        }
        let pb = WindowProblem {
            g: &self.g,
            obs: &obs,
            edges: if p.odometry_edges { &edges } else { &[] },
            fixed: 1,
            iterations: p.iterations,
            huber: p.huber,
        };
        window_ba(&pb, &mut poses, &mut points);
        for (kf, t) in self.keyframes.iter_mut().zip(&poses) {
            kf.pose = *t;
        }
        for ((ki, li), x) in owners.into_iter().zip(points) {
            if let Some(l) = self
                .keyframes
                .get_mut(ki)
                .and_then(|k| k.landmarks.get_mut(li))
            {
                l.point = x;
            }
        }
    }

    /// Writes the keyframes' refined poses and their frames' into `traj`; drops the links of
    /// keyframes that left; moves the final mark up to the fixed keyframe.
    fn rewrite(&mut self, traj: &mut [Pose]) {
        let first = self.keyframes.front().map_or(u64::MAX, |k| k.serial);
        while self.links.front().is_some_and(|l| l.keyframe < first) {
            self.links.pop_front();
        }
        for kf in &self.keyframes {
            let p = self.physical_pose(&kf.pose);
            if let Some(slot) = traj.get_mut(kf.frame) {
                *slot = p;
            }
        }
        for l in &self.links {
            let Some(ai) = self.keyframes.iter().position(|k| k.serial == l.keyframe) else {
                continue;
            };
            let a = &self.keyframes[ai];
            let pa = self.physical_pose(&a.pose).0;
            let mut p = pa * l.rel;
            // Between two keyframes the frames take their share of the later one's correction
            // (what the window moved it by, relative to the chain from the earlier one), in
            // proportion to their place between them, so the path has no step at a keyframe.
            if let Some((b, rel_b)) = self
                .keyframes
                .get(ai + 1)
                .and_then(|b| b.rel_prev.map(|r| (b, r)))
            {
                let pb = self.physical_pose(&b.pose).0;
                let c = (pa * rel_b).inverse() * pb;
                let f = self.steps(a.frame, l.frame) as f64
                    / self.steps(a.frame, b.frame).max(1) as f64;
                p *= fraction_of(&c, f);
            }
            if let Some(slot) = traj.get_mut(l.frame) {
                *slot = Pose(p);
            }
        }
        for &f in &self.repeats {
            if f > 0 && f < traj.len() {
                traj[f] = traj[f - 1];
            }
        }
        // The frames up to the fixed keyframe no longer change; those after it follow the
        // keyframe after, which may.
        if let Some(first) = self.keyframes.front() {
            self.final_before = self.final_before.max(first.frame + 1);
            while self.repeats.front().is_some_and(|&f| f <= first.frame) {
                self.repeats.pop_front();
            }
        }
    }
}

/// How far the depths of `feats` move from geometry `old` to `new` (a disparity offset
/// changed): the mean of Z_new / Z_old, each point weighted by its disparity to the power
/// `power`. With 2: a point's pixel residual moves with a step by f·t / Z, so its weight in
/// the step's translation goes as 1 / Z²; with 4, its depth's precision (σ_Z ∝ Z²) counted
/// too. `None` without a point both geometries triangulate.
fn depth_scale(
    old: &RectifiedStereo,
    new: &RectifiedStereo,
    feats: &[super::frame::StereoFeature],
    power: i32,
) -> Option<f64> {
    let (mut sw, mut swr) = (0.0, 0.0);
    for f in feats {
        let (u, v, d) = (f.obs.u, f.obs.v, f.obs.u - f.obs.ur);
        if let (Some(a), Some(b)) = (triangulate(old, u, v, d), triangulate(new, u, v, d)) {
            let w = d.powi(power);
            sw += w;
            swr += w * b.z / a.z;
        }
    }
    (sw > 0.0).then(|| swr / sw)
}

/// `c` scaled along its screw by `f` in [0, 1] (rotation angle and translation times `f`).
fn fraction_of(c: &Isometry3<f64>, f: f64) -> Isometry3<f64> {
    let r = UnitQuaternion::from_scaled_axis(c.rotation.scaled_axis() * f);
    Isometry3::from_parts((c.translation.vector * f).into(), r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::frame::StereoFeature;

    fn feature(g: &RectifiedStereo, u: f64, d: f64) -> StereoFeature {
        let obs = StereoObs {
            u,
            v: 200.0,
            ur: u - d,
        };
        StereoFeature {
            obs,
            p: triangulate(g, obs.u, obs.v, d).unwrap_or_default(),
        }
    }

    #[test]
    fn depth_scale_weighs_each_point_by_a_power_of_its_disparity() {
        let old = RectifiedStereo::kitti_like();
        let new = RectifiedStereo {
            disparity_offset: 1.0,
            ..old
        };
        // Z_new / Z_old = d / (d - 1): 1.25 at 5 px, 1.0526 at 20 px, weights 25 and 400.
        let feats = [feature(&old, 600.0, 5.0), feature(&old, 600.0, 20.0)];
        let s = depth_scale(&old, &new, &feats, 2).unwrap();
        let expected = (25.0 * 1.25 + 400.0 * 20.0 / 19.0) / 425.0;
        assert!((s - expected).abs() < 1e-12, "{s} vs {expected}");
        // By d⁴: weights 625 and 160000.
        let s = depth_scale(&old, &new, &feats, 4).unwrap();
        let expected = (625.0 * 1.25 + 160000.0 * 20.0 / 19.0) / 160625.0;
        assert!((s - expected).abs() < 1e-12, "{s} vs {expected}");
        // The same geometry moves nothing; a point the new offset puts behind is left out.
        assert_eq!(depth_scale(&old, &old, &feats, 2), Some(1.0));
        let behind = [feature(&old, 600.0, 0.5)];
        assert_eq!(depth_scale(&old, &new, &behind, 2), None);
    }
}
