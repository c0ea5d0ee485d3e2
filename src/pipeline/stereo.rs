//! Detection and stereo matching of one rectified pair: Harris corners (only in the buckets
//! the tracks leave free), NCC along the rows within the disparities the features around each
//! corner show (the tracks, or without tracks one seed corner per bucket matched first; a best
//! score on the border of that span is searched again over the whole range), then
//! Lucas-Kanade along the row for the sub-pixel disparity, triangulation (Z = f·b/d) and the
//! feature's descriptor.

use super::frontend::{FrameData, Frontend, StereoFeature, StereoScratch};
use crate::error::Result;
use crate::harris::{Buckets, Corner, HarrisDetector};
use crate::image::{GrayImage, ImageView};
use crate::lk::LkRefiner;
use crate::motion::StereoObs;
use crate::ncc::StereoMatcher;
use crate::par::Workers;
use crate::rectify::RectifiedStereo;
use crate::temporal::patch_descriptor;
use crate::triangulate::triangulate;

/// What the per-feature stereo step reads: the matcher and the rectified pair.
struct StereoCtx<'a> {
    g: RectifiedStereo,
    matcher: &'a StereoMatcher,
    pair: [&'a GrayImage; 2],
    left: ImageView<'a>,
    right: ImageView<'a>,
    radius: usize,
    min_score: f32,
    lk: crate::lk::LkParams,
    /// Disparities searched first (see [`StereoMatcher::match_point_in`]); `None`: all.
    range: Option<(usize, usize)>,
    /// The disparities around each corner, narrowing `range` further where known.
    local: Option<LocalDisparities<'a>>,
}

/// Corners a thread takes at a time when matching on the pool: a few tens of microseconds of
/// work, fine enough to even out the threads (a corner's cost varies with its search span),
/// coarse enough that taking a piece costs nothing.
const MATCH_BLOCK: usize = 8;

