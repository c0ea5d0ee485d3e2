//! Stereo matching of the detected corners of one rectified pair (the paper's left-right
//! correlation along rows): NCC along the rows within the disparities the features around each
//! corner show (the tracks, or without tracks one seed corner per bucket matched first; a best
//! score on the border of that span is searched again over the whole range), then
//! Lucas-Kanade along the row for the sub-pixel disparity, triangulation (Z = f·b/d) and the
//! feature's descriptor.

use super::frame::{FrameData, StereoFeature};
use crate::base::error::Result;
use crate::base::image::{GrayImage, ImageView};
use crate::base::par::Workers;
use crate::features::harris::{Buckets, Corner};
use crate::features::lk::{LkParams, LkRefiner};
use crate::features::ncc::{MatchScratch, StereoMatcher, StereoParams};
use crate::features::temporal::patch_descriptor;
use crate::geometry::triangulate::triangulate;
use crate::geometry::{RectifiedStereo, StereoObs};

/// What the per-feature stereo step reads: the matcher and the rectified pair.
struct StereoCtx<'a> {
    g: RectifiedStereo,
    matcher: &'a StereoMatcher,
    pair: [&'a GrayImage; 2],
    left: ImageView<'a>,
    right: ImageView<'a>,
    radius: usize,
    min_score: f32,
    lk: LkParams,
    /// Disparities searched first (see [`StereoMatcher::match_point_in`]); `None`: all.
    range: Option<(usize, usize)>,
    /// The disparities around each corner, narrowing `range` further where known.
    local: Option<LocalDisparities<'a>>,
}

/// Scratch space of the per-feature stereo and tracking steps (one per thread).
#[derive(Debug, Clone, Default)]
pub(super) struct StereoScratch {
    pub(super) matcher: MatchScratch,
    pub(super) lk: Option<LkRefiner>,
    /// LK for tracks started from a predicted position (wider `max_shift`).
    pub(super) lk_track: Option<LkRefiner>,
    pub(super) desc: Vec<f32>,
}

/// Corners a thread takes at a time when matching on the pool: a few tens of microseconds of
/// work, fine enough to even out the threads (a corner's cost varies with its search span),
/// coarse enough that taking a piece costs nothing.
const MATCH_BLOCK: usize = 8;

/// One thread's share of matching on the pool: its scratch, the features it matched, and the
/// pieces they came from (piece index, features), in the order it took them.
#[derive(Debug, Clone, Default)]
struct MatchWorker {
    scratch: StereoScratch,
    feats: Vec<StereoFeature>,
    desc: Vec<f32>,
    pieces: Vec<(usize, usize)>,
    /// While merging: pieces and features already put back.
    merged: (usize, usize),
}

impl StereoCtx<'_> {
    /// [`StereoCtx::match_chunk`] over `corners`; on `pool` when given, the threads taking
    /// pieces of [`MATCH_BLOCK`] corners as they come free, the pieces' features put back in
    /// corner order (identical to the sequential result).
    fn match_all(
        &self,
        corners: &[Corner],
        scratch: &mut StereoScratch,
        workers: &mut Vec<MatchWorker>,
        pool: Option<&Workers>,
        feats: &mut Vec<StereoFeature>,
        desc: &mut Vec<f32>,
    ) {
        let Some(pool) = pool else {
            self.match_chunk(corners, scratch, feats, desc);
            return;
        };
        for w in workers.iter_mut() {
            w.feats.clear();
            w.desc.clear();
            w.pieces.clear();
            w.merged = (0, 0);
        }
        pool.for_each_block(corners, MATCH_BLOCK, workers, |i, cs, w| {
            let before = w.feats.len();
            self.match_chunk(cs, &mut w.scratch, &mut w.feats, &mut w.desc);
            w.pieces.push((i, w.feats.len() - before));
        });
        // Each thread's pieces are in increasing order: take the lowest next piece of any.
        let dim = (2 * self.radius + 1) * (2 * self.radius + 1);
        while let Some(w) = workers
            .iter_mut()
            .filter(|w| w.merged.0 < w.pieces.len())
            .min_by_key(|w| w.pieces[w.merged.0].0)
        {
            let ((next, first), n) = (w.merged, w.pieces[w.merged.0].1);
            feats.extend_from_slice(&w.feats[first..first + n]);
            desc.extend_from_slice(&w.desc[first * dim..(first + n) * dim]);
            w.merged = (next + 1, first + n);
        }
    }
}

