//! The scale-space stage: correspondences between two pairs without a motion prior, across a
//! change of scale. Each pair's multi-scale corners (`crate::features::scale_space`) are
//! stereo-matched on their own level (NCC along the row, the disparity range shrunk with the
//! level) and triangulated; the reference's and the current pair's are then matched by their
//! descriptors across levels: a corner at level l may match one at level l' within
//! `scale_space.max_level_step`, when the depth ratio of the two points agrees with the
//! growth the levels imply, Z_ref / Z_cur ≈ 2^((l' − l)/2) (within a factor √2), the best
//! beating the runner-up by `temporal.uniqueness_margin`, each the other's best.
//!
//! Across a step of metres along the view a near corner is detected again one or two levels
//! coarser, where single-scale Harris no longer repeats; the consensus of these matches is one
//! more rough motion for the self-check to track from (`SelfChecker::seeded`). The matches
//! are only as precise as their level, so they seed, and the tracking they start measures.
//! When too few of the reference's own features hold from any seed, the reference's
//! multi-scale features are followed from it too, each by Lucas-Kanade on the level where its
//! patch keeps its size ([`ScaleSpace::follow`]), and join the tracks as one measurement.

use nalgebra::Isometry3;

use super::frame::StereoFeature;
use crate::base::error::Result;
use crate::base::image::GrayImage;
use crate::features::harris::HarrisParams;
use crate::features::lk::{LkParams, LkRefiner};
use crate::features::ncc::{MatchScratch, StereoMatcher, StereoParams};
use crate::features::scale_space::{
    level_descriptor, level_scale, to_full, LevelCorner, Pyramid, ScaleSpaceDetector,
    ScaleSpaceParams,
};
use crate::features::temporal::TemporalParams;
use crate::geometry::triangulate::{project_stereo, triangulate};
use crate::geometry::{Correspondence, RectifiedStereo, StereoObs};

/// One pair's multi-scale stereo features: each feature's observation and point in
/// full-resolution pixels of the rectified pair, its level, and its descriptor on that level.
#[derive(Debug, Clone, Default)]
pub(super) struct ScaleFrame {
    feats: Vec<StereoFeature>,
    levels: Vec<usize>,
    desc: Vec<f32>,
}

impl ScaleFrame {
    /// The number of features.
    pub(super) fn len(&self) -> usize {
        self.feats.len()
    }
}

/// Largest mismatch, in levels (log base √2), between the growth two matched corners' levels
/// imply and their points' depth ratio: one level, so that a growth between two levels
/// matches either.
const MAX_GROWTH_MISMATCH: f64 = 1.0;

/// The stage: the detector, one row matcher per level, the pyramids and scratch.
#[derive(Debug, Clone)]
pub(super) struct ScaleSpace {
    params: ScaleSpaceParams,
    temporal: TemporalParams,
    g: RectifiedStereo,
    detector: ScaleSpaceDetector,
    matchers: Vec<StereoMatcher>,
    /// [reference left, reference right, current left, current right], as last described.
    pyramids: [Pyramid; 4],
    /// Lucas-Kanade for following features on their levels (`temporal.track_max_shift`).
    lk: LkRefiner,
    /// `stereo.min_score`.
    stereo_min_score: f32,
    corners: Vec<LevelCorner>,
    scratch: MatchScratch,
    /// The search half-window (full-resolution px) around a corner's own position.
    search_radius: f32,
}

impl ScaleSpace {
    /// The stage for the rectified pair `g`, with the resolved parameters of the single-scale
    /// stages (`harris`, `stereo` with its disparity range, `temporal` with its search window
    /// of no prior).
    pub(super) fn new(
        params: ScaleSpaceParams,
        harris: &HarrisParams,
        stereo: &StereoParams,
        temporal: &TemporalParams,
        lk: &LkParams,
        g: RectifiedStereo,
    ) -> Self {
        let n = params.levels;
        let matchers = (0..n)
            .map(|k| {
                let s = level_scale(k) as f64;
                StereoMatcher::with_valid(StereoParams {
                    max_disparity: stereo
                        .max_disparity
                        .map(|d| ((d as f64 / s).ceil() as usize).max(stereo.min_disparity + 3)),
                    local_ranges: false,
                    ..*stereo
                })
            })
            .collect();
        Self {
            params,
            temporal: *temporal,
            g,
            detector: ScaleSpaceDetector::new(harris, n),
            matchers,
            pyramids: Default::default(),
            lk: LkRefiner::new(LkParams {
                max_shift: temporal.track_max_shift,
                ..*lk
            }),
            stereo_min_score: stereo.min_score,
            corners: Vec::new(),
            scratch: MatchScratch::default(),
            search_radius: temporal.search_radius.unwrap_or(g.width) as f32,
        }
    }

