//! Temporal matching: the reference frame's features into the current left image.
//!
//! Each feature carries a zero-mean, unit-norm patch descriptor, so the ZNCC of two features is a
//! dot product. A reference feature is compared with every current feature inside a search
//! window around its predicted position (the previous motion applied to its 3-D point, or the
//! same pixel without a prediction); the best must beat a score threshold and the runner-up by
//! a margin, and the pair must be mutual (each the other's best). Surviving matches are refined
//! to sub-pixel by Lucas-Kanade from the reference patch, and the refined point is matched again
//! into the current right image, so all four observations belong to the same physical point.
//! A circular check (reference right → current right) rejects matches that do not close.

use crate::base::error::Result;
use crate::base::image::ImageView;
use crate::base::par::Workers;
use crate::base::range::{check_fields, field, FieldRange, Range};
use documented::DocumentedFields;
use serde::{Deserialize, Serialize};

/// Temporal matching parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct TemporalParams {
    /// Descriptor patch half-size.
    pub radius: usize,
    /// Search half-window (px) around the same pixel when there is no motion prior. Unset
    /// (the default) derives it from the image: `scene.max_flow` of the image width.
    pub search_radius: Option<usize>,
    /// Search half-window (px) around the position the previous motion predicts. Unset (the
    /// default): `scene.predicted_flow` of the image width.
    pub search_radius_predicted: Option<usize>,
    /// Minimum ZNCC of a temporal match.
    pub min_score: f32,
    /// Best score must beat the runner-up by this margin.
    pub uniqueness_margin: f32,
    /// Circular-consistency tolerance in px (reference right → current right); < 0 disables.
    pub circular_tolerance: f32,
    /// Warp each reference patch by the scale change its depth predicts (Z_ref / Z_cur) before
    /// the sub-pixel refinement (forward motion enlarges near patches). Tracks use the motion
    /// prior's prediction; descriptor matches run a second pass with the first estimate. With
    /// tracking, on KITTI_sequence_1: drift 0.77 % instead of 0.80 %, final rotation error
    /// 0.79° instead of 0.84°, for ~3 % more time per frame.
    pub scale_aware: bool,
    /// Track the reference features into the current frame by Lucas-Kanade from the position
    /// the previous motion predicts, instead of re-detecting and matching descriptors; fresh
    /// corners (full stereo search) only fill buckets the tracks leave free. Used whenever a
    /// motion prior exists; the descriptor matching remains for the first pair, after a loss,
    /// and when too few features survive tracking.
    pub track: bool,
    /// Largest distance (px) a track may move from its predicted position. The prediction is
    /// the constant-velocity prior, so this bounds the change of image motion between frames:
    /// the paper rig's demo (f = 1828 px, pitching and bobbing) needs 4-5 px, where 3 px lost
    /// 98 % of the tracks on two frames.
    pub track_max_shift: f32,
    /// With tracking, at most this many new corners join a detection bucket per frame (up to
    /// `harris.max_per_bucket` with its tracks): buckets refill over a few frames and most
    /// full stereo searches are saved. On KITTI_sequence_1, 2 instead of no limit: drift
    /// 0.781 % vs 0.769 %, final rotation error 0.785° vs 0.791°, 5 % fewer instructions.
    pub new_per_bucket: usize,
}

impl Default for TemporalParams {
    fn default() -> Self {
        Self {
            radius: 5,
            search_radius: None,
            search_radius_predicted: None,
            min_score: 0.8,
            uniqueness_margin: 0.02,
            circular_tolerance: 0.5,
            scale_aware: true,
            track: true,
            track_max_shift: 5.0,
            new_per_bucket: 2,
        }
    }
}

impl TemporalParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field("temporal.radius", Range::int(1, 20), "px"),
        field(
            "temporal.search_radius",
            Range::int(1, 16_384),
            "px; unset derives it from the image",
        ),
        field(
            "temporal.search_radius_predicted",
            Range::int(1, 16_384),
            "px; unset derives it from the image",
        ),
        field("temporal.min_score", Range::above(-1.0, 1.0), "ZNCC"),
        field(
            "temporal.uniqueness_margin",
            Range::closed(0.0, 2.0),
            "ZNCC",
        ),
        field(
            "temporal.circular_tolerance",
            Range::closed(-1000.0, 1000.0),
            "px; < 0 disables the check",
        ),
        field("temporal.scale_aware", Range::Bool, ""),
        field("temporal.track", Range::Bool, ""),
        field("temporal.track_max_shift", Range::above(0.0, 50.0), "px"),
        field("temporal.new_per_bucket", Range::int(1, 10_000), ""),
    ];

    /// Checks every field against its range (and the fields against each other); the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

