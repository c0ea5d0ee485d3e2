//! The end-to-end method: per stereo pair rectify → (pre-process) → Harris → NCC row matching
//! with Lucas-Kanade sub-pixel refinement → triangulation; between pairs, the reference
//! features are tracked by LK from the constant-velocity prediction (descriptor matching when
//! there is no prediction or too few tracks survive), new corners fill the free buckets, and
//! robust QUEST gives the motion (+ reprojection refinement). `estimate_pose` handles two
//! pairs, `StereoOdometry` a sequence, chaining motions into the trajectory of the left camera.
//! Every motion is reported for the physical left camera in its own (unrectified) axes.

use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3};

use crate::camera::StereoRig;
use crate::error::{Error, Result};
use crate::harris::{Buckets, Corner, HarrisDetector, HarrisParams};
use crate::image::{GrayImage, ImageView};
use crate::lk::LkRefiner;
use crate::motion::{estimate_motion, Correspondence, StereoObs};
use crate::ncc::{MatchScratch, StereoMatcher};
use crate::params::Params;
use crate::pose::{iso_from_rt, Motion, Pose};
use crate::preprocess::{equalize_histogram_into, gaussian_blur_into};
use crate::rectify::{RectifiedStereo, Rectifier};
use crate::temporal::{match_descriptors, patch_descriptor, GridIndex};
use crate::triangulate::{project_stereo, triangulate};
use rayon::prelude::*;

/// How a frame was tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum TrackingStatus {
    /// Motion estimated from enough consistent correspondences.
    Ok,
    /// Too few temporal matches to estimate a motion.
    FewMatches,
    /// Matches exist but no motion explains enough of them (or the geometry is degenerate).
    Degenerate,
    /// The frame itself has too few stereo features (blank, saturated, covered lens...).
    Lost,
}

impl TrackingStatus {
    pub fn as_str(&self) -> &'static str {
        match self {
            TrackingStatus::Ok => "ok",
            TrackingStatus::FewMatches => "few_matches",
            TrackingStatus::Degenerate => "degenerate",
            TrackingStatus::Lost => "lost",
        }
    }
}

impl std::fmt::Display for TrackingStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The estimated motion between two stereo frames, with its diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    /// `P_cur = R P_ref + t` for the physical left camera. Identity when `status` is not `Ok`.
    pub motion: Motion,
    pub status: TrackingStatus,
    /// Stereo features in the current frame.
    pub num_features: usize,
    /// Temporal correspondences passed to the estimator.
    pub num_matches: usize,
    pub num_inliers: usize,
    /// RMS stereo reprojection error of the inliers (px); NaN when not `Ok`.
    pub rms_error: f64,
    /// Why the frame was not `Ok` (empty when it is).
    pub reason: String,
    /// Mean image motion of the inliers between the reference and the current left image (px);
    /// NaN when not `Ok`. Drives the keyframe rule.
    pub mean_flow: f64,
    /// Index of the frame the motion was measured against (the current keyframe; in
    /// `StereoOdometry` the reported `motion` is still the step from the previous frame).
    pub reference_frame: usize,
    /// The inliers' 3-D points in the current (physical) left camera frame.
    pub points: Vec<[f64; 3]>,
    /// Disparity offset (px) estimated with `motion.estimate_disparity_offset`, else 0.
    pub disparity_offset: f64,
    /// 6x6 covariance of the measurement against `reference_frame`, for fusion or a pose
    /// graph: of ξ = (tx, ty, tz, rx, ry, rz) with T_true = T_est · exp(ξ) for the pose T_ref_cur
    /// of the physical left camera (a twist in the current camera's axes; translation first,
    /// as ROS orders it; calibration units and radians). From the bundle adjustment's
    /// information with the points marginalised; `None` when not `Ok` or without
    /// `motion.refine_structure`. It assumes independent pixel errors: consistent with the
    /// actual errors to about 5 % in sigma when they are (synthetic correspondences), optimistic
    /// where image errors correlate (real images: inflate it before fusing).
    pub covariance: Option<Matrix6<f64>>,
}

impl PoseEstimate {
    pub fn ok(&self) -> bool {
        self.status == TrackingStatus::Ok
    }
    /// Pose of the current left camera in the reference left camera.
    pub fn pose(&self) -> Pose {
        self.motion.to_pose()
    }
    fn failed(
        status: TrackingStatus,
        num_features: usize,
        num_matches: usize,
        reason: String,
    ) -> Self {
        Self {
            motion: Motion::identity(),
            status,
            num_features,
            num_matches,
            num_inliers: 0,
            rms_error: f64::NAN,
            reason,
            mean_flow: f64::NAN,
            reference_frame: 0,
            points: Vec::new(),
            disparity_offset: 0.0,
            covariance: None,
        }
    }
}