/// The disparities of features already matched in this pair (the tracks, or seed corners),
/// per detection bucket: a new corner is most likely at a depth its neighbours show (a road's
/// disparity follows the row, a wall's is nearly constant), so it is searched first at the
/// span of the features in its bucket and the eight around it.
struct LocalDisparities<'a> {
    buckets: Buckets,
    /// (smallest, largest disparity, features) per bucket.
    cells: &'a [(f32, f32, u32)],
    /// Margin added to either side of the span (px): half a matching patch.
    pad: f32,
}

impl LocalDisparities<'_> {
    /// Fewest features around a corner for their span to be trusted.
    const MIN_FEATURES: u32 = 3;
    /// The span is widened by this factor on either side (and by `pad`): the neighbours'
    /// disparities are measured in this very pair, so only the scene's depth steps between
    /// them are unknown, not the motion (the frame-wide span of [`Stereo::disparity_range`],
    /// from the reference frame, is widened by half). A corner beyond it is still found: its
    /// best score lies on the border, and the whole range is searched then.
    const WIDEN: f32 = 1.25;

    /// Fills `cells` with the disparities of `feats` per bucket of `buckets`.
    fn fill(buckets: &Buckets, feats: &[StereoFeature], cells: &mut Vec<(f32, f32, u32)>) {
        cells.clear();
        cells.resize(buckets.len(), (f32::INFINITY, 0.0, 0));
        for f in feats {
            let c = &mut cells[buckets.of(f.obs.u as f32, f.obs.v as f32)];
            let d = (f.obs.u - f.obs.ur) as f32;
            *c = (c.0.min(d), c.1.max(d), c.2 + 1);
        }
    }

    /// The disparities to search first at (x, y): the span of the features in its bucket and
    /// the eight around it, widened by [`Self::WIDEN`] and `pad`, within `global`; `global`
    /// with fewer than [`Self::MIN_FEATURES`] features there.
    fn range_at(&self, x: f32, y: f32, global: (usize, usize)) -> (usize, usize) {
        let (bx, by) = self.buckets.cell_of(x, y);
        let (mut lo, mut hi, mut n) = (f32::INFINITY, 0.0f32, 0u32);
        for cy in by.saturating_sub(1)..(by + 2).min(self.buckets.rows()) {
            for cx in bx.saturating_sub(1)..(bx + 2).min(self.buckets.cols()) {
                let c = self.cells[cy * self.buckets.cols() + cx];
                (lo, hi, n) = (lo.min(c.0), hi.max(c.1), n + c.2);
            }
        }
        if n < Self::MIN_FEATURES {
            return global;
        }
        let l = ((lo / Self::WIDEN - self.pad).max(0.0).floor() as usize).max(global.0);
        let h = ((hi * Self::WIDEN + self.pad).ceil() as usize).min(global.1);
        if h < l + 2 {
            global
        } else {
            (l, h)
        }
    }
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
            // Without a frame-wide range the local one is clipped by the matcher's own.
            let range = match &self.local {
                Some(l) => Some(l.range_at(c.x, c.y, self.range.unwrap_or((0, usize::MAX)))),
                None => self.range,
            };
            let Some(m) = self
                .matcher
                .match_point_on(self.pair, &mut s.matcher, x, y, range)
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

/// Stereo matching of detected corners, with the matcher and its scratch, the per-thread
/// workers and the per-bucket disparities.
#[derive(Debug, Clone)]
pub(super) struct Stereo {
    matcher: StereoMatcher,
    params: StereoParams,
    lk: LkParams,
    /// Descriptor radius (`temporal.radius`).
    desc_radius: usize,
    g: RectifiedStereo,
    scratch: StereoScratch,
    /// One per thread of the parallel matching (kept from frame to frame).
    workers: Vec<MatchWorker>,
    /// The disparities of a pair's features per detection bucket (of [`LocalDisparities`]).
    disp_cells: Vec<(f32, f32, u32)>,
}

impl Stereo {
    /// Works from now on in `g` (the same pair with another disparity offset).
    pub(super) fn set_geometry(&mut self, g: RectifiedStereo) {
        self.g = g;
    }

