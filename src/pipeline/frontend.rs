//! The per-pair front end: the stages a stereo pair goes through, each a small type that owns
//! its state and scratch (`Prepare`: size check, rectification, pre-processing; `Detect`:
//! Harris corners and their selection; `Stereo`: NCC row matching, Lucas-Kanade sub-pixel
//! disparity, triangulation; `Track`: temporal correspondences; `Estimate`: the motion;
//! `ScaleSpace`: multi-scale matches for one more seed when every measurement failed;
//! `HealthCheck`: the calibration check of the first pair), called in the paper's order, with
//! the worker pool they share.

use std::sync::Arc;

use nalgebra::Isometry3;

use super::calibration::{CalibrationHealth, HealthCheck};
use super::detect::Detect;
use super::estimate::Estimate;
use super::frame::FrameData;
use super::prepare::Prepare;
use super::result::PoseEstimate;
use super::scale_space::{ScaleFrame, ScaleSpace};
use super::stereo::Stereo;
use super::track::Track;
use crate::base::error::{Error, Result};
use crate::base::image::ImageView;
use crate::base::par::{join_in, Workers};
use crate::geometry::camera::StereoRig;
use crate::geometry::{Correspondence, RectifiedStereo};
use crate::motion::MotionEstimate;
use crate::params::Params;

/// The stages of one pair, with the parameters resolved for the rig.
#[derive(Debug, Clone)]
pub(super) struct Frontend {
    params: Params,
    prepare: Prepare,
    detect: Detect,
    stereo: Stereo,
    track: Track,
    estimate: Estimate,
    /// Multi-scale correspondences for one more seed (`scale_space.enabled`).
    scale_space: Option<ScaleSpace>,
    /// Scratch of the scale-space stage: the reference's and the current pair's features.
    scale_frames: [ScaleFrame; 2],
    health: HealthCheck,
    /// Worker pool when `params.threads != 1`.
    pool: Option<Arc<Workers>>,
    /// The disparity offset applied (px; the self-calibration's, 0 without it).
    disparity_offset: f64,
    /// Its growth with the right column's x_r² (px), likewise.
    disparity_curvature: f64,
}

/// What the front end found in a pair that follows a reference.
pub(super) struct FrontResult {
    /// The tracks' correspondences and their motion, when tracking held.
    pub(super) tracked: Option<(Vec<Correspondence>, Result<MotionEstimate>)>,
    /// Whether new corners were searched at narrowed disparities first.
    pub(super) narrowed: bool,
    /// The tracks' correspondences when they were too few for a motion (`tracked` is
    /// `None`).
    pub(super) few_tracks: Vec<Correspondence>,
}

impl Frontend {
    pub(super) fn new(rig: &StereoRig, params: &Params) -> Result<Self> {
        // The one validation of the parameters: the stages take them as valid.
        params.validate()?;
        let prepare = Prepare::new(rig, params.preprocess)?;
        let g = prepare.geometry();
        // Every pixel range the user left open follows from the rectified rig.
        let params = params.resolve(&g);
        let detect = Detect::new(params.harris, params.temporal.new_per_bucket, &g);
        let track = Track::new(
            params.temporal,
            params.lk,
            params.stereo.min_score,
            g,
            detect.buckets(),
            params.harris.max_per_bucket,
        );
        Ok(Self {
            prepare,
            stereo: Stereo::new(params.stereo, params.lk, params.temporal.radius, g),
            detect,
            track,
            estimate: Estimate::new(
                params.motion,
                params.temporal.scale_aware,
                params.selfcal.enabled,
                g,
            ),
            scale_space: params.scale_space.enabled.then(|| {
                ScaleSpace::new(
                    params.scale_space,
                    &params.harris,
                    &params.stereo,
                    &params.temporal,
                    &params.lk,
                    g,
                )
            }),
            scale_frames: Default::default(),
            health: HealthCheck::new(
                params.lk,
                g,
                params.stereo.max_disparity,
                params.stereo.min_score,
            ),
            pool: match params.threads {
                1 => None,
                // 0: one thread per available core.
                n => Some(Arc::new(
                    Workers::new(n).map_err(|e| Error::param("threads", e.to_string()))?,
                )),
            },
            params,
            disparity_offset: 0.0,
            disparity_curvature: 0.0,
        })
    }