/// A feature with a stereo match: anchor pixel in the rectified left image, sub-pixel right
/// column, 3-D point in the rectified left frame.
#[derive(Debug, Clone, Copy)]
struct StereoFeature {
    obs: StereoObs,
    p: Vector3<f64>,
}

/// One processed stereo frame, kept as the reference for the next.
#[derive(Debug, Clone, Default)]
struct FrameData {
    left: GrayImage,
    right: GrayImage,
    feats: Vec<StereoFeature>,
    desc: Vec<f32>,
}

/// Scratch space of the per-feature stereo step (one per thread).
#[derive(Debug, Clone, Default)]
struct StereoScratch {
    matcher: MatchScratch,
    lk: Option<LkRefiner>,
    /// LK for tracks started from a predicted position (wider `max_shift`).
    lk_track: Option<LkRefiner>,
    desc: Vec<f32>,
}

/// What the per-feature stereo step reads: the prepared matcher and the rectified pair.
struct StereoCtx<'a> {
    g: RectifiedStereo,
    matcher: &'a StereoMatcher,
    left: ImageView<'a>,
    right: ImageView<'a>,
    radius: usize,
    min_score: f32,
    lk: crate::lk::LkParams,
}

impl StereoCtx<'_> {
    /// Stereo-matches, refines, triangulates and describes each corner of `corners`, appending
    /// the survivors to `feats`/`desc`.
    fn match_chunk(
        &self,
        corners: &[Corner],
        s: &mut StereoScratch,
        feats: &mut Vec<StereoFeature>,
        desc: &mut Vec<f32>,
    ) {
        let r = self.radius;
        s.desc.resize((2 * r + 1) * (2 * r + 1), 0.0);
        let lk = s.lk.get_or_insert_with(|| LkRefiner::new(self.lk));
        let (lv, rv) = (&self.left, &self.right);
        for c in corners {
            let (x, y) = (c.ix as usize, c.iy as usize);
            let Some(m) = self.matcher.match_point_with(&mut s.matcher, x, y) else {
                continue;
            };
            let xr0 = x as f32 - m.disparity;
            let Some(f) = anchored_feature(
                lk,
                &self.g,
                [lv, rv],
                (x, y),
                xr0,
                self.min_score,
                r,
                &mut s.desc,
            ) else {
                continue;
            };
            feats.push(f);
            desc.extend_from_slice(&s.desc);
        }
    }
}

