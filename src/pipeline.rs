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
    /// What the per-frame self-check of `StereoOdometry` found (all false for
    /// `estimate_pose`, which has no sequence to compare with).
    pub check: SelfCheck,
}

/// The self-check's findings for one frame (see `CheckParams`): which checks the first
/// measurement failed, whether the frame was measured again with the full search, and
/// whether the check rejected it in the end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub struct SelfCheck {
    /// Fewer inliers than `check.min_inlier_fraction` of the recent median.
    pub weak_inliers: bool,
    /// Inlier ratio below `check.min_ratio_fraction` of the recent median.
    pub weak_ratio: bool,
    /// The motion's change from the constant-velocity prediction exceeds the gate.
    pub prediction: bool,
    /// The first measurement failed outright (too few features, matches or inliers).
    pub first_failed: bool,
    /// The frame was measured again: corners re-detected, the whole disparity range,
    /// descriptor matching without the prior.
    pub retried: bool,
    /// The check rejected the frame (status `degenerate` although a motion was found).
    pub rejected: bool,
}

impl SelfCheck {
    /// Whether any check fired on the first measurement.
    pub fn fired(&self) -> bool {
        self.weak_inliers || self.weak_ratio || self.prediction || self.first_failed
    }
}

/// How often each self-check fired over a run: [`CheckCounts::add`] each frame's
/// [`SelfCheck`]; `Display` gives the line `stereovo run` prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub struct CheckCounts {
    /// Frames on which any check fired.
    pub fired: usize,
    pub weak_inliers: usize,
    pub weak_ratio: usize,
    pub prediction: usize,
    pub first_failed: usize,
    pub retried: usize,
    pub rejected: usize,
}

impl CheckCounts {
    /// Counts one frame's findings.
    pub fn add(&mut self, c: &SelfCheck) {
        self.fired += c.fired() as usize;
        self.weak_inliers += c.weak_inliers as usize;
        self.weak_ratio += c.weak_ratio as usize;
        self.prediction += c.prediction as usize;
        self.first_failed += c.first_failed as usize;
        self.retried += c.retried as usize;
        self.rejected += c.rejected as usize;
    }
}

impl std::fmt::Display for CheckCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "self-check: re-matched {} frames (weak inliers {}, inlier ratio {}, prediction {}, \
             first measurement failed {}), rejected {}",
            self.retried,
            self.weak_inliers,
            self.weak_ratio,
            self.prediction,
            self.first_failed,
            self.rejected
        )
    }
}