    /// The parameters in use, every pixel range resolved for the rig.
    pub(super) fn params(&self) -> &Params {
        &self.params
    }

    /// The rectified geometry the pipeline works in, with the disparity offset applied.
    pub(super) fn geometry(&self) -> RectifiedStereo {
        RectifiedStereo {
            disparity_offset: self.disparity_offset,
            disparity_curvature: self.disparity_curvature,
            ..self.prepare.geometry()
        }
    }

    /// Works from now on with the disparity offset `delta` and its growth `kappa` (px; see
    /// `RectifiedStereo::disparity_offset`, `disparity_curvature`): every stage's geometry
    /// changes, the rectification stays (they move the right image's columns, which the
    /// geometry absorbs; a turn's share in the rows, f·ψ·x·y, stays: 0.5 px at the corners
    /// of a wide lens turned 0.1°, within what row matching tolerates).
    pub(super) fn set_disparity_offset(&mut self, delta: f64, kappa: f64) {
        self.disparity_offset = delta;
        self.disparity_curvature = kappa;
        let g = self.geometry();
        self.stereo.set_geometry(g);
        self.track.set_geometry(g);
        self.estimate.set_geometry(g);
        if let Some(s) = &mut self.scale_space {
            s.set_geometry(g);
        }
        self.health.set_geometry(g);
    }

    /// Works from now on with `rig` (the rig as given with its right camera turned by the
    /// rows' correction): the pair is rectified with it, every stage takes its geometry (with
    /// the disparity offset applied now), and the parameters stay as resolved for the rig
    /// first given.
    pub(super) fn set_rig(&mut self, rig: &StereoRig) -> Result<()> {
        self.prepare = Prepare::new(rig, self.params.preprocess)?;
        self.set_disparity_offset(self.disparity_offset, self.disparity_curvature);
        Ok(())
    }

    /// The rotation from the physical right camera into the rectified right frame.
    pub(super) fn r_rect_right(&self) -> nalgebra::Matrix3<f64> {
        self.prepare.r_rect_right()
    }

    /// How well the calibration fits the pair in `frame`, last processed
    /// ([`HealthCheck::measure`], without the swap hypothesis).
    pub(super) fn check_rows(&mut self, frame: &FrameData) -> Result<CalibrationHealth> {
        self.health
            .measure(self.stereo.matcher(), self.detect.corners(), frame)
    }

    /// A motion of the rectified left camera, for the physical left camera.
    pub(super) fn motion_to_physical(&self, m: &Isometry3<f64>) -> Isometry3<f64> {
        self.prepare.motion_to_physical(m)
    }

    /// Gets the pool's helpers up (they park between frames).
    pub(super) fn wake(&self) {
        if let Some(pool) = &self.pool {
            pool.wake();
        }
    }

    /// Rectifies, detects and stereo-matches one pair into `out`.
    pub(super) fn process(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        out: &mut FrameData,
    ) -> Result<()> {
        self.prepare(left, right, out)?;
        self.redetect(out, false)
    }

    /// Checks, rectifies and pre-processes one pair into `out.left` / `out.right`.
    pub(super) fn prepare(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        out: &mut FrameData,
    ) -> Result<()> {
        self.prepare.run(self.pool.as_deref(), left, right, out)
    }

    /// Forgets the features of the prepared pair `out` and detects and stereo-matches every
    /// corner over the whole disparity range: seeded (see [`Frontend::match_detected`]), or,
    /// when `exhaustive`, each corner searched over all of it from the start.
    pub(super) fn redetect(&mut self, out: &mut FrameData, exhaustive: bool) -> Result<()> {
        out.clear_features();
        self.detect_and_match(out, None, exhaustive)
    }