/// Sub-pixel correspondence of the reference feature `rf` in the current pair, `imgs` =
/// [reference left, reference right, current left, current right]: Lucas-Kanade from `init`
/// (u, v, disparity) in the current left image, then along the row in the current right image,
/// then the circular check (reference right → current right must land where the stereo step
/// did). `scale` warps the reference patches by the predicted growth Z_ref / Z_cur.
fn refine_correspondence(
    lk: &mut LkRefiner,
    g: &RectifiedStereo,
    tp: &crate::temporal::TemporalParams,
    rf: &StereoFeature,
    (u0, v0, d0): (f32, f32, f32),
    scale: f32,
    imgs: &[ImageView<'_>; 4],
) -> Option<Correspondence> {
    let [rl, rr, cl, cr] = imgs;
    let (ru, rv, rur) = (rf.obs.u as f32, rf.obs.v as f32, rf.obs.ur as f32);
    let a = lk.refine_scaled(rl, ru, rv, scale, cl, u0, v0, false)?;
    if a.zncc < tp.min_score {
        return None;
    }
    let b = lk.refine(cl, a.x, a.y, cr, a.x - d0, a.y, true)?;
    if b.zncc < tp.min_score {
        return None;
    }
    if tp.circular_tolerance >= 0.0 {
        let c = lk.refine_scaled(rr, rur, rv, scale, cr, b.x, a.y, false)?;
        if (c.x - b.x).abs() > tp.circular_tolerance || (c.y - a.y).abs() > tp.circular_tolerance {
            return None;
        }
    }
    let cur_obs = StereoObs {
        u: a.x as f64,
        v: a.y as f64,
        ur: b.x as f64,
    };
    let p_cur = triangulate(g, cur_obs.u, cur_obs.v, cur_obs.u - cur_obs.ur)?;
    Some(Correspondence {
        ref_obs: rf.obs,
        cur_obs,
        p_ref: rf.p,
        p_cur,
    })
}

/// A stereo feature anchored at the whole pixel `(x, y)` of the left image: Lucas-Kanade along
/// the row of the right image from `xr0`, ZNCC at least `min_score`, triangulated, and its
/// (2r+1)² descriptor written to `desc`.
#[allow(clippy::too_many_arguments)]
fn anchored_feature(
    lk: &mut LkRefiner,
    g: &RectifiedStereo,
    [left, right]: [&ImageView<'_>; 2],
    (x, y): (usize, usize),
    xr0: f32,
    min_score: f32,
    r: usize,
    desc: &mut [f32],
) -> Option<StereoFeature> {
    let (xf, yf) = (x as f32, y as f32);
    let res = lk.refine(left, xf, yf, right, xr0, yf, true)?;
    if res.zncc < min_score {
        return None;
    }
    let p = triangulate(g, x as f64, y as f64, x as f64 - res.x as f64)?;
    if !patch_descriptor(left, x, y, r, desc) {
        return None;
    }
    Some(StereoFeature {
        obs: StereoObs {
            u: x as f64,
            v: y as f64,
            ur: res.x as f64,
        },
        p,
    })
}

/// What tracking a run of reference features gives, in their order: the correspondences, and
/// for each the feature that continues the track (`None` if its anchor did not match), with
/// the descriptors of the `Some` ones.
#[derive(Debug, Default)]
struct TrackChunk {
    corrs: Vec<Correspondence>,
    anchors: Vec<Option<StereoFeature>>,
    desc: Vec<f32>,
}

/// What tracking reads: the geometry, the prior and the four images.
struct TrackCtx<'a> {
    g: RectifiedStereo,
    tp: crate::temporal::TemporalParams,
    prior: &'a Isometry3<f64>,
    /// [reference left, reference right, current left, current right]
    imgs: [ImageView<'a>; 4],
    stereo_min_score: f32,
    lk: crate::lk::LkParams,
}

impl TrackCtx<'_> {
    /// Follows each of `feats` from its predicted position (see [`Frontend::track`]).
    fn track_chunk(&self, feats: &[StereoFeature], s: &mut StereoScratch, out: &mut TrackChunk) {
        let (g, tp, r) = (&self.g, &self.tp, self.tp.radius);
        s.desc.resize((2 * r + 1) * (2 * r + 1), 0.0);
        let lk_track = s.lk_track.get_or_insert_with(|| {
            LkRefiner::new(crate::lk::LkParams {
                max_shift: tp.track_max_shift,
                ..self.lk
            })
        });
        let lk = s.lk.get_or_insert_with(|| LkRefiner::new(self.lk));
        for rf in feats {
            let q = self.prior.transform_point(&rf.p.into()).coords;
            let Some(pr) = project_stereo(g, &q) else {
                continue;
            };
            let scale = if tp.scale_aware && q.z > 0.0 {
                (rf.p.z / q.z).clamp(0.5, 2.0) as f32
            } else {
                1.0
            };
            let init = (pr[0] as f32, pr[1] as f32, (pr[0] - pr[2]) as f32);
            let Some(c) = refine_correspondence(lk_track, g, tp, rf, init, scale, &self.imgs)
            else {
                continue;
            };
            // The track continues from the nearest whole pixel, stereo-matched there like a
            // detected corner: templates stay on the pixel grid (a template re-sampled at a
            // fractional position is smoothed by the interpolation, which biases the next
            // match), and a descriptor is ready should a later frame lose the tracks.
            let (xf, yf) = (c.cur_obs.u.round() as f32, c.cur_obs.v.round() as f32);
            let d_cur = (c.cur_obs.u - c.cur_obs.ur) as f32;
            let pair = [&self.imgs[2], &self.imgs[3]];
            let anchor = (xf as usize, yf as usize);
            let f = anchored_feature(
                lk,
                g,
                pair,
                anchor,
                xf - d_cur,
                self.stereo_min_score,
                r,
                &mut s.desc,
            );
            if f.is_some() {
                out.desc.extend_from_slice(&s.desc);
            }
            out.corrs.push(c);
            out.anchors.push(f);
        }
    }
}

/// Chunk length for splitting `n` features over `pool`: about four chunks per thread (load
/// balance), at least 16 features each (scheduling overhead).
fn par_chunk_len(n: usize, pool: &rayon::ThreadPool) -> usize {
    n.div_ceil(4 * pool.current_num_threads()).max(16)
}

/// Per-frame processing with reusable stage buffers.
#[derive(Debug, Clone)]
struct Frontend {
    params: Params,
    rect: Rectifier,
    harris: HarrisDetector,
    stereo: StereoMatcher,
    lk: LkRefiner,
    corners: Vec<Corner>,
    grid: GridIndex,
    /// Tracked features per detection bucket, and corners added to it (scratch).
    bucket_count: Vec<usize>,
    bucket_new: Vec<usize>,
    scratch_img: GrayImage,
    scratch: StereoScratch,
    /// Worker pool when `params.threads != 1`.
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
}

impl Frontend {
    fn new(rig: &StereoRig, params: &Params) -> Result<Self> {
        params.validate()?;
        Ok(Self {
            params: *params,
            rect: Rectifier::new(rig)?,
            // Patches are anchored at integer pixels and LK gives the sub-pixel correspondences,
            // so the detector's own sub-pixel refinement would be unused work.
            harris: HarrisDetector::new(HarrisParams {
                subpixel: false,
                ..params.harris
            })?,
            stereo: StereoMatcher::new(params.stereo)?,
            lk: LkRefiner::new(params.lk),
            corners: Vec::new(),
            grid: GridIndex::default(),
            bucket_count: Vec::new(),
            bucket_new: Vec::new(),
            scratch_img: GrayImage::default(),
            scratch: StereoScratch::default(),
            pool: match params.threads {
                1 => None,
                n => Some(std::sync::Arc::new(
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(n) // 0 = rayon's default: all available cores
                        .build()
                        .map_err(|e| Error::param("threads", e.to_string()))?,
                )),
            },
        })
    }

    fn geometry(&self) -> RectifiedStereo {
        self.rect.geometry
    }

    fn check_size(&self, img: &ImageView<'_>, which: &str) -> Result<()> {
        let g = &self.rect.geometry;
        if img.width() != g.width || img.height() != g.height {
            return Err(Error::InvalidImage(format!(
                "{which} image is {}x{} but the calibration says {}x{}",
                img.width(),
                img.height(),
                g.width,
                g.height
            )));
        }
        Ok(())
    }

    fn preprocess(&mut self, img: &mut GrayImage) -> Result<()> {
        let pp = self.params.preprocess;
        if pp.equalize_histogram {
            equalize_histogram_into(&img.view()?, &mut self.scratch_img);
            std::mem::swap(img, &mut self.scratch_img);
        }
        if pp.denoise_sigma > 0.0 {
            gaussian_blur_into(&img.view()?, pp.denoise_sigma, &mut self.scratch_img)?;
            std::mem::swap(img, &mut self.scratch_img);
        }
        Ok(())
    }

    /// Rectifies, detects and stereo-matches one pair into `out`.
    fn process(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        out: &mut FrameData,
    ) -> Result<()> {
        self.prepare(left, right, out)?;
        out.feats.clear();
        out.desc.clear();
        self.detect_and_match(out)
    }

    /// Checks, rectifies and pre-processes one pair into `out.left` / `out.right`.
    fn prepare(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        out: &mut FrameData,
    ) -> Result<()> {
        self.check_size(left, "left")?;
        self.check_size(right, "right")?;
        self.rect
            .rectify_into(left, right, &mut out.left, &mut out.right)?;
        self.preprocess(&mut out.left)?;
        self.preprocess(&mut out.right)
    }

    /// Detects corners in the prepared pair of `out` and stereo-matches them, appending to
    /// `out.feats`. Features already there (tracks) keep their buckets: corners in full buckets
    /// or within the NMS radius of a track are not matched again.
    fn detect_and_match(&mut self, out: &mut FrameData) -> Result<()> {
        let (lv, rv) = (out.left.view()?, out.right.view()?);
        let (harris, corners, stereo) = (&mut self.harris, &mut self.corners, &mut self.stereo);
        match &self.pool {
            // Detection and the matcher's integral images are independent: overlap them.
            Some(pool) => pool.install(|| {
                rayon::join(
                    || harris.detect_into(&lv, corners),
                    || stereo.set_images(&lv, &rv),
                );
            }),
            None => {
                harris.detect_into(&lv, corners);
                stereo.set_images(&lv, &rv);
            }
        }
        if !out.feats.is_empty() {
            self.drop_occupied(&out.feats);
        }
        let ctx = StereoCtx {
            g: self.rect.geometry,
            matcher: &self.stereo,
            left: lv,
            right: rv,
            radius: self.params.temporal.radius,
            min_score: self.params.stereo.min_score,
            lk: self.params.lk,
        };
        match &self.pool {
            None => {
                ctx.match_chunk(
                    &self.corners,
                    &mut self.scratch,
                    &mut out.feats,
                    &mut out.desc,
                );
            }
            Some(pool) => {
                // Chunks in parallel, concatenated in order: identical to the sequential result.
                let chunk = par_chunk_len(self.corners.len(), pool);
                let parts: Vec<(Vec<StereoFeature>, Vec<f32>)> = pool.install(|| {
                    self.corners
                        .par_chunks(chunk)
                        .map_init(StereoScratch::default, |scratch, cs| {
                            let (mut f, mut d) = (Vec::new(), Vec::new());
                            ctx.match_chunk(cs, scratch, &mut f, &mut d);
                            (f, d)
                        })
                        .collect()
                });
                for (f, d) in parts {
                    out.feats.extend(f);
                    out.desc.extend(d);
                }
            }
        }
        Ok(())
    }

    /// Removes from `self.corners` those whose bucket the tracks already fill, or that lie
    /// within the NMS radius of a track (the same corner, already followed).
    fn drop_occupied(&mut self, tracks: &[StereoFeature]) {
        let hp = self.params.harris;
        let g = self.rect.geometry;
        let near = hp.nms_radius.max(1) as f32;
        let bs = hp.bucket_size;
        let bucket = Buckets::new(bs, g.width, g.height);
        self.bucket_count.clear();
        self.bucket_count.resize(bucket.len(), 0);
        for f in tracks {
            self.bucket_count[bucket.of(f.obs.u as f32, f.obs.v as f32)] += 1;
        }
        let pos = |j: usize| (tracks[j].obs.u as f32, tracks[j].obs.v as f32);
        self.grid.build(
            (0..tracks.len()).map(pos),
            g.width,
            g.height,
            (4.0 * near).max(8.0),
        );
        self.bucket_new.clear();
        self.bucket_new.resize(bucket.len(), 0);
        let new_cap = self.params.temporal.new_per_bucket;
        let (grid, counts, added) = (&self.grid, &mut self.bucket_count, &mut self.bucket_new);
        self.corners.retain(|c| {
            let b = bucket.of(c.x, c.y);
            if bs > 0 && (counts[b] >= hp.max_per_bucket || added[b] >= new_cap) {
                return false;
            }
            let mut close = false;
            grid.for_each_near(c.x, c.y, near, |j| {
                let (x, y) = pos(j);
                close |= (x - c.x).abs() <= near && (y - c.y).abs() <= near;
            });
            if close {
                return false;
            }
            counts[b] += 1;
            added[b] += 1;
            true
        });
    }

    /// Follows every reference feature into the prepared pair of `current`, starting from the
    /// position `prior` predicts: Lucas-Kanade in the left image, along the row in the right
    /// image from the predicted disparity, and the same circular check as matched features.
    /// The survivors become the first features of `current`; their correspondences are
    /// returned.
    fn track(
        &mut self,
        reference: &FrameData,
        current: &mut FrameData,
        prior: &Isometry3<f64>,
    ) -> Result<Vec<Correspondence>> {
        let tp = self.params.temporal;
        let dim = (2 * tp.radius + 1) * (2 * tp.radius + 1);
        let FrameData {
            left,
            right,
            feats,
            desc,
        } = current;
        let ctx = TrackCtx {
            g: self.rect.geometry,
            tp,
            prior,
            imgs: [
                reference.left.view()?,
                reference.right.view()?,
                left.view()?,
                right.view()?,
            ],
            stereo_min_score: self.params.stereo.min_score,
            lk: self.params.lk,
        };
        let chunks: Vec<TrackChunk> = match &self.pool {
            None => {
                let mut out = TrackChunk::default();
                ctx.track_chunk(&reference.feats, &mut self.scratch, &mut out);
                vec![out]
            }
            // Chunks in parallel, merged in order below: identical to the sequential result.
            Some(pool) => {
                let chunk = par_chunk_len(reference.feats.len(), pool);
                pool.install(|| {
                    reference
                        .feats
                        .par_chunks(chunk)
                        .map_init(StereoScratch::default, |scratch, fs| {
                            let mut out = TrackChunk::default();
                            ctx.track_chunk(fs, scratch, &mut out);
                            out
                        })
                        .collect()
                })
            }
        };
        let hp = self.params.harris;
        let bucket = Buckets::new(hp.bucket_size, ctx.g.width, ctx.g.height);
        self.bucket_count.clear();
        self.bucket_count.resize(bucket.len(), 0);
        let mut corrs = Vec::with_capacity(reference.feats.len());
        for chunk in chunks {
            let mut next_desc = chunk.desc.chunks_exact(dim);
            for (c, anchor) in chunk.corrs.into_iter().zip(chunk.anchors) {
                let d = anchor.as_ref().and_then(|_| next_desc.next());
                // Tracks bunch up where the view converges: continue at most max_per_bucket
                // per bucket (the oldest first), as detection would.
                let b = bucket.of(c.cur_obs.u.round() as f32, c.cur_obs.v.round() as f32);
                corrs.push(c);
                if hp.bucket_size > 0 && self.bucket_count[b] >= hp.max_per_bucket {
                    continue;
                }
                self.bucket_count[b] += 1;
                if let (Some(f), Some(d)) = (anchor, d) {
                    feats.push(f);
                    desc.extend_from_slice(d);
                }
            }
        }
        Ok(corrs)
    }

    /// Temporal correspondences from `reference` into `current`.
    fn correspondences(
        &mut self,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
        scale_motion: Option<&Isometry3<f64>>,
    ) -> Result<Vec<Correspondence>> {
        let g = self.rect.geometry;
        let tp = self.params.temporal;
        let dim = (2 * tp.radius + 1) * (2 * tp.radius + 1);
        let pred: Vec<(f32, f32)> = reference
            .feats
            .iter()
            .map(|f| match prior {
                Some(m) => {
                    let q = m.transform_point(&f.p.into()).coords;
                    project_stereo(&g, &q).map_or((-1e6, -1e6), |p| (p[0] as f32, p[1] as f32))
                }
                None => (f.obs.u as f32, f.obs.v as f32),
            })
            .collect();
        let cur_pos: Vec<(f32, f32)> = current
            .feats
            .iter()
            .map(|f| (f.obs.u as f32, f.obs.v as f32))
            .collect();
        let radius = if prior.is_some() {
            tp.search_radius_predicted
        } else {
            tp.search_radius
        } as f32;
        let matches = match_descriptors(
            &reference.desc,
            &pred,
            &current.desc,
            &cur_pos,
            dim,
            radius,
            &tp,
            &mut self.grid,
            g.width,
            g.height,
        );
        let imgs = [
            reference.left.view()?,
            reference.right.view()?,
            current.left.view()?,
            current.right.view()?,
        ];
        let mut corrs = Vec::with_capacity(matches.len());
        for (i, j, _) in matches {
            let (rf, cf) = (&reference.feats[i], &current.feats[j]);
            // Predicted apparent growth of the patch: Z_ref / Z_cur.
            let scale = scale_motion.map_or(1.0, |m| {
                let z = m.transform_point(&rf.p.into()).z;
                if z > 0.0 {
                    (rf.p.z / z).clamp(0.5, 2.0) as f32
                } else {
                    1.0
                }
            });
            let init = (
                cf.obs.u as f32,
                cf.obs.v as f32,
                (cf.obs.u - cf.obs.ur) as f32,
            );
            if let Some(c) = refine_correspondence(&mut self.lk, &g, &tp, rf, init, scale, &imgs) {
                corrs.push(c);
            }
        }
        Ok(corrs)
    }

    /// Motion between two processed frames, in the rectified left frame, with diagnostics.
    /// `tracked`: correspondences already found by [`Frontend::track`]; otherwise descriptors
    /// are matched.
    fn estimate(
        &mut self,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
        tracked: Option<Vec<Correspondence>>,
    ) -> Result<(Option<Isometry3<f64>>, PoseEstimate)> {
        let mp = self.params.motion;
        let nf = current.feats.len();
        if nf < mp.min_inliers || reference.feats.len() < mp.min_inliers {
            let which = if nf < mp.min_inliers {
                "current"
            } else {
                "reference"
            };
            let n = nf.min(reference.feats.len());
            return Ok((
                None,
                PoseEstimate::failed(
                    TrackingStatus::Lost,
                    nf,
                    0,
                    format!("only {n} stereo features in the {which} frame"),
                ),
            ));
        }
        let was_tracked = tracked.is_some();
        let scale_aware = self.params.temporal.scale_aware;
        let mut corrs = match tracked {
            Some(c) => c,
            None => self.correspondences(
                reference,
                current,
                prior,
                if scale_aware { prior } else { None },
            )?,
        };
        if corrs.len() < mp.min_inliers {
            return Ok((
                None,
                PoseEstimate::failed(
                    TrackingStatus::FewMatches,
                    nf,
                    corrs.len(),
                    format!(
                        "only {} temporal matches (need {})",
                        corrs.len(),
                        mp.min_inliers
                    ),
                ),
            ));
        }
        let mut result = estimate_motion(&self.rect.geometry, &corrs, &mp, prior);
        if scale_aware && !was_tracked {
            // Second pass: refine every match again with the scale change the first estimate
            // predicts, then re-estimate from there.
            if let Ok(first) = &result {
                let m = first.motion;
                let again = self.correspondences(reference, current, Some(&m), Some(&m))?;
                if again.len() >= mp.min_inliers {
                    if let Ok(second) = estimate_motion(&self.rect.geometry, &again, &mp, Some(&m))
                    {
                        corrs = again;
                        result = Ok(second);
                    }
                }
            }
        }
        match result {
            Ok(est) => {
                let motion = self.to_physical(&est.motion);
                let flows = corrs
                    .iter()
                    .zip(&est.inliers)
                    .filter(|(_, &k)| k)
                    .map(|(c, _)| {
                        ((c.cur_obs.u - c.ref_obs.u).powi(2) + (c.cur_obs.v - c.ref_obs.v).powi(2))
                            .sqrt()
                    });
                let mean_flow = flows.sum::<f64>() / est.num_inliers.max(1) as f64;
                let pe = PoseEstimate {
                    motion: Motion(motion),
                    status: TrackingStatus::Ok,
                    num_features: nf,
                    num_matches: corrs.len(),
                    num_inliers: est.num_inliers,
                    rms_error: est.rms_error,
                    reason: String::new(),
                    mean_flow,
                    reference_frame: 0,
                    disparity_offset: est.disparity_offset,
                    covariance: est.covariance.map(|c| self.covariance_to_physical(&c)),
                    points: {
                        let q = self.rect.r_rect_left.transpose();
                        corrs
                            .iter()
                            .zip(&est.inliers)
                            .filter(|(_, &k)| k)
                            .map(|(c, _)| {
                                let p = q * c.p_cur;
                                [p.x, p.y, p.z]
                            })
                            .collect()
                    },
                };
                Ok((Some(est.motion), pe))
            }
            Err(Error::Estimation(msg)) => Ok((
                None,
                PoseEstimate::failed(TrackingStatus::Degenerate, nf, corrs.len(), msg),
            )),
            Err(e) => Err(e),
        }
    }

    /// Covariance of a rectified-frame motion's left perturbation → the physical camera's:
    /// Qᵀ exp(ξ) M Q = exp((Qᵀ v, Qᵀ ω)) Qᵀ M Q, so both halves rotate by Qᵀ. The motion's left
    /// perturbation is also the right perturbation of its inverse, the pose, by -ξ: same
    /// covariance.
    fn covariance_to_physical(&self, c: &Matrix6<f64>) -> Matrix6<f64> {
        let q = self.rect.r_rect_left;
        let mut a = Matrix6::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(&q.transpose());
        a.fixed_view_mut::<3, 3>(3, 3).copy_from(&q.transpose());
        a * c * a.transpose()
    }

    /// Rectified-frame motion → physical left camera: R = Qᵀ M Q, t = Qᵀ t_M (Q = r_rect_left).
    fn to_physical(&self, m: &Isometry3<f64>) -> Isometry3<f64> {
        let q = self.rect.r_rect_left;
        let r: Matrix3<f64> = m.rotation.to_rotation_matrix().into_inner();
        iso_from_rt(
            &(q.transpose() * r * q),
            &(q.transpose() * m.translation.vector),
        )
    }
}

/// Motion of the left camera between a reference and a current stereo pair.
pub fn estimate_pose(
    ref_left: &ImageView<'_>,
    ref_right: &ImageView<'_>,
    cur_left: &ImageView<'_>,
    cur_right: &ImageView<'_>,
    rig: &StereoRig,
    params: &Params,
) -> Result<PoseEstimate> {
    let mut fe = Frontend::new(rig, params)?;
    let mut a = FrameData::default();
    let mut b = FrameData::default();
    fe.process(ref_left, ref_right, &mut a)?;
    fe.process(cur_left, cur_right, &mut b)?;
    Ok(fe.estimate(&a, &b, None, None)?.1)
}

/// Visual odometry over a sequence: keeps the previous frame's features and 3-D points and
/// chains each frame's motion into the trajectory of the left camera (`T_0_i`).
#[derive(Debug, Clone)]
pub struct StereoOdometry {
    frontend: Frontend,
    reference: Option<FrameData>,
    spare: FrameData,
    /// Last good motion in the rectified frame (constant-velocity prediction).
    velocity: Option<Isometry3<f64>>,
    trajectory: Vec<Pose>,
    statuses: Vec<TrackingStatus>,
    /// Pose given to the next first frame (set by `resume_from`).
    origin: Option<Pose>,
    /// Trajectory index of the reference (key) frame.
    keyframe: usize,
}

impl StereoOdometry {
    pub fn new(rig: &StereoRig, params: &Params) -> Result<Self> {
        Ok(Self {
            frontend: Frontend::new(rig, params)?,
            reference: None,
            spare: FrameData::default(),
            velocity: None,
            trajectory: Vec::new(),
            statuses: Vec::new(),
            origin: None,
            keyframe: 0,
        })
    }

    /// The rectified geometry the pipeline works in.
    pub fn geometry(&self) -> RectifiedStereo {
        self.frontend.geometry()
    }

    /// Processes the next stereo pair. Returns `None` for the first frame, else the motion from
    /// the previous frame. A frame that cannot be tracked yields an estimate with `ok() == false`;
    /// its pose is extrapolated at constant velocity, the odometry re-initialises on it and the
    /// run goes on. Errors are reserved for bad input (wrong image size, ...).
    pub fn process(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
    ) -> Result<Option<PoseEstimate>> {
        let mut cur = std::mem::take(&mut self.spare);
        let tracked = self.track_or_detect(left, right, &mut cur)?;
        let Some(reference) = self.reference.take() else {
            self.reference = Some(cur);
            // After a reset the trajectory continues from its last pose.
            let start = self
                .origin
                .take()
                .or(self.trajectory.last().copied())
                .unwrap_or_else(Pose::identity);
            self.trajectory.push(start);
            self.statuses.push(TrackingStatus::Ok);
            self.keyframe = self.trajectory.len() - 1;
            return Ok(None);
        };
        let (rect_motion, mut est) =
            self.frontend
                .estimate(&reference, &cur, self.velocity.as_ref(), tracked)?;
        let last = *self.trajectory.last().unwrap_or(&Pose::identity());
        let kf_pose = self.trajectory.get(self.keyframe).copied().unwrap_or(last);
        est.reference_frame = self.keyframe;
        let (pose, keep_keyframe) = match rect_motion {
            Some(m) => {
                self.velocity = Some(m);
                // Measured against the keyframe; below the flow threshold the keyframe stays.
                (
                    kf_pose.then(&est.motion.to_pose()),
                    est.mean_flow < self.frontend.params.keyframe.min_flow_px,
                )
            }
            // Lost: carry on at constant velocity so the path does not jump back, and
            // re-initialise on this frame.
            None => {
                let v = self
                    .velocity
                    .map_or(Isometry3::identity(), |v| self.frontend.to_physical(&v));
                (last.then(&Motion(v).to_pose()), false)
            }
        };
        if est.ok() {
            // Report the step from the previous frame, whatever the keyframe.
            est.motion = Pose(last.0.inverse() * pose.0).to_motion();
        }
        self.trajectory.push(pose);
        self.statuses.push(est.status);
        if keep_keyframe {
            self.spare = cur;
            self.reference = Some(reference);
        } else {
            self.spare = reference;
            self.reference = Some(cur);
            self.keyframe = self.trajectory.len() - 1;
        }
        Ok(Some(est))
    }

    /// Fills `cur` from the pair. With a reference, a motion prior and `temporal.track`, the
    /// reference features are tracked first and new corners fill the free buckets; the tracks'
    /// correspondences are returned. Otherwise (or when fewer than three times
    /// `motion.min_inliers` tracks survive) every corner is detected and stereo-matched anew.
    fn track_or_detect(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        cur: &mut FrameData,
    ) -> Result<Option<Vec<Correspondence>>> {
        let fe = &mut self.frontend;
        let (Some(reference), Some(prior), true) =
            (&self.reference, &self.velocity, fe.params.temporal.track)
        else {
            fe.process(left, right, cur)?;
            return Ok(None);
        };
        fe.prepare(left, right, cur)?;
        cur.feats.clear();
        cur.desc.clear();
        let corrs = fe.track(reference, cur, prior)?;
        let tracked = corrs.len() >= 3 * fe.params.motion.min_inliers;
        if !tracked {
            cur.feats.clear();
            cur.desc.clear();
        }
        fe.detect_and_match(cur)?;
        Ok(tracked.then_some(corrs))
    }

    /// Poses `T_0_i` of the left camera, one per processed frame.
    pub fn trajectory(&self) -> &[Pose] {
        &self.trajectory
    }

    /// Status of each processed frame (the first is `Ok`).
    pub fn statuses(&self) -> &[TrackingStatus] {
        &self.statuses
    }

    /// Restarts tracking with the next frame placed at `pose` (e.g. the last pose of an
    /// interrupted run).
    pub fn resume_from(&mut self, pose: Pose) {
        self.reset();
        self.origin = Some(pose);
    }

    /// Forgets the reference frame and velocity; the trajectory continues from its last pose.
    pub fn reset(&mut self) {
        self.reference = None;
        self.velocity = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::so3_exp;

    #[test]
    fn covariance_follows_the_motion_into_physical_axes() {
        // The paper's toed-in rig: the rectified frame is rotated against the physical camera.
        let fe = Frontend::new(&crate::synth::paper_rig(), &Params::paper_rig()).unwrap();
        assert!(rotation_angle(&fe.rect.r_rect_left) > 0.05);
        let m = iso_from_rt(
            &so3_exp(&Vector3::new(0.01, -0.05, 0.02)),
            &Vector3::new(0.3, -0.1, 2.0),
        );
        let mp = fe.to_physical(&m);
        // A small left perturbation of the rectified motion, mapped to the physical motion's
        // own left perturbation, must be the linear map the covariance uses.
        for i in 0..6 {
            let mut xi = nalgebra::Vector6::zeros();
            xi[i] = 1e-6;
            let dm = iso_from_rt(
                &so3_exp(&Vector3::new(xi[3], xi[4], xi[5])),
                &Vector3::new(xi[0], xi[1], xi[2]),
            );
            let d = fe.to_physical(&(dm * m)) * mp.inverse();
            let w = d.rotation.scaled_axis();
            let got = nalgebra::Vector6::new(
                d.translation.vector.x,
                d.translation.vector.y,
                d.translation.vector.z,
                w.x,
                w.y,
                w.z,
            );
            // The covariance of e_i e_iᵀ maps to (A e_i)(A e_i)ᵀ.
            let c = fe.covariance_to_physical(&(xi * xi.transpose()));
            assert!(
                (c - got * got.transpose()).norm() < 1e-15,
                "{i}: {c} vs {got}"
            );
        }
    }

    fn rotation_angle(r: &Matrix3<f64>) -> f64 {
        ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
    }
}