/// One thread's share of matching on the pool: its scratch, the features it matched, and the
/// pieces they came from (piece index, features), in the order it took them.
#[derive(Debug, Clone, Default)]
pub(super) struct MatchWorker {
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
pub(super) struct LocalDisparities<'a> {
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
    /// them are unknown, not the motion (the frame-wide span of [`Frontend::disparity_range`],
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

/// Harris corners of the rectified left image of the pair into `corners`: independent of the
/// tracks, so that it can run beside tracking.
pub(super) fn detect_prepared(
    harris: &mut HarrisDetector,
    corners: &mut Vec<Corner>,
    pool: Option<&Workers>,
    left: &GrayImage,
) -> Result<()> {
    harris.detect_into_in(pool, &left.view()?, corners);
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
    /// corner over the whole disparity range: seeded (see [`Frontend::match_detected`]), or,
    /// when `exhaustive`, each corner searched over all of it from the start.
    pub(super) fn redetect(&mut self, out: &mut FrameData, exhaustive: bool) -> Result<()> {
        out.feats.clear();
        out.desc.clear();
        self.detect_and_match(out, None, exhaustive)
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
        exhaustive: bool,
    ) -> Result<()> {
        detect_prepared(
            &mut self.harris,
            &mut self.corners,
            self.pool.as_deref(),
            &out.left,
        )?;
        self.match_detected(out, range, exhaustive)
    }

    /// Stereo-matches the corners [`detect_prepared`] found in `out`'s pair, as
    /// [`Frontend::detect_and_match`] does. Each corner is searched first at the disparities
    /// of the features around it (see [`LocalDisparities`]): the tracks already in `out`, or,
    /// without tracks and unless `exhaustive`, seeds: the first corner of every bucket,
    /// matched first over `range`.
    pub(super) fn match_detected(
        &mut self,
        out: &mut FrameData,
        range: Option<(usize, usize)>,
        exhaustive: bool,
    ) -> Result<()> {
        let g = self.rect.geometry;
        let buckets = self.buckets();
        let narrow = buckets.len() > 1 && self.params.stereo.local_ranges;
        // Whether `disp_cells` holds this pair's features (the tracks now, or the seeds below).
        let mut cells_filled = false;
        let mut seeds = 0;
        if !out.feats.is_empty() {
            self.drop_occupied(&out.feats);
            if narrow && range.is_some() {
                LocalDisparities::fill(&buckets, &out.feats, &mut self.disp_cells);
                cells_filled = true;
            }
        } else if narrow && !exhaustive {
            seeds = self.seeds_first(&buckets);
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
            g,
            matcher: &self.stereo,
            pair: [left, right],
            left: lv,
            right: rv,
            radius: self.params.temporal.radius,
            min_score: self.params.stereo.min_score,
            lk: self.params.lk,
            range,
            local: None,
        };
        let pool = self.pool.as_deref();
        let pad = self.params.stereo.radius as f32;
        if seeds > 0 {
            let first = feats.len();
            ctx.match_all(
                &self.corners[..seeds],
                &mut self.scratch,
                &mut self.match_workers,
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
            &self.corners[seeds..],
            &mut self.scratch,
            &mut self.match_workers,
            pool,
            feats,
            desc,
        );
        Ok(())
    }

    /// Moves the first corner of every bucket to the front of `self.corners` (the rest keep
    /// their order) and returns how many there are.
    fn seeds_first(&mut self, buckets: &Buckets) -> usize {
        // `bucket_new` as scratch: 1 for the buckets that have their seed.
        let seen = &mut self.bucket_new;
        seen.clear();
        seen.resize(buckets.len(), 0);
        let rest = &mut self.corners_rest;
        rest.clear();
        let mut n = 0;
        for i in 0..self.corners.len() {
            let c = self.corners[i];
            let b = buckets.of(c.x, c.y);
            if seen[b] == 0 {
                seen[b] = 1;
                self.corners[n] = c;
                n += 1;
            } else {
                rest.push(c);
            }
        }
        self.corners.truncate(n);
        self.corners.extend_from_slice(rest);
        n
    }

    /// Removes from `self.corners` those whose bucket the tracks already fill, or that lie
    /// within the NMS radius of a track (the same corner, already followed).
    pub(super) fn drop_occupied(&mut self, tracks: &[StereoFeature]) {
        let hp = self.params.harris;
        let g = self.rect.geometry;
        let near = hp.nms_radius.max(1) as f32;
        let bucket = self.buckets();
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
            if bucket.enabled() && (counts[b] >= hp.max_per_bucket || added[b] >= new_cap) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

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

    #[test]
    fn seeds_are_the_first_corner_of_each_bucket() {
        let rig = crate::scenarios::car(1).rig;
        let mut fe = Frontend::new(&rig, &Params::default()).unwrap();
        let buckets = Buckets::new(10, 100, 100);
        let corner = |x: f32, y: f32| Corner {
            x,
            y,
            ix: x as u32,
            iy: y as u32,
            response: 1.0,
        };
        let xs = [(1.0, 1.0), (2.0, 2.0), (15.0, 1.0), (3.0, 3.0), (16.0, 2.0)];
        fe.corners = xs.iter().map(|&(x, y)| corner(x, y)).collect();
        assert_eq!(fe.seeds_first(&buckets), 2);
        let order: Vec<_> = fe.corners.iter().map(|c| (c.x, c.y)).collect();
        assert_eq!(
            order,
            [(1.0, 1.0), (15.0, 1.0), (2.0, 2.0), (3.0, 3.0), (16.0, 2.0)]
        );
    }

    /// Disparity errors (px) of `feats` against the rendered truth of scenario `name`'s first
    /// pair: the distance of each feature's disparity from the span of true disparities across
    /// its matching patch (rays through a 5x5 grid over it traced into the scene), so that a
    /// corner on an occluding edge may take either side's depth.
    fn disparity_errors(name: &str, fe: &Frontend, feats: &[StereoFeature]) -> Vec<f64> {
        let (scene, t_s_l) = crate::scenarios::first_frame_truth(name).unwrap();
        let g = fe.rect.geometry;
        let r = fe.params.stereo.radius as f64;
        let r_l_rect =
            t_s_l.rotation.to_rotation_matrix().into_inner() * fe.rect.r_rect_left.transpose();
        feats
            .iter()
            .map(|f| {
                let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
                for j in 0..25 {
                    let (u, v) = (
                        f.obs.u + r * ((j % 5) as f64 / 2.0 - 1.0),
                        f.obs.v + r * ((j / 5) as f64 / 2.0 - 1.0),
                    );
                    let ray_rect =
                        nalgebra::Vector3::new((u - g.cx) / g.fx, (v - g.cy) / g.fy, 1.0);
                    let ray = r_l_rect * ray_rect;
                    let t = scene.distance(&t_s_l.translation.vector, &ray);
                    // t along a ray with unit rectified z: the rectified depth itself.
                    let d = g.disparity_at(t);
                    (lo, hi) = (lo.min(d), hi.max(d));
                }
                let d = f.obs.u - f.obs.ur;
                (lo - d).max(d - hi).max(0.0)
            })
            .collect()
    }

    /// Seeded matching against every corner searched over the whole range, on the first
    /// pair of each rendered rig, both against the rendered truth. Measured (features, of
    /// them more than 3 px from the truth):
    ///
    /// | rig | exhaustive | seeded | same corner, other disparity |
    /// | --- | --- | --- | --- |
    /// | paper | 276, 43 | 303, 48 | 0 |
    /// | car | 510, 2 | 512, 1 | 1: exhaustive 69 px off, seeded 0.5 |
    /// | handheld | 528, 1 | 572, 0 | 1: exhaustive 68 px off, seeded 0.1 |
    /// | wide | 309, 6 | 333, 7 | 0 |
    ///
    /// A narrower span lets the uniqueness test pass where a far repeat of the texture failed
    /// it, hence the extra features; they are as often right as the rest. (The paper rig's
    /// misses are near-field gravel: its disparity changes by about 1 px a row there, so a
    /// square patch is sheared by some 10 px between the two images.)
    #[test]
    fn seeded_matching_agrees_with_the_exhaustive_search() {
        for (name, seq) in [
            ("paper", crate::scenarios::paper_rover(1)),
            ("car", crate::scenarios::car(1)),
            ("handheld", crate::scenarios::handheld(1)),
            ("wide", crate::scenarios::wide_baseline(1)),
        ] {
            let mut fe = Frontend::new(&seq.rig, &Params::default()).unwrap();
            let (l, r) = (seq.left[0].view().unwrap(), seq.right[0].view().unwrap());
            let mut out = FrameData::default();
            fe.prepare(&l, &r, &mut out).unwrap();
            fe.redetect(&mut out, true).unwrap();
            let all = out.feats.clone();
            fe.redetect(&mut out, false).unwrap();
            let seeded = out.feats.clone();
            let key = |f: &StereoFeature| (f.obs.u as i64, f.obs.v as i64);
            let mut both = 0;
            for f in &seeded {
                let Some(e) = all.iter().find(|e| key(e) == key(f)) else {
                    continue;
                };
                both += 1;
                if (e.obs.ur - f.obs.ur).abs() > 1e-3 {
                    let err = disparity_errors(name, &fe, &[*e, *f]);
                    assert!(err[1] <= err[0].min(3.0), "{name} at {:?}: {err:?}", key(f));
                }
            }
            let gross = |v: &[StereoFeature]| {
                let e = disparity_errors(name, &fe, v);
                e.iter().filter(|&&e| e > 3.0).count() as f64 / e.len() as f64
            };
            let (g_all, g_seeded) = (gross(&all), gross(&seeded));
            eprintln!(
                "{name}: exhaustive {} ({:.1} % off), seeded {} ({:.1} % off), {both} in both",
                all.len(),
                100.0 * g_all,
                seeded.len(),
                100.0 * g_seeded
            );
            assert!(all.len() >= 250, "{name}: {}", all.len());
            assert!(seeded.len() >= all.len(), "{name}: {}", seeded.len());
            assert!(
                both * 100 >= all.len() * 99,
                "{name}: {both} of {}",
                all.len()
            );
            assert!(g_seeded <= g_all + 0.01, "{name}: {g_seeded} vs {g_all}");
        }
    }
}