    /// Detects corners in the prepared pair of `out` and stereo-matches them, appending to
    /// `out.feats` (see [`Frontend::match_detected`]).
    fn detect_and_match(
        &mut self,
        out: &mut FrameData,
        range: Option<(usize, usize)>,
        exhaustive: bool,
    ) -> Result<()> {
        self.detect.detect(self.pool.as_deref(), &out.left)?;
        self.match_detected(out, range, exhaustive)
    }

    /// Stereo-matches the corners last detected in `out`'s pair, appending to `out.feats`.
    /// Features already there (tracks) keep their buckets: corners in full buckets or within
    /// the NMS radius of a track are not matched. Each corner is searched first at the
    /// disparities of the features around it: the tracks, or, without tracks and unless
    /// `exhaustive`, seeds (the first corner of every bucket, matched first over `range`).
    fn match_detected(
        &mut self,
        out: &mut FrameData,
        range: Option<(usize, usize)>,
        exhaustive: bool,
    ) -> Result<()> {
        let buckets = self.detect.buckets();
        let narrow = self.stereo.local_ranges(&buckets);
        let mut around_tracks = false;
        let mut seeds = 0;
        if !out.feats.is_empty() {
            self.detect.drop_occupied(&out.feats);
            around_tracks = narrow && range.is_some();
        } else if narrow && !exhaustive {
            seeds = self.detect.seeds_first();
        }
        self.stereo.match_corners(
            self.pool.as_deref(),
            out,
            self.detect.corners(),
            seeds,
            buckets,
            range,
            around_tracks,
        )
    }

    /// Fills `cur` from a pair that follows `reference`. With a motion prior and
    /// `temporal.track`, the reference features are tracked first (and their motion
    /// estimated) beside the detection of new corners, which then fill the buckets the tracks
    /// leave free; the tracks' correspondences and motion are returned. Otherwise (or when
    /// fewer than three times `motion.min_inliers` tracks survive) every corner is matched
    /// anew. New corners are searched first at the disparities the tracks (or, without
    /// tracking, the reference frame) show; the result says whether anything was narrowed
    /// that way, so that a full search could find more.
    pub(super) fn follow(
        &mut self,
        reference: &FrameData,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        cur: &mut FrameData,
        prior: Option<&Isometry3<f64>>,
    ) -> Result<FrontResult> {
        self.prepare(left, right, cur)?;
        self.follow_prepared(reference, cur, prior, false)
    }

    /// [`Frontend::follow`] on the pair already prepared in `cur`: its features are replaced.
    /// With `wide`, `prior` is a rough motion, tracked from coarse to fine (see
    /// [`Track::track`]).
    pub(super) fn follow_prepared(
        &mut self,
        reference: &FrameData,
        cur: &mut FrameData,
        prior: Option<&Isometry3<f64>>,
        wide: bool,
    ) -> Result<FrontResult> {
        cur.clear_features();
        let (Some(prior), true) = (prior, self.params.temporal.track) else {
            let range = self.stereo.disparity_range(&reference.feats);
            self.detect_and_match(cur, range, false)?;
            return Ok(FrontResult {
                tracked: None,
                narrowed: range.is_some(),
                few_tracks: Vec::new(),
            });
        };
        // Tracking and detection read the same new pair and nothing of each other: side by
        // side on the pool; only matching the new corners needs both. The tracks' motion
        // needs nothing of the new corners: it is estimated as soon as they are tracked,
        // while detection still runs (the same computation as in `Estimate::run`, so the same
        // result), which leaves the matching of the new corners alone in the next step,
        // split evenly over the pool.
        let FrameData {
            left,
            right,
            feats,
            desc,
        } = cur;
        let (left, right) = (&*left, &*right);
        let pool = self.pool.as_deref();
        let (track, detect, estimate) = (&mut self.track, &mut self.detect, &self.estimate);
        let (tracks, detected) = join_in(
            pool,
            || {
                let corrs =
                    track.track(pool, reference, [left, right], feats, desc, prior, wide)?;
                Ok::<_, Error>(match estimate.tracks_motion(&corrs, prior, wide) {
                    Some(m) => (Some((corrs, m)), Vec::new()),
                    None => (None, corrs),
                })
            },
            || detect.detect(pool, left),
        );
        let (tracks, few_tracks) = tracks?;
        detected?;
        let tracked = tracks.is_some();
        if !tracked {
            cur.clear_features();
        }
        let range = if tracked {
            self.stereo.disparity_range(&cur.feats)
        } else {
            self.stereo.disparity_range(&reference.feats)
        };
        self.match_detected(cur, range, false)?;
        Ok(FrontResult {
            tracked: tracks,
            narrowed: true,
            few_tracks,
        })
    }