impl PoseEstimate {
    pub fn ok(&self) -> bool {
        self.status == TrackingStatus::Ok
    }
    /// Inliers per temporal match (0 without matches).
    pub fn inlier_ratio(&self) -> f64 {
        self.num_inliers as f64 / self.num_matches.max(1) as f64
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
            check: SelfCheck::default(),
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
    /// Disparities searched first (see [`StereoMatcher::match_point_in`]); `None`: all.
    range: Option<(usize, usize)>,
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
            let Some(m) = self
                .matcher
                .match_point_in(&mut s.matcher, x, y, self.range)
            else {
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
        let rect = Rectifier::new(rig)?;
        // Every pixel range the user left open follows from the rectified rig.
        let params = &params.resolve(&rect.geometry);
        Ok(Self {
            params: *params,
            rect,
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
        self.redetect(out)
    }

    /// Forgets the features of the prepared pair `out` and detects and stereo-matches every
    /// corner over the whole disparity range.
    fn redetect(&mut self, out: &mut FrameData) -> Result<()> {
        out.feats.clear();
        out.desc.clear();
        self.detect_and_match(out, None)
    }

    /// The disparities new corners are searched at first, from `feats` (the frame's tracks,
    /// or the reference frame's features): their span widened by half on either side plus
    /// the patch size, as a corner seen for the first time is most likely at a depth already
    /// seen nearby; a match on the border of the span is searched again over the whole range.
    /// `None` (search everything) with fewer than 20 features.
    fn disparity_range(&self, feats: &[StereoFeature]) -> Option<(usize, usize)> {
        if feats.len() < 20 {
            return None;
        }
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for f in feats {
            let d = f.obs.u - f.obs.ur;
            lo = lo.min(d);
            hi = hi.max(d);
        }
        let pad = (2 * self.params.stereo.radius + 1) as f64;
        Some((
            (lo / 1.5 - pad).max(0.0).floor() as usize,
            (hi * 1.5 + pad).ceil() as usize,
        ))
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
    fn detect_and_match(
        &mut self,
        out: &mut FrameData,
        range: Option<(usize, usize)>,
    ) -> Result<()> {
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
            range,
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
        let bs = hp.bucket_size_for(g.width, g.height);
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
        let bs = hp.bucket_size_for(ctx.g.width, ctx.g.height);
        let bucket = Buckets::new(bs, ctx.g.width, ctx.g.height);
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
                if bs > 0 && self.bucket_count[b] >= hp.max_per_bucket {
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
        // Resolved in `Frontend::new`: always set here.
        let radius = if prior.is_some() {
            tp.search_radius_predicted
        } else {
            tp.search_radius
        }
        .unwrap_or(g.width) as f32;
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
                    check: SelfCheck::default(),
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

    /// The checks of a run's first pair (`left`, `right` as given, `frame` prepared from
    /// them): [`Frontend::calibration_check`], then the hypothesis that the images are
    /// swapped. A toed-in rig warps each image by its own camera's rectification, so swapped
    /// inputs are not simply negative disparities (measured on the demo's rig: 35 % negative,
    /// rows within 0.3 px, but only 61 of 229 corners matched); they are recognised by
    /// fitting much better once the two are exchanged. Costs one more pair, once per run.
    fn first_pair_check(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        frame: &FrameData,
    ) -> Result<CalibrationHealth> {
        let given = self.calibration_check(frame)?;
        let mut exchanged = FrameData::default();
        self.process(right, left, &mut exchanged)?;
        // An error here says the exchanged order looks swapped: the given one is right.
        if let Ok(h) = self.calibration_check(&exchanged) {
            // Matched fractions, as the two orders sample different corners. Correct input
            // scores the other way round: as given 0.59, exchanged 0.27 on the demo's rig.
            let frac = |c: &CalibrationHealth| c.matches as f64 / c.sampled.max(1) as f64;
            if h.warning.is_none() && h.matches >= 20 && frac(&h) >= 1.5 * frac(&given) {
                return Err(Error::InvalidInput(format!(
                    "left and right look swapped: with the images exchanged {} of {} corners \
                     match on their rows, as given only {} of {}; swap the left and right images \
                     (--left and --right)",
                    h.matches, h.sampled, given.matches, given.sampled
                )));
            }
        }
        Ok(given)
    }

    /// Measures how well the calibration fits the pair last detected (`frame`, with
    /// `self.corners` and the matcher's images from it): up to 300 corners are matched over
    /// disparities of either sign, then refined in 2-D by Lucas-Kanade, which gives how far
    /// their rows disagree after rectification. Most disparities negative: the images are
    /// swapped, an error that says so.
    fn calibration_check(&mut self, frame: &FrameData) -> Result<CalibrationHealth> {
        let (lv, rv) = (frame.left.view()?, frame.right.view()?);
        let max_shift = self
            .params
            .stereo
            .max_disparity
            .unwrap_or(self.rect.geometry.width);
        let step = self.corners.len().div_ceil(300).max(1);
        let (mut pos, mut neg) = (0usize, 0usize);
        // (x, y, row offset) of each match refined in 2-D.
        let mut rows: Vec<(f32, f32, f64)> = Vec::new();
        let mut scratch = MatchScratch::default();
        let min_score = self.params.stereo.min_score;
        let sampled = self.corners.len().div_ceil(step);
        for c in self.corners.iter().step_by(step) {
            let (x, y) = (c.ix as usize, c.iy as usize);
            let Some(d) = self
                .stereo
                .signed_disparity_with(&mut scratch, x, y, max_shift)
            else {
                continue;
            };
            if d <= -0.5 {
                neg += 1;
                continue;
            }
            if d < 0.5 {
                continue;
            }
            pos += 1;
            let (xf, yf) = (x as f32, y as f32);
            if let Some(r) = self.lk.refine(&lv, xf, yf, &rv, xf - d, yf, false) {
                if r.zncc >= min_score {
                    rows.push((xf, yf, (r.y - yf) as f64));
                }
            }
        }
        let decided = pos + neg;
        if decided >= 20 && neg * 10 > decided * 6 {
            return Err(Error::InvalidInput(format!(
                "left and right look swapped: {neg} of {decided} stereo matches have negative \
                 disparity (the scene appears shifted right in the right image); swap the left \
                 and right images (--left and --right)"
            )));
        }
        let g = self.rect.geometry;
        // Median offset of the matches in a part of the image (None with fewer than 5).
        let part = |keep: &dyn Fn(&(f32, f32, f64)) -> bool| {
            let v: Vec<f64> = rows.iter().filter(|r| keep(r)).map(|r| r.2).collect();
            (v.len() >= 5).then_some(v).and_then(median)
        };
        let (cx, cy) = ((g.width as f32 - 1.0) / 2.0, (g.height as f32 - 1.0) / 2.0);
        let halves = [
            (part(&|r| r.0 < cx), part(&|r| r.0 >= cx)),
            (part(&|r| r.1 < cy), part(&|r| r.1 >= cy)),
        ];
        let spread = halves
            .iter()
            .filter_map(|h| match h {
                (Some(a), Some(b)) => Some((a - b).abs()),
                _ => None,
            })
            .fold(0.0, f64::max);
        let mut h = CalibrationHealth {
            row_offset_px: median(rows.iter().map(|r| r.2).collect()).unwrap_or(f64::NAN),
            row_spread_px: spread,
            negative_fraction: if decided > 0 {
                neg as f64 / decided as f64
            } else {
                f64::NAN
            },
            matches: rows.len(),
            sampled,
            warning: None,
        };
        h.warning = h.assess();
        Ok(h)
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

/// How well the calibration fits the images, measured on the first stereo pair of a run:
/// after rectification a point must lie on the same row in both images, at a positive
/// disparity.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct CalibrationHealth {
    /// Median vertical offset of the matches (right row minus left row, px).
    pub row_offset_px: f64,
    /// Largest difference of that median between the image's left and right halves, or its
    /// top and bottom halves (px): a rotation error between the cameras shows here.
    pub row_spread_px: f64,
    /// Fraction of the decided matches whose disparity is negative.
    pub negative_fraction: f64,
    /// Matches the row offset was measured on, of `sampled` corners.
    pub matches: usize,
    pub sampled: usize,
    /// Why the calibration looks wrong for these images; `None` when it fits.
    pub warning: Option<String>,
}

impl CalibrationHealth {
    /// Rows that disagree by more than this (px) mean the calibration does not fit.
    pub const MAX_ROW_ERROR_PX: f64 = 0.5;

    fn assess(&self) -> Option<String> {
        let lim = Self::MAX_ROW_ERROR_PX;
        if self.sampled >= 50 && self.matches * 10 < self.sampled {
            return Some(format!(
                "calibration does not fit these images: only {} of {} corners found a stereo \
                 match on their row (rows may disagree by more than 2 px: wrong calibration file, \
                 or images of another size or camera)",
                self.matches, self.sampled
            ));
        }
        if self.row_offset_px.abs() > lim || self.row_spread_px > lim {
            return Some(format!(
                "calibration does not fit these images: after rectification matched rows \
                 disagree by {:+.2} px (median of {} matches), by up to {:.2} px between image \
                 halves (limit {lim} px); check the calibration (rotation between the cameras, \
                 principal points) and that the images are the calibrated size",
                self.row_offset_px, self.matches, self.row_spread_px
            ));
        }
        None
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
    // Swapped images are an error, not a failed estimate.
    fe.first_pair_check(ref_left, ref_right, &a)?;
    fe.process(cur_left, cur_right, &mut b)?;
    Ok(fe.estimate(&a, &b, None, None)?.1)
}

/// A recent `ok` frame, as the self-check remembers it.
#[derive(Debug, Clone, Copy)]
struct CheckSample {
    inliers: usize,
    ratio: f64,
    /// Change of the motion from the prediction: translation (calibration units), rotation
    /// (rad); `None` without a prediction.
    change: Option<(f64, f64)>,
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
    /// Recent `ok` frames, oldest first (at most `check.history`).
    history: std::collections::VecDeque<CheckSample>,
    /// Measured on the first pair.
    health: Option<CalibrationHealth>,
    /// Frames skipped since the reference (`skip_frame`): the next measurement spans
    /// `skipped + 1` frame intervals.
    skipped: usize,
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
            history: Default::default(),
            health: None,
            skipped: 0,
        })
    }

    /// The rectified geometry the pipeline works in.
    pub fn geometry(&self) -> RectifiedStereo {
        self.frontend.geometry()
    }

    /// The parameters in use: the given ones with every pixel range derived from the rig
    /// (see [`Params::resolve`]).
    pub fn params(&self) -> &Params {
        &self.frontend.params
    }

    /// How well the calibration fits the images, measured on the first pair (`None` before
    /// it).
    pub fn calibration_health(&self) -> Option<&CalibrationHealth> {
        self.health.as_ref()
    }

    /// Processes the next stereo pair. Returns `None` for the first frame, else the motion from
    /// the previous frame. A frame that cannot be tracked yields an estimate with `ok() == false`;
    /// its pose is extrapolated at constant velocity, the odometry re-initialises on it and the
    /// run goes on. Errors are reserved for bad input (wrong image size, left and right
    /// swapped, ...).
    pub fn process(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
    ) -> Result<Option<PoseEstimate>> {
        let mut cur = std::mem::take(&mut self.spare);
        let span = std::mem::take(&mut self.skipped) + 1;
        // Over skipped frames the constant-velocity prior spans several intervals.
        let prior = match self.velocity {
            Some(v) if span > 1 => Some(power(&v, span as f64)),
            v => v,
        };
        let (tracked, narrowed) = self.track_or_detect(left, right, &mut cur, prior.as_ref())?;
        let Some(reference) = self.reference.take() else {
            if self.health.is_none() {
                self.health = Some(self.frontend.first_pair_check(left, right, &cur)?);
            }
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
        let (mut rect_motion, mut est) =
            self.frontend
                .estimate(&reference, &cur, prior.as_ref(), tracked)?;
        if self.frontend.params.check.enabled {
            (rect_motion, est) =
                self.self_check(&reference, &mut cur, prior, rect_motion, est, narrowed)?;
        }
        let last = *self.trajectory.last().unwrap_or(&Pose::identity());
        let kf_pose = self.trajectory.get(self.keyframe).copied().unwrap_or(last);
        est.reference_frame = self.keyframe;
        let (pose, keep_keyframe) = match rect_motion {
            Some(m) => {
                self.velocity = Some(if span > 1 {
                    power(&m, 1.0 / span as f64)
                } else {
                    m
                });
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

    /// The self-check (see `CheckParams`): judges the first measurement against the recent
    /// frames and the prediction; when it fails (or the first measurement failed on features
    /// found with narrowed searches) the frame is measured again with the full search, and
    /// that measurement is accepted only with the usual support and either agreement with
    /// the prediction, agreement with the first measurement, or strong support of its own.
    fn self_check(
        &mut self,
        reference: &FrameData,
        cur: &mut FrameData,
        prior: Option<Isometry3<f64>>,
        first_motion: Option<Isometry3<f64>>,
        first: PoseEstimate,
        narrowed: bool,
    ) -> Result<(Option<Isometry3<f64>>, PoseEstimate)> {
        let mut check = SelfCheck::default();
        match first_motion {
            Some(m) => {
                let j = self.judge(&first, &m, prior.as_ref());
                check.weak_inliers = j.weak_inliers;
                check.weak_ratio = j.weak_ratio;
                check.prediction = j.prediction;
                if !check.fired() {
                    self.remember(&first, j.change);
                    return Ok((first_motion, PoseEstimate { check, ..first }));
                }
            }
            None => {
                check.first_failed = true;
                // Nothing a full search could add: the first measurement was one.
                if !narrowed && prior.is_none() {
                    return Ok((None, PoseEstimate { check, ..first }));
                }
            }
        }
        check.retried = true;
        self.frontend.redetect(cur)?;
        let (second_motion, second) = self.frontend.estimate(reference, cur, None, None)?;
        let Some(m2) = second_motion else {
            let reason = match first_motion {
                Some(_) => format!(
                    "self-check: {}; the full re-match failed too: {}",
                    self.describe(&first, &check),
                    second.reason
                ),
                None => second.reason.clone(),
            };
            check.rejected = first_motion.is_some();
            return Ok((
                None,
                PoseEstimate {
                    reason,
                    check,
                    ..second
                },
            ));
        };
        let j = self.judge(&second, &m2, prior.as_ref());
        let agrees = first_motion.is_some_and(|m1| self.agree(&m1, &first, &m2, &second));
        let strong = first_motion.is_none() && j.strong;
        if !(j.weak_inliers || j.weak_ratio) && (!j.prediction || agrees || strong) {
            self.remember(&second, j.change);
            return Ok((second_motion, PoseEstimate { check, ..second }));
        }
        check.rejected = true;
        let reason = format!(
            "self-check: {}; the full re-match ({} inliers of {} matches) {}",
            self.describe(&first, &check),
            second.num_inliers,
            second.num_matches,
            if j.weak_inliers || j.weak_ratio {
                "has weak support too"
            } else {
                "disagrees with both the prediction and the first measurement"
            }
        );
        let failed = PoseEstimate::failed(
            TrackingStatus::Degenerate,
            second.num_features,
            second.num_matches,
            reason,
        );
        Ok((None, PoseEstimate { check, ..failed }))
    }

    /// What fired on the first measurement, in words with its numbers.
    fn describe(&self, e: &PoseEstimate, c: &SelfCheck) -> String {
        let (mi, mr) = self.recent_support();
        let mut parts = Vec::new();
        if c.first_failed {
            parts.push(format!("first measurement failed ({})", e.reason));
        }
        if c.weak_inliers {
            parts.push(format!(
                "{} inliers against a recent median of {mi:.0}",
                e.num_inliers
            ));
        }
        if c.weak_ratio {
            parts.push(format!(
                "inlier ratio {:.2} against a recent median of {mr:.2}",
                e.inlier_ratio()
            ));
        }
        if c.prediction {
            parts.push("motion far from the constant-velocity prediction".into());
        }
        parts.join(", ")
    }

    /// Medians of the recent frames' inlier counts and ratios (NaN without history).
    fn recent_support(&self) -> (f64, f64) {
        if self.history.is_empty() {
            return (f64::NAN, f64::NAN);
        }
        let inliers = median(self.history.iter().map(|h| h.inliers as f64).collect());
        let ratios = median(self.history.iter().map(|h| h.ratio).collect());
        (inliers.unwrap_or(f64::NAN), ratios.unwrap_or(f64::NAN))
    }

    /// Judges one measurement (`m` in the rectified frame) against the history and `prior`.
    fn judge(
        &self,
        e: &PoseEstimate,
        m: &Isometry3<f64>,
        prior: Option<&Isometry3<f64>>,
    ) -> Judgement {
        let c = self.frontend.params.check;
        let ratio = e.inlier_ratio();
        let mut j = Judgement::default();
        // Support needs a few frames to compare with.
        if self.history.len() >= 3 {
            let (mi, mr) = self.recent_support();
            j.weak_inliers = (e.num_inliers as f64) < c.min_inlier_fraction * mi;
            j.weak_ratio = ratio < c.min_ratio_fraction * mr;
            j.strong = e.num_inliers as f64 >= 2.0 * c.min_inlier_fraction * mi
                && ratio >= 0.5 * (1.0 + c.min_ratio_fraction) * mr;
        } else {
            j.strong = true;
        }
        if let Some(p) = prior {
            let (dt, dr) = motion_change(p, m);
            j.change = Some((dt, dr));
            let (var_t, var_r) = covariance_traces(e.covariance.as_ref());
            // RMS of the recent changes, translation and rotation.
            let (mut sq, mut n) = ((0.0, 0.0), 0usize);
            for (t, r) in self.history.iter().filter_map(|h| h.change) {
                sq = (sq.0 + t * t, sq.1 + r * r);
                n += 1;
            }
            let rms = |s: f64| if n == 0 { 0.0 } else { (s / n as f64).sqrt() };
            let b = self.frontend.rect.geometry.baseline;
            let step = p.translation.vector.norm();
            let proc_t = rms(sq.0)
                .max(c.min_step_change * step)
                .max(MIN_CHANGE_BASELINES * b);
            let proc_r = rms(sq.1).max(c.min_rotation_change_deg.to_radians());
            let sig_t = (var_t + proc_t * proc_t).sqrt();
            let sig_r = (var_r + proc_r * proc_r).sqrt();
            j.prediction = dt > c.prediction_gate * sig_t || dr > c.prediction_gate * sig_r;
        }
        j
    }

    /// Whether two measurements of the same motion agree within the gate (their covariances
    /// and the smallest always-allowed change).
    fn agree(
        &self,
        m1: &Isometry3<f64>,
        e1: &PoseEstimate,
        m2: &Isometry3<f64>,
        e2: &PoseEstimate,
    ) -> bool {
        let c = self.frontend.params.check;
        let (dt, dr) = motion_change(m1, m2);
        let (t1, r1) = covariance_traces(e1.covariance.as_ref());
        let (t2, r2) = covariance_traces(e2.covariance.as_ref());
        let step = m2.translation.vector.norm();
        let b = self.frontend.rect.geometry.baseline;
        dt <= c.prediction_gate * (t1 + t2).sqrt()
            + c.min_step_change * step
            + MIN_CHANGE_BASELINES * b
            && dr <= c.prediction_gate * (r1 + r2).sqrt() + c.min_rotation_change_deg.to_radians()
    }

    fn remember(&mut self, e: &PoseEstimate, change: Option<(f64, f64)>) {
        let n = self.frontend.params.check.history;
        self.history.push_back(CheckSample {
            inliers: e.num_inliers,
            ratio: e.inlier_ratio(),
            change,
        });
        while self.history.len() > n {
            self.history.pop_front();
        }
    }

    /// Fills `cur` from the pair. With a reference, a motion prior and `temporal.track`, the
    /// reference features are tracked first and new corners fill the free buckets; the tracks'
    /// correspondences are returned. Otherwise (or when fewer than three times
    /// `motion.min_inliers` tracks survive) every corner is detected and stereo-matched anew.
    /// New corners are searched first at the disparities the tracks (or, without tracking,
    /// the reference frame) show. The flag says whether anything was narrowed that way, so
    /// that a full search could find more.
    fn track_or_detect(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        cur: &mut FrameData,
        prior: Option<&Isometry3<f64>>,
    ) -> Result<(Option<Vec<Correspondence>>, bool)> {
        let fe = &mut self.frontend;
        let Some(reference) = &self.reference else {
            fe.process(left, right, cur)?;
            return Ok((None, false));
        };
        fe.prepare(left, right, cur)?;
        cur.feats.clear();
        cur.desc.clear();
        let (Some(prior), true) = (prior, fe.params.temporal.track) else {
            let range = fe.disparity_range(&reference.feats);
            fe.detect_and_match(cur, range)?;
            return Ok((None, range.is_some()));
        };
        let corrs = fe.track(reference, cur, prior)?;
        let tracked = corrs.len() >= 3 * fe.params.motion.min_inliers;
        if !tracked {
            cur.feats.clear();
            cur.desc.clear();
        }
        let range = if tracked {
            fe.disparity_range(&cur.feats)
        } else {
            fe.disparity_range(&reference.feats)
        };
        fe.detect_and_match(cur, range)?;
        Ok((tracked.then_some(corrs), true))
    }

    /// Poses `T_0_i` of the left camera, one per processed frame.
    pub fn trajectory(&self) -> &[Pose] {
        &self.trajectory
    }

    /// Status of each processed frame (the first is `Ok`).
    pub fn statuses(&self) -> &[TrackingStatus] {
        &self.statuses
    }

    /// Records a frame that could not be read (or was dropped) so that the trajectory keeps
    /// one pose per input frame: its pose is extrapolated at constant velocity, the frame is
    /// `lost`, and tracking re-initialises on the next pair.
    pub fn skip_frame(&mut self) {
        let last = *self.trajectory.last().unwrap_or(&Pose::identity());
        let pose = match (self.trajectory.is_empty(), self.velocity) {
            (true, _) => self.origin.take().unwrap_or(last),
            (false, Some(v)) => last.then(&Motion(self.frontend.to_physical(&v)).to_pose()),
            (false, None) => last,
        };
        self.trajectory.push(pose);
        self.statuses.push(TrackingStatus::Lost);
        // The next pair is measured against the same reference, over one more frame.
        if self.reference.is_some() {
            self.skipped += 1;
        }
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

/// A change of translation always allowed, in baselines (standing still, the step and its
/// 5 % are zero; the estimate's own noise is about this size).
const MIN_CHANGE_BASELINES: f64 = 2e-3;

/// What the self-check found on one measurement.
#[derive(Debug, Clone, Copy, Default)]
struct Judgement {
    weak_inliers: bool,
    weak_ratio: bool,
    prediction: bool,
    /// Support well above the weak limits (or no history to compare with).
    strong: bool,
    change: Option<(f64, f64)>,
}

/// `m` raised to the power `k` along its screw (rotation angle and translation scaled by `k`;
/// exact for the constant-velocity use here up to the screw's pitch).
fn power(m: &Isometry3<f64>, k: f64) -> Isometry3<f64> {
    let r = nalgebra::UnitQuaternion::from_scaled_axis(m.rotation.scaled_axis() * k);
    Isometry3::from_parts((m.translation.vector * k).into(), r)
}

/// The upper median of `v` (`None` when empty).
fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// Size of the difference of two motions: |translation| and rotation angle (rad) of
/// `b · a⁻¹`.
fn motion_change(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = b * a.inverse();
    (d.translation.vector.norm(), d.rotation.angle())
}

/// Traces of the translation and rotation blocks of a pose covariance (0 without one).
fn covariance_traces(c: Option<&Matrix6<f64>>) -> (f64, f64) {
    c.map_or((0.0, 0.0), |c| {
        (
            c[(0, 0)] + c[(1, 1)] + c[(2, 2)],
            c[(3, 3)] + c[(4, 4)] + c[(5, 5)],
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::so3_exp;

    #[test]
    fn covariance_follows_the_motion_into_physical_axes() {
        // The paper's toed-in rig: the rectified frame is rotated against the physical camera.
        let fe = Frontend::new(&crate::synth::paper_rig(), &Params::default()).unwrap();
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