    /// The stage for `params`, already validated by `Params::validate` and resolved for `g`.
    pub(super) fn new(
        params: StereoParams,
        lk: LkParams,
        desc_radius: usize,
        g: RectifiedStereo,
    ) -> Self {
        Self {
            matcher: StereoMatcher::with_valid(params),
            params,
            lk,
            desc_radius,
            g,
            scratch: StereoScratch::default(),
            workers: Vec::new(),
            disp_cells: Vec::new(),
        }
    }

    /// The row matcher (the calibration check searches with it too).
    pub(super) fn matcher(&self) -> &StereoMatcher {
        &self.matcher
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
        let pad = (2 * self.params.radius + 1) as f64;
        Some((
            (lo / 1.5 - pad).max(0.0).floor() as usize,
            (hi * 1.5 + pad).ceil() as usize,
        ))
    }

    /// Whether corners are searched first at the disparities of the features around them.
    pub(super) fn local_ranges(&self, buckets: &Buckets) -> bool {
        buckets.len() > 1 && self.params.local_ranges
    }

    /// Stereo-matches `corners` in `out`'s pair, appending to `out.feats`: the first `seeds`
    /// over `range` first, then the rest, each searched first at the disparities of the
    /// features around it (see [`LocalDisparities`]): the tracks already in `out` when
    /// `around_tracks`, else the seeds once matched.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn match_corners(
        &mut self,
        pool: Option<&Workers>,
        out: &mut FrameData,
        corners: &[Corner],
        seeds: usize,
        buckets: Buckets,
        range: Option<(usize, usize)>,
        around_tracks: bool,
    ) -> Result<()> {
        // Whether `disp_cells` holds this pair's features (the tracks now, or the seeds below).
        let mut cells_filled = false;
        if around_tracks {
            LocalDisparities::fill(&buckets, &out.feats, &mut self.disp_cells);
            cells_filled = true;
        }
        let FrameData {
            feats,
            desc,
            left,
            right,
        } = out;
        let (left, right) = (&*left, &*right);
        let (lv, rv) = (left.view()?, right.view()?);
        let mut ctx = StereoCtx {
            g: self.g,
            matcher: &self.matcher,
            pair: [left, right],
            left: lv,
            right: rv,
            radius: self.desc_radius,
            min_score: self.params.min_score,
            lk: self.lk,
            range,
            local: None,
        };
        let pad = self.params.radius as f32;
        if seeds > 0 {
            let first = feats.len();
            ctx.match_all(
                &corners[..seeds],
                &mut self.scratch,
                &mut self.workers,
                pool,
                feats,
                desc,
            );
            LocalDisparities::fill(&buckets, &feats[first..], &mut self.disp_cells);
            cells_filled = true;
        }
        if cells_filled {
            ctx.local = Some(LocalDisparities {
                buckets,
                cells: &self.disp_cells,
                pad,
            });
        }
        ctx.match_all(
            &corners[seeds..],
            &mut self.scratch,
            &mut self.workers,
            pool,
            feats,
            desc,
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feature(u: f64, v: f64, d: f64) -> StereoFeature {
        StereoFeature {
            obs: StereoObs { u, v, ur: u - d },
            p: nalgebra::Vector3::zeros(),
        }
    }

    #[test]
    fn local_range_is_the_neighbours_span_widened() {
        let buckets = Buckets::new(50, 500, 300);
        let mut cells = Vec::new();
        // Three features in bucket (2, 2) and its right neighbour, one far away in (8, 5).
        let feats = [
            feature(120.0, 120.0, 40.0),
            feature(130.0, 110.0, 48.0),
            feature(160.0, 140.0, 44.0),
            feature(420.0, 270.0, 2.0),
        ];
        LocalDisparities::fill(&buckets, &feats, &mut cells);
        let local = LocalDisparities {
            buckets,
            cells: &cells,
            pad: 5.0,
        };
        let global = (0, 300);
        // 40 / 1.25 - 5 = 27, 48 * 1.25 + 5 = 65.
        assert_eq!(local.range_at(110.0, 110.0, global), (27, 65));
        assert_eq!(local.range_at(110.0, 110.0, (30, 60)), (30, 60));
        // Two buckets away from all three: too few neighbours, the frame-wide range.
        assert_eq!(local.range_at(260.0, 120.0, global), global);
        assert_eq!(local.range_at(430.0, 280.0, global), global);
    }
}