    /// The reference features `ids` followed into the prepared pair of `cur` from where
    /// `prior` (`T_cur_ref`, rectified) puts them; see [`Track::observe`].
    pub(super) fn observe(
        &mut self,
        reference: &FrameData,
        ids: &[u32],
        cur: &FrameData,
        prior: &Isometry3<f64>,
        affine: bool,
    ) -> Result<Vec<(u32, Correspondence)>> {
        self.track.observe(
            self.pool.as_deref(),
            reference,
            ids,
            [&cur.left, &cur.right],
            prior,
            affine,
        )
    }

    /// The rotation from the physical left camera into the rectified left frame.
    pub(super) fn r_rect_left(&self) -> nalgebra::Matrix3<f64> {
        self.prepare.r_rect_left()
    }

    /// Motion between two processed frames, in the rectified left frame, with diagnostics,
    /// from matching their descriptors.
    pub(super) fn estimate(
        &mut self,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
    ) -> Result<(Option<Isometry3<f64>>, PoseEstimate)> {
        self.estimate_from(reference, current, prior, None)
    }

    /// Rough motions from `reference` into `current` to track from when every measurement
    /// failed (see [`Estimate::seeds`]), and last the consensus of the multi-scale matches
    /// (see `ScaleSpace`).
    pub(super) fn seeds(
        &mut self,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
    ) -> Result<Vec<Isometry3<f64>>> {
        let mut seeds = self.estimate.seeds(
            &mut self.track,
            self.pool.as_deref(),
            reference,
            current,
            prior,
        )?;
        if let Some(ss) = &mut self.scale_space {
            let [a, b] = &mut self.scale_frames;
            ss.describe([&reference.left, &reference.right], false, a)?;
            ss.describe([&current.left, &current.right], true, b)?;
            let corrs = ss.correspondences(a, b);
            seeds.extend(self.estimate.seed(&corrs));
        }
        if seeds.is_empty() {
            seeds = self.estimate.turn_seeds(
                &mut self.track,
                self.pool.as_deref(),
                reference,
                current,
            )?;
        }
        Ok(seeds)
    }

    /// Whether the scale-space stage runs (`scale_space.enabled`).
    pub(super) fn has_scale_space(&self) -> bool {
        self.scale_space.is_some()
    }

    /// The reference's multi-scale features, as the last [`Frontend::seeds`] described them,
    /// followed into that call's current pair from the rough motion `m` (see
    /// `ScaleSpace::follow`), less those near one of `reference`'s own features: empty without
    /// the stage.
    pub(super) fn scale_follow(
        &mut self,
        reference: &FrameData,
        m: &Isometry3<f64>,
    ) -> Result<Vec<Correspondence>> {
        let Some(ss) = &mut self.scale_space else {
            return Ok(Vec::new());
        };
        let taken: Vec<_> = reference.feats.iter().map(|f| f.obs).collect();
        ss.follow(&self.scale_frames[0], m, &taken)
    }