/// Writes the zero-mean, unit-norm (2r+1)² patch at integer (x, y) into `out`; false if the
/// patch leaves the image or is flat.
pub fn patch_descriptor(
    img: &ImageView<'_>,
    x: usize,
    y: usize,
    r: usize,
    out: &mut [f32],
) -> bool {
    if x < r || y < r || x + r >= img.width() || y + r >= img.height() {
        return false;
    }
    let side = 2 * r + 1;
    debug_assert_eq!(out.len(), side * side);
    let mut k = 0;
    for yy in y - r..=y + r {
        for &v in &img.row(yy)[x - r..=x + r] {
            out[k] = v as f32;
            k += 1;
        }
    }
    normalise_descriptor(out)
}

/// Makes a patch of grey levels zero-mean and unit-norm in place, as [`patch_descriptor`]
/// does; false (and `patch` left partly normalised) if it is flat: std below 2 grey levels.
pub fn normalise_descriptor(patch: &mut [f32]) -> bool {
    let k = patch.len();
    let mut sum = 0.0f32;
    for v in patch.iter() {
        sum += *v;
    }
    let mean = sum / k as f32;
    let mut nn = 0.0f32;
    for v in patch.iter_mut() {
        *v -= mean;
        nn += *v * *v;
    }
    if nn < 4.0 * k as f32 {
        return false; // textureless
    }
    let inv = 1.0 / nn.sqrt();
    patch.iter_mut().for_each(|v| *v *= inv);
    true
}