    /// Works from now on in `g` (the same pair with another disparity offset).
    pub(super) fn set_geometry(&mut self, g: RectifiedStereo) {
        self.g = g;
    }

    /// The multi-scale stereo features of the rectified pair `[left, right]` into `out`; the
    /// pair's pyramids are kept as the reference's (`current` false) or the current pair's,
    /// for [`ScaleSpace::follow`].
    pub(super) fn describe(
        &mut self,
        [left, right]: [&GrayImage; 2],
        current: bool,
        out: &mut ScaleFrame,
    ) -> Result<()> {
        let n = self.params.levels;
        let [rl, rr, cl, cr] = &mut self.pyramids;
        let (pl, pr) = if current { (cl, cr) } else { (rl, rr) };
        pl.build(&left.view()?, n)?;
        pr.build(&right.view()?, n)?;
        self.corners.clear();
        self.detector.detect_into(pl, &mut self.corners)?;
        let r = self.temporal.radius;
        let dim = (2 * r + 1) * (2 * r + 1);
        out.feats.clear();
        out.levels.clear();
        out.desc.clear();
        let mut d = vec![0.0f32; dim];
        for c in &self.corners {
            let (k, (x, y)) = (c.level, (c.corner.ix as usize, c.corner.iy as usize));
            let (Some(m), Some(l), Some(rt)) =
                (self.matchers.get(k), pl.levels().get(k), pr.levels().get(k))
            else {
                continue;
            };
            let Some(rm) = m.match_point_on([l, rt], &mut self.scratch, x, y, None) else {
                continue;
            };
            if !level_descriptor(pl, c, r, &mut d) {
                continue;
            }
            let obs = StereoObs {
                u: to_full(x as f32, k) as f64,
                v: to_full(y as f32, k) as f64,
                ur: to_full(x as f32 - rm.disparity, k) as f64,
            };
            let Some(p) = triangulate(&self.g, obs.u, obs.v, obs.u - obs.ur) else {
                continue;
            };
            out.feats.push(StereoFeature { obs, p });
            out.levels.push(k);
            out.desc.extend_from_slice(&d);
        }
        Ok(())
    }

    /// The matches of `a`'s features (the reference) in `b` (see the module's text), as
    /// correspondences in full-resolution pixels.
    pub(super) fn correspondences(&self, a: &ScaleFrame, b: &ScaleFrame) -> Vec<Correspondence> {
        let tp = &self.temporal;
        let dim = (2 * tp.radius + 1) * (2 * tp.radius + 1);
        let max_step = self.params.max_level_step as i64;
        let r = self.search_radius as f64;
        // Best and runner-up score of each of a's features (with the index of the best), and
        // each of b's best (with its index in a).
        let mut best_a = vec![(f32::MIN, f32::MIN, usize::MAX); a.len()];
        let mut best_b = vec![(f32::MIN, usize::MAX); b.len()];
        for (i, (fa, &la)) in a.feats.iter().zip(&a.levels).enumerate() {
            let da = &a.desc[i * dim..(i + 1) * dim];
            for (j, (fb, &lb)) in b.feats.iter().zip(&b.levels).enumerate() {
                let step = lb as i64 - la as i64;
                if step.abs() > max_step
                    || (fb.obs.u - fa.obs.u).abs() > r
                    || (fb.obs.v - fa.obs.v).abs() > r
                {
                    continue;
                }
                // Levels are √2 apart: the growth in levels is 2·log2(Z_ref / Z_cur).
                let growth = 2.0 * (fa.p.z / fb.p.z).log2();
                if (growth - step as f64).abs() > MAX_GROWTH_MISMATCH {
                    continue;
                }
                let db = &b.desc[j * dim..(j + 1) * dim];
                let s: f32 = da.iter().zip(db).map(|(x, y)| x * y).sum();
                let ba = &mut best_a[i];
                if s > ba.0 {
                    // The runner-up is another point, not the best one's neighbour on the
                    // next level: a corner seen on two levels is one candidate.
                    if ba.2 == usize::MAX
                        || !same_obs(&b.feats[ba.2].obs, &fb.obs, lb.max(b.levels[ba.2]))
                    {
                        ba.1 = ba.0;
                    }
                    *ba = (s, ba.1, j);
                } else if s > ba.1 && !same_obs(&b.feats[ba.2].obs, &fb.obs, lb.max(b.levels[ba.2]))
                {
                    ba.1 = s;
                }
                if s > best_b[j].0 {
                    best_b[j] = (s, i);
                }
            }
        }
        let mut out = Vec::new();
        for (i, &(s, second, j)) in best_a.iter().enumerate() {
            if j == usize::MAX
                || s < tp.min_score
                || s - second < tp.uniqueness_margin
                || best_b[j].1 != i
            {
                continue;
            }
            let (fa, fb) = (&a.feats[i], &b.feats[j]);
            out.push(Correspondence {
                ref_obs: fa.obs,
                cur_obs: fb.obs,
                p_ref: fa.p,
                p_cur: fb.p,
            });
        }
        out
    }
}