    /// The motion of tracks from a rough motion `prior` (see [`Estimate::tracks_motion`]).
    pub(super) fn wide_tracks_motion(
        &self,
        corrs: &[Correspondence],
        prior: &Isometry3<f64>,
    ) -> Option<Result<MotionEstimate>> {
        self.estimate.tracks_motion(corrs, prior, true)
    }

    /// As [`Frontend::estimate`], or from `tracked` when given (see [`Estimate::run`]).
    pub(super) fn estimate_from(
        &mut self,
        reference: &FrameData,
        current: &FrameData,
        prior: Option<&Isometry3<f64>>,
        tracked: Option<(Vec<Correspondence>, Result<MotionEstimate>)>,
    ) -> Result<(Option<Isometry3<f64>>, PoseEstimate)> {
        self.estimate.run(
            &self.prepare,
            &mut self.track,
            self.pool.as_deref(),
            reference,
            current,
            prior,
            tracked,
        )
    }

    /// The checks of a run's first pair (`left`, `right` as given, `frame` processed from
    /// them): how well the calibration fits ([`HealthCheck::measure`]), then the hypothesis
    /// that the images are swapped. A toed-in rig warps each image by its own camera's
    /// rectification, so swapped inputs are not simply negative disparities (measured on the
    /// demo's rig: 35 % negative, rows within 0.3 px, but only 61 of 229 corners matched);
    /// they are recognised by fitting much better once the two are exchanged. Costs one more
    /// pair, once per run.
    pub(super) fn first_pair_check(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        frame: &FrameData,
    ) -> Result<CalibrationHealth> {
        let given = self
            .health
            .measure(self.stereo.matcher(), self.detect.corners(), frame)?;
        let mut exchanged = FrameData::default();
        self.process(right, left, &mut exchanged)?;
        // An error here says the exchanged order looks swapped: the given one is right.
        let again = self
            .health
            .measure(self.stereo.matcher(), self.detect.corners(), &exchanged);
        if let Ok(h) = again {
            // Fractions matched on their own rows, as the two orders sample different
            // corners (a search across rows finds matches in swapped images too). Correct
            // input scores the other way round: as given 0.59, exchanged 0.27 on the demo's
            // rig.
            let frac = |c: &CalibrationHealth| c.matched_on_rows as f64 / c.sampled.max(1) as f64;
            if h.warning.is_none() && h.matched_on_rows >= 20 && frac(&h) >= 1.5 * frac(&given) {
                return Err(Error::InvalidInput(format!(
                    "left and right look swapped: with the images exchanged {} of {} corners \
                     match on their rows, as given only {} of {}; swap the left and right images \
                     (--left and --right)",
                    h.matched_on_rows, h.sampled, given.matched_on_rows, given.sampled
                )));
            }
        }
        Ok(given)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::frame::StereoFeature;

    /// Disparity errors (px) of `feats` against the rendered truth of scenario `name`'s first
    /// pair: the distance of each feature's disparity from the span of true disparities across
    /// its matching patch (rays through a 5x5 grid over it traced into the scene), so that a
    /// corner on an occluding edge may take either side's depth.
    fn disparity_errors(name: &str, fe: &Frontend, feats: &[StereoFeature]) -> Vec<f64> {
        let (scene, t_s_l) = crate::synth::scenarios::first_frame_truth(name).unwrap();
        let g = fe.geometry();
        let r = fe.params().stereo.radius as f64;
        let r_l_rect =
            t_s_l.rotation.to_rotation_matrix().into_inner() * fe.prepare.r_rect_left().transpose();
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
            ("paper", crate::synth::scenarios::paper_rover(1)),
            ("car", crate::synth::scenarios::car(1)),
            ("handheld", crate::synth::scenarios::handheld(1)),
            ("wide", crate::synth::scenarios::wide_baseline(1)),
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
