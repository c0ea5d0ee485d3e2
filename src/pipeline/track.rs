//! Temporal correspondences, from the reference frame's features into the current pair:
//! Lucas-Kanade tracking from the position the constant-velocity prior predicts, or, without
//! a prior (or with too few surviving tracks), descriptor matching in a search window. Every
//! correspondence is refined to sub-pixel in both current images and passes the circular
//! check (reference right -> current right).

use nalgebra::Isometry3;

use super::frame::{FrameData, StereoFeature};
use super::stereo::{anchored_feature, StereoScratch};
use crate::base::error::Result;
use crate::base::image::{sample_scaled_patch, GrayImage, ImageView};
use crate::base::par::Workers;
use crate::features::harris::downsample2_into;
use crate::features::harris::Buckets;
use crate::features::lk::{LkParams, LkRefiner};
use crate::features::temporal::{
    match_descriptors_in, normalise_descriptor, GridIndex, TemporalParams,
};
use crate::geometry::triangulate::{project_stereo, triangulate};
use crate::geometry::{Correspondence, RectifiedStereo, StereoObs};

/// The largest growth a patch is fitted under when tracking coarse to fine (twice that of one
/// half-resolution level); 2 otherwise.
const MAX_GROWTH: f64 = 2.8;

/// The images of a correspondence, [reference left, reference right, current left, current
/// right], at half and quarter resolution ([`downsample2_into`]): the levels Lucas-Kanade
/// fits a patch on before full resolution, across a large growth or from a rough motion.
#[derive(Debug, Clone, Default)]
struct Coarse {
    levels: [[GrayImage; 4]; 2],
}

/// Views of [`Coarse`]: `[half, quarter]`, each in the order of the four images.
type CoarseViews<'a> = [[ImageView<'a>; 4]; 2];

impl Coarse {
    fn fill(&mut self, imgs: [&GrayImage; 4]) -> Result<()> {
        let [half, quarter] = &mut self.levels;
        for ((img, h), q) in imgs.iter().zip(half.iter_mut()).zip(quarter.iter_mut()) {
            downsample2_into(&img.view()?, h);
            downsample2_into(&h.view()?, q);
        }
        Ok(())
    }

    /// The views when `filled`.
    fn views(&self, filled: bool) -> Result<Option<CoarseViews<'_>>> {
        if !filled {
            return Ok(None);
        }
        fn v(l: &[GrayImage; 4]) -> Result<[ImageView<'_>; 4]> {
            Ok([l[0].view()?, l[1].view()?, l[2].view()?, l[3].view()?])
        }
        Ok(Some([v(&self.levels[0])?, v(&self.levels[1])?]))
    }
}