impl ScaleSpace {
    /// The features of `a` (the reference last described) followed into the current pair last
    /// described from where the rough motion `m` (`T_cur_ref`) puts them, each on the level
    /// where its patch has the size it had (its own level plus the growth Z_ref / Z_cur in
    /// levels): Lucas-Kanade from the reference's level into the current one, the residual
    /// growth warping the template, then along the row in the current right level from the
    /// predicted disparity. Features within a pixel of their level of one of `taken` (the
    /// reference's observations tracked already) are left out, so that no point counts
    /// twice. Correspondences in full-resolution pixels, as precise as their levels.
    pub(super) fn follow(
        &mut self,
        a: &ScaleFrame,
        m: &Isometry3<f64>,
        taken: &[StereoObs],
    ) -> Result<Vec<Correspondence>> {
        let (g, min_score) = (self.g, self.temporal.min_score);
        let [rl, _, cl, cr] = &self.pyramids;
        let top = rl
            .levels()
            .len()
            .min(cl.levels().len())
            .min(cr.levels().len());
        let mut out = Vec::new();
        for (f, &la) in a.feats.iter().zip(&a.levels) {
            if la >= top || taken.iter().any(|t| same_obs(t, &f.obs, la)) {
                continue;
            }
            let q = m.transform_point(&f.p.into()).coords;
            let Some(pr) = project_stereo(&g, &q) else {
                continue;
            };
            // Growth in levels (√2 apart), rounded to the nearest level that exists.
            let grow = f.p.z / q.z;
            let lb = (la as f64 + 2.0 * grow.log2())
                .round()
                .clamp(0.0, (top - 1) as f64) as usize;
            let residual =
                (grow * (level_scale(la) / level_scale(lb)) as f64).clamp(0.5, 2.0) as f32;
            let at = |x: f64, k: usize| ((x as f32 + 0.5) / level_scale(k)) - 0.5;
            let (ra, ca, cb) = (
                rl.levels()[la].view()?,
                cl.levels()[lb].view()?,
                cr.levels()[lb].view()?,
            );
            let Some(t) = self.lk.refine_scaled(
                &ra,
                at(f.obs.u, la),
                at(f.obs.v, la),
                residual,
                &ca,
                at(pr[0], lb),
                at(pr[1], lb),
                false,
            ) else {
                continue;
            };
            if t.zncc < min_score {
                continue;
            }
            let Some(rt) = self.lk.refine(&ca, t.x, t.y, &cb, at(pr[2], lb), t.y, true) else {
                continue;
            };
            if rt.zncc < self.stereo_min_score {
                continue;
            }
            let cur_obs = StereoObs {
                u: to_full(t.x, lb) as f64,
                v: to_full(t.y, lb) as f64,
                ur: to_full(rt.x, lb) as f64,
            };
            let Some(p_cur) = triangulate(&g, cur_obs.u, cur_obs.v, cur_obs.u - cur_obs.ur) else {
                continue;
            };
            out.push(Correspondence {
                ref_obs: f.obs,
                cur_obs,
                p_ref: f.p,
                p_cur,
            });
        }
        Ok(out)
    }
}