#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    // Eight independent accumulators let the compiler vectorise the reduction (one AVX2
    // register, or two SSE2 ones: the same sums lane by lane, so the same bits).
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// A uniform grid over feature positions for window queries.
#[derive(Debug, Clone, Default)]
pub struct GridIndex {
    cell: f32,
    cols: usize,
    rows: usize,
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl GridIndex {
    /// Rebuilds the grid over the points `pts` (cells of `cell` px) in a `width` x `height` image.
    pub fn build(
        &mut self,
        pts: impl Iterator<Item = (f32, f32)> + Clone,
        width: usize,
        height: usize,
        cell: f32,
    ) {
        self.cell = cell.max(1.0);
        self.cols = ((width as f32 / self.cell).ceil() as usize).max(1);
        self.rows = ((height as f32 / self.cell).ceil() as usize).max(1);
        let nc = self.cols * self.rows;
        let mut counts = vec![0u32; nc + 1];
        let cell_of = |(x, y): (f32, f32), cols: usize, rows: usize, c: f32| {
            let cx = ((x / c).max(0.0) as usize).min(cols - 1);
            let cy = ((y / c).max(0.0) as usize).min(rows - 1);
            cy * cols + cx
        };
        for p in pts.clone() {
            counts[cell_of(p, self.cols, self.rows, self.cell) + 1] += 1;
        }
        for i in 0..nc {
            counts[i + 1] += counts[i];
        }
        self.starts = counts.clone();
        self.items.clear();
        self.items.resize(counts[nc] as usize, 0);
        let mut fill = counts;
        for (i, p) in pts.enumerate() {
            let c = cell_of(p, self.cols, self.rows, self.cell);
            self.items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
    }

    /// Calls `f` for each item whose cell overlaps the square window around (x, y).
    #[inline(always)]
    pub fn for_each_near(&self, x: f32, y: f32, r: f32, mut f: impl FnMut(usize)) {
        if self.cols == 0 {
            return;
        }
        let c0 = (((x - r) / self.cell).floor().max(0.0) as usize).min(self.cols - 1);
        let c1 = (((x + r) / self.cell).floor().max(0.0) as usize).min(self.cols - 1);
        let r0 = (((y - r) / self.cell).floor().max(0.0) as usize).min(self.rows - 1);
        let r1 = (((y + r) / self.cell).floor().max(0.0) as usize).min(self.rows - 1);
        for row in r0..=r1 {
            for col in c0..=c1 {
                let c = row * self.cols + col;
                for &it in &self.items[self.starts[c] as usize..self.starts[c + 1] as usize] {
                    f(it as usize);
                }
            }
        }
    }
}

/// Mutual best matches between reference features (at predicted positions `pred`) and current
/// features (at `cur_pos`), by descriptor ZNCC inside a square window of half-size `radius`.
/// Returns (reference index, current index, score) sorted by reference index.
#[allow(clippy::too_many_arguments)]
pub fn match_descriptors(
    ref_desc: &[f32],
    pred: &[(f32, f32)],
    cur_desc: &[f32],
    cur_pos: &[(f32, f32)],
    dim: usize,
    radius: f32,
    params: &TemporalParams,
    grid: &mut GridIndex,
    width: usize,
    height: usize,
) -> Vec<(usize, usize, f32)> {
    match_descriptors_in(
        None, ref_desc, pred, cur_desc, cur_pos, dim, radius, params, grid, width, height,
    )
}

/// [`match_descriptors`], the reference features scored in runs side by side on `workers`.
/// Each run keeps its own best reference per current feature; merged in run order (a later
/// run wins only with a strictly higher score, as a later reference does in one pass), so the
/// result is the same as in one pass.
#[allow(clippy::too_many_arguments)]
pub(crate) fn match_descriptors_in(
    workers: Option<&Workers>,
    ref_desc: &[f32],
    pred: &[(f32, f32)],
    cur_desc: &[f32],
    cur_pos: &[(f32, f32)],
    dim: usize,
    radius: f32,
    params: &TemporalParams,
    grid: &mut GridIndex,
    width: usize,
    height: usize,
) -> Vec<(usize, usize, f32)> {
    grid.build(cur_pos.iter().copied(), width, height, radius.max(8.0));
    let grid = &*grid;
    let score = |first: usize, run: &[(f32, f32)]| {
        let mut best = RunBest {
            refs: Vec::with_capacity(run.len()),
            cur: vec![(f32::MIN, usize::MAX); cur_pos.len()],
        };
        score_run(
            ref_desc, first, run, cur_desc, cur_pos, dim, radius, grid, &mut best,
        );
        best
    };
    let runs: Vec<RunBest> = match workers {
        Some(w) if pred.len() >= 64 => {
            // A few runs per thread: each carries a best entry per current feature to merge.
            let chunk = pred.len().div_ceil(2 * w.threads());
            w.map(pred.len().div_ceil(chunk), |c| {
                let i = c * chunk;
                score(i, &pred[i..(i + chunk).min(pred.len())])
            })
        }
        _ => vec![score(0, pred)],
    };
    let mut runs = runs.into_iter();
    let Some(mut all) = runs.next() else {
        return Vec::new();
    };
    for run in runs {
        for (b, r) in all.cur.iter_mut().zip(&run.cur) {
            if r.0 > b.0 {
                *b = *r;
            }
        }
        all.refs.extend(run.refs);
    }
    let mut out = Vec::new();
    for (i, &(j, b1, b2)) in all.refs.iter().enumerate() {
        if j == usize::MAX || b1 < params.min_score || b1 - b2 < params.uniqueness_margin {
            continue;
        }
        if all.cur[j].1 == i {
            out.push((i, j, b1));
        }
    }
    out
}

/// What scoring a run of reference features gives: per reference (best current index, best
/// score, runner-up score); per current feature (best score, its reference index).
struct RunBest {
    refs: Vec<(usize, f32, f32)>,
    cur: Vec<(f32, usize)>,
}

crate::base::simd::avx2_dispatch! {
    /// Scores the references `first..` at `run` against the current features near each.
    fn score_run(
        ref_desc: &[f32],
        first: usize,
        run: &[(f32, f32)],
        cur_desc: &[f32],
        cur_pos: &[(f32, f32)],
        dim: usize,
        radius: f32,
        grid: &GridIndex,
        best: &mut RunBest,
    ) -> () => score_run_impl
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn score_run_impl(
    ref_desc: &[f32],
    first: usize,
    run: &[(f32, f32)],
    cur_desc: &[f32],
    cur_pos: &[(f32, f32)],
    dim: usize,
    radius: f32,
    grid: &GridIndex,
    best: &mut RunBest,
) {
    for (k, &(px, py)) in run.iter().enumerate() {
        let i = first + k;
        let di = &ref_desc[i * dim..(i + 1) * dim];
        let (mut b1, mut b2, mut bj) = (f32::MIN, f32::MIN, usize::MAX);
        grid.for_each_near(px, py, radius, |j| {
            let (cx, cy) = cur_pos[j];
            if (cx - px).abs() > radius || (cy - py).abs() > radius {
                return;
            }
            let s = dot(di, &cur_desc[j * dim..(j + 1) * dim]);
            if s > b1 {
                b2 = b1;
                b1 = s;
                bj = j;
            } else if s > b2 {
                b2 = s;
            }
            if s > best.cur[j].0 {
                best.cur[j] = (s, i);
            }
        });
        best.refs.push((bj, b1, b2));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dot_matches_naive() {
        let a: Vec<f32> = (0..121).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..121).map(|i| (i as f32 * 0.11).cos()).collect();
        let naive: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - naive).abs() < 1e-4);
    }

    #[test]
    fn runs_side_by_side_give_the_one_pass_matches() {
        // Random unit descriptors from few values, so that many are equal and scores tie
        // (which the merge must settle as one pass does), and windows holding many candidates.
        let mut rng = crate::base::rng::SplitMix64::new(7);
        let mut below = move |n: usize| rng.below(n) as f32;
        let dim = 4;
        let mut desc = |n: usize| -> Vec<f32> {
            (0..n)
                .flat_map(|_| {
                    let v: Vec<f32> = (0..dim).map(|_| below(3) - 1.0).collect();
                    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-3);
                    v.into_iter().map(move |x| x / norm)
                })
                .collect()
        };
        let (nr, nc) = (500, 450);
        let (ref_desc, cur_desc) = (desc(nr), desc(nc));
        let mut pos =
            |n: usize| -> Vec<(f32, f32)> { (0..n).map(|_| (below(200), below(120))).collect() };
        let (pred, cur_pos) = (pos(nr), pos(nc));
        let p = TemporalParams {
            min_score: 0.3,
            uniqueness_margin: 0.0,
            ..Default::default()
        };
        let mut g = GridIndex::default();
        let one = match_descriptors(
            &ref_desc, &pred, &cur_desc, &cur_pos, dim, 12.0, &p, &mut g, 200, 120,
        );
        assert!(one.len() > 50, "only {} matches", one.len());
        for threads in [2, 3, 8] {
            let w = Workers::new(threads).unwrap();
            let runs = match_descriptors_in(
                Some(&w),
                &ref_desc,
                &pred,
                &cur_desc,
                &cur_pos,
                dim,
                12.0,
                &p,
                &mut g,
                200,
                120,
            );
            assert_eq!(one, runs, "{threads} threads");
        }
    }

    #[test]
    fn mutual_matching_pairs_identical_descriptors() {
        // Three distinct descriptors, current positions shifted by (5, -3), listed in another order.
        let dim = 4;
        let d = [
            [1.0f32, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [
                0.0,
                0.0,
                std::f32::consts::FRAC_1_SQRT_2,
                std::f32::consts::FRAC_1_SQRT_2,
            ],
        ];
        let ref_desc: Vec<f32> = d.iter().flatten().copied().collect();
        let cur_desc: Vec<f32> = [2, 0, 1].iter().flat_map(|&k| d[k]).collect();
        let pos = [(10.0f32, 10.0f32), (50.0, 20.0), (80.0, 60.0)];
        let cur_pos: Vec<(f32, f32)> = [2, 0, 1]
            .iter()
            .map(|&k| (pos[k].0 + 5.0, pos[k].1 - 3.0))
            .collect();
        let p = TemporalParams::default();
        let mut g = GridIndex::default();
        let m = match_descriptors(
            &ref_desc, &pos, &cur_desc, &cur_pos, dim, 10.0, &p, &mut g, 100, 100,
        );
        assert_eq!(
            m.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>(),
            vec![(0, 1), (1, 2), (2, 0)]
        );
    }
}