/// Sub-pixel correspondence of the reference feature `rf` in the current pair, `imgs` =
/// [reference left, reference right, current left, current right]: Lucas-Kanade from `init`
/// (u, v, disparity) in the current left image, then along the row in the current right image,
/// then the circular check (reference right → current right must land where the stereo step
/// did). `scale` warps the reference patches by the predicted growth Z_ref / Z_cur; with
/// `affine` the reference patches are fitted under a free affine warp started from that zoom
/// ([`LkRefiner::refine_affine`]). With `coarse` (the images' coarse levels) every other
/// patch is fitted coarse to fine ([`LkRefiner::refine_pyramid`]): the start is a rough
/// motion's prediction.
#[allow(clippy::too_many_arguments)]
fn refine_correspondence(
    lk: &mut LkRefiner,
    g: &RectifiedStereo,
    tp: &TemporalParams,
    rf: &StereoFeature,
    (u0, v0, d0): (f32, f32, f32),
    scale: f32,
    affine: bool,
    imgs: &[ImageView<'_>; 4],
    coarse: Option<&CoarseViews<'_>>,
) -> Option<Correspondence> {
    let [_, _, cl, cr] = imgs;
    let (ru, rv, rur) = (rf.obs.u as f32, rf.obs.v as f32, rf.obs.ur as f32);
    let coarse = coarse.filter(|_| !affine);
    let scale = if coarse.is_some() {
        scale
    } else {
        scale.min(2.0)
    };
    // `side` 0: reference left into current left; 1: reference right into current right.
    let across = |lk: &mut LkRefiner, side: usize, ax, bx, by| {
        let (a, b) = (&imgs[side], &imgs[side + 2]);
        match coarse {
            _ if affine => lk.refine_affine(a, ax, rv, scale, b, bx, by),
            Some([h, q]) => {
                let (al, bl) = ([*a, h[side], q[side]], [*b, h[side + 2], q[side + 2]]);
                lk.refine_pyramid(&al, ax, rv, scale, &bl, bx, by)
            }
            None => lk.refine_scaled(a, ax, rv, scale, b, bx, by, false),
        }
    };
    let a = across(lk, 0, ru, u0, v0)?;
    if a.zncc < tp.min_score {
        return None;
    }
    let b = lk.refine(cl, a.x, a.y, cr, a.x - d0, a.y, true)?;
    if b.zncc < tp.min_score {
        return None;
    }
    if tp.circular_tolerance >= 0.0 {
        let c = across(lk, 1, rur, b.x, a.y)?;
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
    tp: TemporalParams,
    prior: &'a Isometry3<f64>,
    /// [reference left, reference right, current left, current right]
    imgs: [ImageView<'a>; 4],
    /// The four images at half and quarter resolution when the prior is a rough motion:
    /// each feature is then tracked coarse to fine ([`LkRefiner::refine_pyramid`]).
    coarse: Option<CoarseViews<'a>>,
    stereo_min_score: f32,
    lk: LkParams,
}

impl TrackCtx<'_> {
    /// Where the prior puts `rf` in the current pair, (u, v, disparity), and the predicted
    /// growth of its patch, Z_ref / Z_cur (1 without `scale_aware`); `None` out of view.
    #[inline]
    fn predict(&self, rf: &StereoFeature) -> Option<((f32, f32, f32), f32)> {
        let q = self.prior.transform_point(&rf.p.into()).coords;
        let pr = project_stereo(&self.g, &q)?;
        let scale = if self.tp.scale_aware && q.z > 0.0 {
            (rf.p.z / q.z).clamp(0.5, MAX_GROWTH) as f32
        } else {
            1.0
        };
        Some(((pr[0] as f32, pr[1] as f32, (pr[0] - pr[2]) as f32), scale))
    }

    /// Follows each of `feats` from its predicted position (see [`Track::track`]).
    fn track_chunk(&self, feats: &[StereoFeature], s: &mut StereoScratch, out: &mut TrackChunk) {
        let (g, tp, r) = (&self.g, &self.tp, self.tp.radius);
        s.desc.resize((2 * r + 1) * (2 * r + 1), 0.0);
        let lk_track = s.lk_track.get_or_insert_with(|| {
            LkRefiner::new(LkParams {
                max_shift: tp.track_max_shift,
                ..self.lk
            })
        });
        let lk = s.lk.get_or_insert_with(|| LkRefiner::new(self.lk));
        for rf in feats {
            let Some((init, scale)) = self.predict(rf) else {
                continue;
            };
            let Some(c) = refine_correspondence(
                lk_track,
                g,
                tp,
                rf,
                init,
                scale,
                false,
                &self.imgs,
                self.coarse.as_ref(),
            ) else {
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

impl TrackCtx<'_> {
    /// Follows the features `ids` of the reference from their predicted positions, as
    /// [`TrackCtx::track_chunk`] does, without continuing them: the correspondences only,
    /// each with the index of its reference feature.
    fn observe_chunk(
        &self,
        feats: &[StereoFeature],
        ids: &[u32],
        affine: bool,
        s: &mut StereoScratch,
    ) -> Vec<(u32, Correspondence)> {
        let (g, tp) = (&self.g, &self.tp);
        let lk_track = s.lk_track.get_or_insert_with(|| {
            LkRefiner::new(LkParams {
                max_shift: tp.track_max_shift,
                ..self.lk
            })
        });
        let mut out = Vec::with_capacity(ids.len());
        for &id in ids {
            let Some(rf) = feats.get(id as usize) else {
                continue;
            };
            let Some((init, scale)) = self.predict(rf) else {
                continue;
            };
            if let Some(c) = refine_correspondence(
                lk_track,
                g,
                tp,
                rf,
                init,
                scale,
                affine,
                &self.imgs,
                self.coarse.as_ref(),
            ) {
                out.push((id, c));
            }
        }
        out
    }
}

/// Chunk length for splitting `n` features over `pool`: at least 16 features a chunk
/// ([`Workers::chunk_len`]).
fn par_chunk_len(n: usize, pool: &Workers) -> usize {
    pool.chunk_len(n, 16)
}

/// Temporal correspondences, with the refiners and scratch of each thread.
#[derive(Debug, Clone)]
pub(super) struct Track {
    params: TemporalParams,
    lk_params: LkParams,
    /// `stereo.min_score`, for the stereo match of a track's new anchor.
    stereo_min_score: f32,
    g: RectifiedStereo,
    buckets: Buckets,
    /// `harris.max_per_bucket`: tracks continued per bucket.
    max_per_bucket: usize,
    lk: LkRefiner,
    scratch: StereoScratch,
    /// One per chunk of the parallel steps (kept from frame to frame).
    chunk_scratch: Vec<StereoScratch>,
    /// Tracks continued per bucket (scratch).
    bucket_count: Vec<usize>,
    /// The current features' positions (scratch of descriptor matching).
    grid: GridIndex,
    /// The coarse levels of the images (scratch, filled when tracking is wide).
    coarse: Coarse,
}

impl Track {
    /// Works from now on in `g` (the same pair with another disparity offset).
    pub(super) fn set_geometry(&mut self, g: RectifiedStereo) {
        self.g = g;
    }

    pub(super) fn new(
        params: TemporalParams,
        lk_params: LkParams,
        stereo_min_score: f32,
        g: RectifiedStereo,
        buckets: Buckets,
        max_per_bucket: usize,
    ) -> Self {
        Self {
            params,
            lk_params,
            stereo_min_score,
            g,
            buckets,
            max_per_bucket,
            lk: LkRefiner::new(lk_params),
            scratch: StereoScratch::default(),
            chunk_scratch: Vec::new(),
            bucket_count: Vec::new(),
            grid: GridIndex::default(),
            coarse: Coarse::default(),
        }
    }

    /// Fills `self.coarse` from `reference` and `[left, right]` when `wide`; whether it did.
    fn fill_coarse(
        &mut self,
        reference: &FrameData,
        [left, right]: [&GrayImage; 2],
        wide: bool,
    ) -> Result<bool> {
        if wide {
            self.coarse
                .fill([&reference.left, &reference.right, left, right])?;
        }
        Ok(wide)
    }

    /// What tracking `reference` into the pair `[left, right]` under `prior` reads.
    fn ctx<'a>(
        &self,
        reference: &'a FrameData,
        [left, right]: [&'a GrayImage; 2],
        prior: &'a Isometry3<f64>,
        coarse: Option<CoarseViews<'a>>,
    ) -> Result<TrackCtx<'a>> {
        Ok(TrackCtx {
            g: self.g,
            tp: self.params,
            prior,
            imgs: [
                reference.left.view()?,
                reference.right.view()?,
                left.view()?,
                right.view()?,
            ],
            coarse,
            stereo_min_score: self.stereo_min_score,
            lk: self.lk_params,
        })
    }

    /// Follows every reference feature into the prepared pair of `current`, starting from the
    /// position `prior` predicts: Lucas-Kanade in the left image, along the row in the right
    /// image from the predicted disparity, and the same circular check as matched features.
    /// The survivors become the first features of `current`; their correspondences are
    /// returned. With `wide`, `prior` is a rough motion and each feature is tracked coarse to
    /// fine ([`LkRefiner::refine_pyramid`]).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn track(
        &mut self,
        pool: Option<&Workers>,
        reference: &FrameData,
        [left, right]: [&GrayImage; 2],
        feats: &mut Vec<StereoFeature>,
        desc: &mut Vec<f32>,
        prior: &Isometry3<f64>,
        wide: bool,
    ) -> Result<Vec<Correspondence>> {
        let tp = self.params;
        let dim = (2 * tp.radius + 1) * (2 * tp.radius + 1);
        let filled = self.fill_coarse(reference, [left, right], wide)?;
        let coarse = self.coarse.views(filled)?;
        let ctx = self.ctx(reference, [left, right], prior, coarse)?;
        let chunks: Vec<TrackChunk> = match pool {
            None => {
                let mut out = TrackChunk::default();
                ctx.track_chunk(&reference.feats, &mut self.scratch, &mut out);
                vec![out]
            }
            // Chunks in parallel, merged in order below: identical to the sequential result.
            Some(pool) => {
                let chunk = par_chunk_len(reference.feats.len(), pool);
                pool.map_chunks(
                    &reference.feats,
                    chunk,
                    &mut self.chunk_scratch,
                    |fs, scratch| {
                        let mut out = TrackChunk::default();
                        ctx.track_chunk(fs, scratch, &mut out);
                        out
                    },
                )
            }
        };
        let bucket = self.buckets;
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
                if bucket.enabled() && self.bucket_count[b] >= self.max_per_bucket {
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

    /// Follows the reference features `ids` into the pair `[left, right]` from the positions
    /// `prior` predicts (the tracking of [`Track::track`], the same checks), without making
    /// them features of the pair: each correspondence with its reference feature's index, in
    /// the order of `ids` whatever the pool.
    pub(super) fn observe(
        &mut self,
        pool: Option<&Workers>,
        reference: &FrameData,
        ids: &[u32],
        [left, right]: [&GrayImage; 2],
        prior: &Isometry3<f64>,
        affine: bool,
    ) -> Result<Vec<(u32, Correspondence)>> {
        let ctx = self.ctx(reference, [left, right], prior, None)?;
        Ok(match pool {
            None => ctx.observe_chunk(&reference.feats, ids, affine, &mut self.scratch),
            Some(pool) => {
                let chunk = par_chunk_len(ids.len(), pool);
                pool.map_chunks(ids, chunk, &mut self.chunk_scratch, |ids, scratch| {
                    ctx.observe_chunk(&reference.feats, ids, affine, scratch)
                })
                .concat()
            }
        })
    }

    /// Temporal correspondences from `reference` into `current`: descriptor matching around
    /// where `prior` puts the reference's features (the same pixel without one), refined
    /// with the patch growth `scale_motion` predicts.
    pub(super) fn correspondences(
        &mut self,
        pool: Option<&Workers>,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
        scale_motion: Option<&Isometry3<f64>>,
    ) -> Result<Vec<Correspondence>> {
        let radius = if prior.is_some() {
            self.params.search_radius_predicted
        } else {
            self.params.search_radius
        };
        self.correspond(pool, reference, current, prior, scale_motion, radius, None)
    }

    /// The window of descriptor matching without a prior (px; `temporal.search_radius`).
    pub(super) fn search_radius(&self) -> Option<usize> {
        self.params.search_radius
    }

    /// Descriptor matching under a motion hypothesis `m` (no measured prior): each reference
    /// descriptor is re-sampled at the growth Z_ref / Z_cur that `m` predicts for its point, so
    /// that near points still match across a large step along the view, and searched in the
    /// window of no prior around where `m` puts it.
    pub(super) fn correspondences_under(
        &mut self,
        pool: Option<&Workers>,
        reference: &FrameData,
        current: &FrameData,
        m: &Isometry3<f64>,
    ) -> Result<Vec<Correspondence>> {
        let r = self.params.radius;
        let dim = (2 * r + 1) * (2 * r + 1);
        let left = reference.left.view()?;
        let mut desc = reference.desc.clone();
        let mut patch = Vec::with_capacity(dim);
        for (f, d) in reference.feats.iter().zip(desc.chunks_exact_mut(dim)) {
            let z = m.transform_point(&f.p.into()).z;
            if z <= 0.0 {
                continue;
            }
            let grow = (f.p.z / z).clamp(0.5, 2.0) as f32;
            // Offsets in the current image are `grow` times those in the reference; a patch
            // that leaves the image or is flat keeps the stored descriptor.
            let (u, v) = (f.obs.u as f32, f.obs.v as f32);
            if sample_scaled_patch(&left, u, v, r, 1.0 / grow, &mut patch)
                && patch.len() == d.len()
                && normalise_descriptor(&mut patch)
            {
                d.copy_from_slice(&patch);
            }
        }
        let radius = self.params.search_radius;
        self.correspond(
            pool,
            reference,
            current,
            Some(m),
            Some(m),
            radius,
            Some(&desc),
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn correspond(
        &mut self,
        pool: Option<&Workers>,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
        scale_motion: Option<&Isometry3<f64>>,
        radius: Option<usize>,
        ref_desc: Option<&[f32]>,
    ) -> Result<Vec<Correspondence>> {
        let g = self.g;
        let tp = self.params;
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
        // Resolved from the geometry (`Params::resolve`): always set here.
        let radius = radius.unwrap_or(g.width) as f32;
        let matches = match_descriptors_in(
            pool,
            ref_desc.unwrap_or(&reference.desc),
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
        let refine = |ms: &[(usize, usize, f32)], lk: &mut LkRefiner| -> Vec<Correspondence> {
            let mut corrs = Vec::with_capacity(ms.len());
            for &(i, j, _) in ms {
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
                if let Some(c) =
                    refine_correspondence(lk, &g, &tp, rf, init, scale, false, &imgs, None)
                {
                    corrs.push(c);
                }
            }
            corrs
        };
        let corrs = match pool {
            None => refine(&matches, &mut self.lk),
            // Runs side by side, concatenated in order: the same list as in one pass.
            Some(p) => {
                let lkp = self.lk_params;
                let chunk = par_chunk_len(matches.len(), p);
                p.map_chunks(&matches, chunk, &mut self.chunk_scratch, |ms, s| {
                    refine(ms, s.lk.get_or_insert_with(|| LkRefiner::new(lkp)))
                })
                .concat()
            }
        };
        Ok(corrs)
    }
}