/// Whether the observations `a` and `b` of one image are within a pixel of level `k`.
fn same_obs(a: &StereoObs, b: &StereoObs, k: usize) -> bool {
    let tol = level_scale(k) as f64;
    (a.u - b.u).abs() <= tol && (a.v - b.v).abs() <= tol
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::triangulate::project_stereo;
    use crate::params::Params;
    use crate::pipeline::frame::FrameData;
    use crate::pipeline::frontend::Frontend;
    use crate::synth::drives::car_drive;

    /// The car drive's first pair and the pair 5 m on (frame 5), matched with `levels` levels
    /// `max_step` apart: the matches, and how many of them the true motion puts within 4 px.
    /// Also the features followed from the true motion ([`ScaleSpace::follow`]), and how many
    /// of them are within 1.5 px.
    fn matches_over_five_metres(levels: usize, max_step: usize) -> (usize, usize, usize, usize) {
        let drive = car_drive(6);
        let mut p = Params::default();
        p.scale_space.levels = levels;
        p.scale_space.max_level_step = max_step;
        let mut fe = Frontend::new(&drive.rig, &p).unwrap();
        let mut frames = [FrameData::default(), FrameData::default()];
        for (f, i) in frames.iter_mut().zip([0, 5]) {
            let (l, r) = drive.frame(i).unwrap();
            fe.prepare(&l.view().unwrap(), &r.view().unwrap(), f)
                .unwrap();
        }
        let (rp, g) = (fe.params(), fe.geometry());
        let mut ss = ScaleSpace::new(
            rp.scale_space,
            &rp.harris,
            &rp.stereo,
            &rp.temporal,
            &rp.lk,
            g,
        );
        let (mut a, mut b) = (ScaleFrame::default(), ScaleFrame::default());
        ss.describe([&frames[0].left, &frames[0].right], false, &mut a)
            .unwrap();
        ss.describe([&frames[1].left, &frames[1].right], true, &mut b)
            .unwrap();
        // T_cur_ref in the rectified frame.
        let r = nalgebra::UnitQuaternion::from_matrix(&fe.r_rect_left());
        let rect = nalgebra::Isometry3::from_parts(Default::default(), r);
        let truth = rect * drive.poses[5].0.inverse() * drive.poses[0].0 * rect.inverse();
        let near = |corrs: &[Correspondence], px: f64| {
            corrs
                .iter()
                .filter(|c| {
                    let q = truth.transform_point(&c.p_ref.into()).coords;
                    project_stereo(&g, &q)
                        .is_some_and(|pr| (pr[0] - c.cur_obs.u).hypot(pr[1] - c.cur_obs.v) < px)
                })
                .count()
        };
        let corrs = ss.correspondences(&a, &b);
        // Followed from the true motion, less those at the reference's own features.
        let mut reference = FrameData::default();
        let (l, r) = drive.frame(0).unwrap();
        fe.process(&l.view().unwrap(), &r.view().unwrap(), &mut reference)
            .unwrap();
        let taken: Vec<StereoObs> = reference.feats.iter().map(|f| f.obs).collect();
        let followed = ss.follow(&a, &truth, &taken).unwrap();
        (
            corrs.len(),
            near(&corrs, 4.0),
            followed.len(),
            near(&followed, 1.5),
        )
    }

    #[test]
    fn corners_match_across_a_five_metre_step() {
        // Measured: 5 levels, 2 apart at most: 44 of 160 matches within 4 px of where the true
        // motion puts them; one level (single-scale Harris, the same matching): 7 of 73. The
        // wrong ones are the consensus's to reject. Followed from the true motion
        // (`ScaleSpace::follow`, away from the reference's own features): 39 of 58 within
        // 1.5 px.
        let (n, right, nf, close) = matches_over_five_metres(5, 2);
        let (n1, right1, _, _) = matches_over_five_metres(1, 0);
        eprintln!(
            "multi-scale {right} of {n}, single-scale {right1} of {n1}; followed {close} of {nf}"
        );
        assert!(right >= 30, "{right} of {n}");
        assert!(right >= 3 * right1, "{right} against {right1}");
        assert!(
            close >= 20 && close * 2 >= nf,
            "{close} of {nf} followed within 1.5 px"
        );
    }
}
