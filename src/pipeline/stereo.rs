//! Detection and stereo matching of one rectified pair: Harris corners (only in the buckets
//! the tracks leave free), NCC along the rows within the disparity span the frame's tracks
//! show (a best score on the span's border is searched again over the whole range), then
//! Lucas-Kanade along the row for the sub-pixel disparity, triangulation (Z = f·b/d) and the
//! feature's descriptor.

use rayon::prelude::*;

use super::frontend::{par_chunk_len, FrameData, Frontend, StereoFeature, StereoScratch};
use crate::error::Result;
use crate::harris::{Buckets, Corner, HarrisDetector};
use crate::image::{GrayImage, ImageView};
use crate::lk::LkRefiner;
use crate::motion::StereoObs;
use crate::ncc::StereoMatcher;
use crate::rectify::RectifiedStereo;
use crate::temporal::patch_descriptor;
use crate::triangulate::triangulate;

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

/// Harris corners of the rectified left image into `corners` and the matcher's set-up of the
/// pair: both independent of the tracks, so that they can run beside tracking.
pub(super) fn detect_prepared(
    harris: &mut HarrisDetector,
    stereo: &mut StereoMatcher,
    corners: &mut Vec<Corner>,
    pool: Option<&rayon::ThreadPool>,
    [left, right]: [&GrayImage; 2],
) -> Result<()> {
    let (lv, rv) = (left.view()?, right.view()?);
    match pool {
        // Detection and the matcher's copy of the pair are independent: overlap them.
        Some(pool) => pool.install(|| {
            rayon::join(
                || harris.detect_into_in(Some(pool), &lv, corners),
                || stereo.set_images(&lv, &rv),
            );
        }),
        None => {
            harris.detect_into(&lv, corners);
            stereo.set_images(&lv, &rv);
        }
    }
    Ok(())
}

/// A stereo feature anchored at the whole pixel `(x, y)` of the left image: Lucas-Kanade along
/// the row of the right image from `xr0`, ZNCC at least `min_score`, triangulated, and its
/// (2r+1)² descriptor written to `desc`.
#[allow(clippy::too_many_arguments)]
pub(super) fn anchored_feature(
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

impl Frontend {
    /// Forgets the features of the prepared pair `out` and detects and stereo-matches every
    /// corner over the whole disparity range.
    pub(super) fn redetect(&mut self, out: &mut FrameData) -> Result<()> {
        out.feats.clear();
        out.desc.clear();
        self.detect_and_match(out, None)
    }

    /// The disparities new corners are searched at first, from `feats` (the frame's tracks,
    /// or the reference frame's features): their span widened by half on either side plus
    /// the patch size, as a corner seen for the first time is most likely at a depth already
    /// seen nearby; a match on the border of the span is searched again over the whole range.
    /// `None` (search everything) with fewer than 20 features.
    pub(super) fn disparity_range(&self, feats: &[StereoFeature]) -> Option<(usize, usize)> {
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

    /// Detects corners in the prepared pair of `out` and stereo-matches them, appending to
    /// `out.feats`. Features already there (tracks) keep their buckets: corners in full buckets
    /// or within the NMS radius of a track are not matched again.
    pub(super) fn detect_and_match(
        &mut self,
        out: &mut FrameData,
        range: Option<(usize, usize)>,
    ) -> Result<()> {
        detect_prepared(
            &mut self.harris,
            &mut self.stereo,
            &mut self.corners,
            self.pool.as_deref(),
            [&out.left, &out.right],
        )?;
        self.match_detected(out, range)
    }

    /// Stereo-matches the corners [`detect_prepared`] found in `out`'s pair, as
    /// [`Frontend::detect_and_match`] does.
    pub(super) fn match_detected(
        &mut self,
        out: &mut FrameData,
        range: Option<(usize, usize)>,
    ) -> Result<()> {
        let (lv, rv) = (out.left.view()?, out.right.view()?);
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
    pub(super) fn drop_occupied(&mut self, tracks: &[StereoFeature]) {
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
}
