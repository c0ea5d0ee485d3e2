//! The per-frame self-check of `StereoOdometry` (see `CheckParams`): a measurement is
//! judged against the recent `ok` frames (inlier count and ratio) and against the
//! constant-velocity prediction (a gate of a few sigma, the sigma combining the bundle
//! adjustment's covariance with the spread of the recent changes) and by whether its
//! translation rests on a few points (the leverage of the inliers that inform it most:
//! `motion::LeaveOut`); a frame that fails is measured again with the full search, and then
//! tracked from that measurement's motion or from seeds (rough motions from a few consistent
//! descriptor matches, single-scale, across the levels of a pyramid, or, when those give
//! none, under a sweep of turns), before it is declared `degenerate`; so is a frame whose
//! seeds' trackings hold, nearly as strongly, at motions that disagree (ambiguous).

use std::collections::VecDeque;

use nalgebra::{Isometry3, Matrix6};

use super::calibration::median;
use super::frame::FrameData;
use super::frontend::Frontend;
use super::result::{PoseEstimate, SelfCheck};
use crate::base::error::{EstimationFailure, Result};
use crate::motion::LEAVE_OUT;
use crate::params::CheckParams;

/// A recent `ok` frame, as the self-check remembers it.
#[derive(Debug, Clone, Copy)]
struct CheckSample {
    inliers: usize,
    ratio: f64,
    /// Change of the motion from the prediction: translation (calibration units), rotation
    /// (rad); `None` without a prediction.
    change: Option<(f64, f64)>,
}

/// The self-check: its parameters and the recent `ok` frames.
#[derive(Debug, Clone)]
pub(super) struct SelfChecker {
    params: CheckParams,
    /// The rig's baseline (calibration units).
    baseline: f64,
    /// Recent `ok` frames, oldest first (at most `check.history`).
    history: VecDeque<CheckSample>,
}

impl SelfChecker {
    pub(super) fn new(params: CheckParams, baseline: f64) -> Self {
        Self {
            params,
            baseline,
            history: VecDeque::new(),
        }
    }

    /// Whether the check runs (`check.enabled`).
    pub(super) fn enabled(&self) -> bool {
        self.params.enabled
    }

    /// The self-check (see `CheckParams`): judges the first measurement against the recent
    /// frames and the prediction; when it fails (or the first measurement failed on features
    /// found with narrowed searches) the frame is measured again with the full search, and
    /// that measurement is accepted with the usual support and either agreement with the
    /// prediction, agreement with the first measurement, or strong support of its own; or
    /// when it and the first measurement agree with ample inliers each. Failing that, the
    /// reference is tracked again from the re-match's motion, and that measurement is
    /// accepted with the usual support and agreement with the re-match (`SelfCheck::guided`).
    /// Last, the reference is tracked from seeds ([`SelfChecker::seeded`]).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn run(
        &mut self,
        fe: &mut Frontend,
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
                check.rival = j.rival;
                check.thin_translation = j.thin;
                if !check.fired() {
                    self.remember(&first, j.change);
                    return Ok((first_motion, PoseEstimate { check, ..first }));
                }
            }
            None => {
                check.first_failed = true;
                // Nothing a full search could add: the first measurement was one. The seeds
                // still may.
                if !narrowed && prior.is_none() {
                    let ambiguous = match self.seeded(fe, reference, cur, None, None, &mut check)? {
                        Seeded::Placed(placed) => return Ok(*placed),
                        other => other.reason_suffix(),
                    };
                    let reason = format!("{}{ambiguous}", first.reason);
                    return Ok((
                        None,
                        PoseEstimate {
                            check,
                            reason,
                            ..first
                        },
                    ));
                }
            }
        }
        check.retried = true;
        fe.redetect(cur, true)?;
        let (second_motion, second) = fe.estimate(reference, cur, None)?;
        let Some(m2) = second_motion else {
            let ambiguous = match self.seeded(fe, reference, cur, prior, None, &mut check)? {
                Seeded::Placed(placed) => return Ok(*placed),
                other => other.reason_suffix(),
            };
            let reason = match first_motion {
                Some(_) => format!(
                    "self-check: {}; the full re-match failed too: {}{ambiguous}",
                    self.describe(&first, &check),
                    second.reason
                ),
                None => format!("{}{ambiguous}", second.reason),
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
        let supported = j.supported();
        // Two measurements that share nothing but the images (the first from the prior, the
        // re-match from a full search without it) and agree, each with ample support.
        let min = fe.params().motion.min_inliers * CORROBORATION_INLIERS;
        let corroborated = agrees
            && !j.weak_ratio
            && !j.thin
            && first.num_inliers >= min
            && second.num_inliers >= min;
        // Without a prediction nothing but the first measurement can contradict the
        // re-match: one that disagrees with it is not taken on its own support.
        let unopposed = prior.is_some() && !j.prediction;
        if (supported && (unopposed || agrees || strong)) || corroborated {
            self.remember(&second, j.change);
            return Ok((second_motion, PoseEstimate { check, ..second }));
        }
        // The re-match as the prior of tracking: where it puts the reference's features,
        // Lucas-Kanade finds most of them again when it is right (a turn the prediction
        // missed), and few when it is wrong. Unless its translation rests on a few points:
        // then tracking converges near it on a periodic texture whether or not it is right,
        // and agreeing with it says nothing (the rover fed every 15th frame, drive 120: a
        // re-match of 15 inliers 17 cm off, whose tracking held 47 of 47 on a brick box at
        // 2.5 m); it is one more seed instead, competing with the others. So too without a
        // prediction, where nothing else would compete with it (the rover's cold start at
        // drive 120 fed every 10th frame: a re-match 22.7 cm off a 36.5 cm step, whose
        // tracking held 61 of 61; a descriptor seed's tracking held 85 at the true motion).
        let seed_only = j.thin || prior.is_none();
        let guided = if seed_only {
            None
        } else {
            Some(fe.follow_prepared(reference, cur, Some(&m2), false)?)
        };
        if let Some(guided) = guided.filter(|g| g.tracked.is_some()) {
            let (m3, third) = fe.estimate_from(reference, cur, Some(&m2), guided.tracked)?;
            if let Some(m3) = m3 {
                let j3 = self.judge(&third, &m3, prior.as_ref());
                let agrees3 = self.agree(&m2, &second, &m3, &third);
                if j3.supported() && agrees3 {
                    check.guided = true;
                    self.remember(&third, j3.change);
                    return Ok((Some(m3), PoseEstimate { check, ..third }));
                }
            }
        }
        let rematch = seed_only.then_some(m2);
        let ambiguous = match self.seeded(fe, reference, cur, prior, rematch, &mut check)? {
            Seeded::Placed(placed) => return Ok(*placed),
            other => other.reason_suffix(),
        };
        check.rejected = true;
        let reason = format!(
            "self-check: {}; the full re-match ({} inliers of {} matches) {}{ambiguous}",
            self.describe(&first, &check),
            second.num_inliers,
            second.num_matches,
            if j.thin {
                "rests on a few points too"
            } else if j.weak_inliers || j.weak_ratio {
                "has weak support too"
            } else if prior.is_none() {
                "disagrees with the first measurement"
            } else {
                "disagrees with both the prediction and the first measurement"
            }
        );
        let failure = EstimationFailure::RejectedByCheck {
            inliers: second.num_inliers,
            matches: second.num_matches,
        };
        let failed = PoseEstimate::failed(failure, second.num_features, second.num_matches);
        Ok((
            None,
            PoseEstimate {
                check,
                reason,
                ..failed
            },
        ))
    }

    /// The last resort: the reference tracked, coarse to fine, from the prediction, from the
    /// full re-match's motion `rematch` when it is not to guide the tracking on its own, and
    /// from each rough motion the descriptor matches suggest (see `Frontend::seeds`: single-scale,
    /// then multi-scale); the tracking with the most inliers places the frame
    /// when its support is like the recent frames' and at least `SEED_TRACK_INLIERS` times
    /// `motion.min_inliers`. From a wrong seed Lucas-Kanade finds few of the features, and
    /// those few disagree. When no seed places the frame so, each is tried again with the
    /// reference's multi-scale features followed too (`Frontend::scale_follow`). When no
    /// tracking places the frame, `cur` gets its fully re-matched features back.
    fn seeded(
        &mut self,
        fe: &mut Frontend,
        reference: &FrameData,
        cur: &mut FrameData,
        prior: Option<Isometry3<f64>>,
        rematch: Option<Isometry3<f64>>,
        check: &mut SelfCheck,
    ) -> Result<Seeded> {
        let need = fe.params().motion.min_inliers * SEED_TRACK_INLIERS;
        // The prediction is a rough motion too: after a long step its error exceeds the
        // full-resolution tracking's reach, not the coarse levels'.
        let mut seeds: Vec<Isometry3<f64>> = prior.into_iter().chain(rematch).collect();
        seeds.extend(fe.seeds(reference, cur, prior.as_ref())?);
        // First the reference's own features; only when no seed places the frame with them,
        // the same with the reference's multi-scale features followed too.
        let passes: &[bool] = if fe.has_scale_space() {
            &[false, true]
        } else {
            &[false]
        };
        let mut scaled = false;
        // Every tracking that would place the frame (its seed, motion and measurement), of
        // the pass that placed it, and which of them holds the most inliers (the first such).
        let mut placing: Vec<(usize, Isometry3<f64>, PoseEstimate)> = Vec::new();
        let mut best: Option<usize> = None;
        for &with_scale in passes {
            placing.clear();
            for (k, s) in seeds.iter().enumerate() {
                let Some((m, e)) = Self::track_seed(fe, reference, cur, s, with_scale)? else {
                    continue;
                };
                let j = self.judge(&e, &m, prior.as_ref());
                if e.num_inliers < need || !j.supported() {
                    continue;
                }
                if best.is_none_or(|b| e.num_inliers > placing[b].2.num_inliers) {
                    best = Some(placing.len());
                }
                placing.push((k, m, e));
            }
            if best.is_some() {
                scaled = with_scale;
                break;
            }
        }
        let Some(b) = best else {
            if !seeds.is_empty() {
                // The frame may become the new reference: its features as the full
                // re-match found them, not a failed tracking's.
                fe.redetect(cur, true)?;
            }
            return Ok(Seeded::Failed);
        };
        // On a periodic texture trackings from different seeds may each hold all their
        // features at distinct motions; when one nearly as strong as the best disagrees with
        // it, the most inliers is no evidence.
        let (_, bm, be) = &placing[b];
        let rival = placing
            .iter()
            .filter(|(_, m2, e2)| !self.agree(bm, be, m2, e2))
            .max_by_key(|(_, _, e2)| e2.num_inliers);
        if let Some((_, m2, e2)) = rival {
            if e2.num_inliers as f64 >= AMBIGUOUS_SEED_FRACTION * be.num_inliers as f64 {
                let why = format!(
                    "ambiguous: tracked from different seeds, {} features hold at one motion and \
                     {} at another {:.3} away",
                    be.num_inliers,
                    e2.num_inliers,
                    (m2.translation.vector - bm.translation.vector).norm()
                );
                fe.redetect(cur, true)?;
                return Ok(Seeded::Ambiguous(why));
            }
        }
        let (k, mut m, mut e) = placing.swap_remove(b);
        if k + 1 < seeds.len() {
            // `cur` holds a later tracking's features: the best one again (the same
            // computation, so the same result).
            let Some(again) = Self::track_seed(fe, reference, cur, &seeds[k], scaled)? else {
                return Ok(Seeded::Failed);
            };
            (m, e) = again;
        }
        let j = self.judge(&e, &m, prior.as_ref());
        check.guided = true;
        self.remember(&e, j.change);
        Ok(Seeded::Placed(Box::new((
            Some(m),
            PoseEstimate { check: *check, ..e },
        ))))
    }

    /// The reference tracked into `cur` from the seed `s`, coarse to fine, and the motion of
    /// the tracks (`None` when too few hold); `with_scale` adds the reference's multi-scale
    /// features followed from `s` (`Frontend::scale_follow`) to the tracks, the two together
    /// judged as one measurement.
    fn track_seed(
        fe: &mut Frontend,
        reference: &FrameData,
        cur: &mut FrameData,
        s: &Isometry3<f64>,
        with_scale: bool,
    ) -> Result<Option<(Isometry3<f64>, PoseEstimate)>> {
        let front = fe.follow_prepared(reference, cur, Some(s), true)?;
        let tracked = if with_scale {
            let mut corrs = front.tracked.map_or(front.few_tracks, |t| t.0);
            let more = fe.scale_follow(reference, s)?;
            if more.is_empty() {
                return Ok(None);
            }
            corrs.extend(more);
            fe.wide_tracks_motion(&corrs, s).map(|m| (corrs, m))
        } else {
            front.tracked
        };
        if tracked.is_none() {
            return Ok(None);
        }
        let (m, e) = fe.estimate_from(reference, cur, Some(s), tracked)?;
        Ok(m.map(|m| (m, e)))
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
        if c.rival {
            parts
                .push("the rejected matches agree on another motion, nearer the prediction".into());
        }
        if c.thin_translation {
            if let Some(lo) = e.leave_out {
                parts.push(format!(
                    "the translation rests on a few points (without the {LEAVE_OUT} that inform \
                     it most its sigma is {:.3}, {:.1} % of the step, and the rest move it by \
                     {:.3})",
                    lo.sigma,
                    100.0 * lo.sigma / e.motion.translation().norm().max(f64::MIN_POSITIVE),
                    lo.moved
                ));
            }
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
        let c = self.params;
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
        // A translation that rests on a few points: imprecise without them, or moved far by
        // them (their leverage lets a wrong match among them fit as well as a right one).
        if let Some(lo) = e.leave_out {
            let step = m.translation.vector.norm().max(self.baseline);
            j.thin = lo.sigma > THIN_SIGMA_FRACTION * step || lo.shift > THIN_SHIFT;
        }
        if let Some(p) = prior {
            let (dt, dr) = motion_change(p, m);
            j.change = Some((dt, dr));
            let (var_t, var_r) = covariance_traces(e.model_covariance.as_ref());
            // RMS of the recent changes, translation and rotation.
            let (mut sq, mut n) = ((0.0, 0.0), 0usize);
            for (t, r) in self.history.iter().filter_map(|h| h.change) {
                sq = (sq.0 + t * t, sq.1 + r * r);
                n += 1;
            }
            let rms = |s: f64| if n == 0 { 0.0 } else { (s / n as f64).sqrt() };
            let b = self.baseline;
            let step = p.translation.vector.norm();
            let proc_t = rms(sq.0)
                .max(c.min_step_change * step)
                .max(MIN_CHANGE_BASELINES * b);
            let proc_r = rms(sq.1).max(c.min_rotation_change_deg.to_radians());
            let sig_t = (var_t + proc_t * proc_t).sqrt();
            let sig_r = (var_r + proc_r * proc_r).sqrt();
            j.prediction = dt > c.prediction_gate * sig_t || dr > c.prediction_gate * sig_r;
            // A rival nearer the prediction in both parts, and apart from the motion beyond
            // the motion's own noise.
            j.rival = e.rival.as_ref().is_some_and(|r| {
                let (rt, rr) = motion_change(p, r);
                let (apart, _) = motion_change(m, r);
                rt < dt && rr < dr && apart > RIVAL_SIGMAS * var_t.sqrt() + MIN_CHANGE_BASELINES * b
            });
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
        let c = self.params;
        let (dt, dr) = motion_change(m1, m2);
        let (t1, r1) = covariance_traces(e1.model_covariance.as_ref());
        let (t2, r2) = covariance_traces(e2.model_covariance.as_ref());
        let step = m2.translation.vector.norm();
        let b = self.baseline;
        dt <= c.prediction_gate * (t1 + t2).sqrt()
            + c.min_step_change * step
            + MIN_CHANGE_BASELINES * b
            && dr <= c.prediction_gate * (r1 + r2).sqrt() + c.min_rotation_change_deg.to_radians()
    }

    fn remember(&mut self, e: &PoseEstimate, change: Option<(f64, f64)>) {
        let n = self.params.history;
        self.history.push_back(CheckSample {
            inliers: e.num_inliers,
            ratio: e.inlier_ratio(),
            change,
        });
        while self.history.len() > n {
            self.history.pop_front();
        }
    }
}

/// Inliers (in `motion.min_inliers`) each of two agreeing measurements needs for the
/// agreement to stand in for support like the recent frames'.
const CORROBORATION_INLIERS: usize = 4;

/// How far (in the motion's translation sigmas) a rival motion must lie from the motion for
/// the check to fire on it.
const RIVAL_SIGMAS: f64 = 3.0;

/// Inliers (in `motion.min_inliers`) a tracking from a seed needs to place a frame. A long
/// step leaves few of the reference's features in view: on the car drive fed every 10th
/// frame (7-8 m steps) tracking from the true motion holds 24-46 inliers, where 3 (36)
/// placed none of its frames; with 2 no placed frame of the drive fed every 5th to 15th
/// frame is more than 10 % off.
const SEED_TRACK_INLIERS: usize = 2;

/// What the last resort of the self-check came to (`SelfChecker::seeded`).
enum Seeded {
    /// A tracking from a seed placed the frame.
    Placed(Box<(Option<Isometry3<f64>>, PoseEstimate)>),
    /// Trackings from two seeds placed it at distinct motions, nearly as strongly: why.
    Ambiguous(String),
    /// No tracking placed it.
    Failed,
}

impl Seeded {
    /// What a frame the seeds did not place adds to its reason: "; " and why when ambiguous,
    /// else nothing.
    fn reason_suffix(self) -> String {
        match self {
            Seeded::Ambiguous(why) => format!("; {why}"),
            Seeded::Placed(_) | Seeded::Failed => String::new(),
        }
    }
}

/// The inliers (as a fraction of the best's) at which a tracking from another seed that
/// disagrees with the best makes the frame ambiguous. Measured without this rule over the
/// car's five stretches and the rover fed every 5th to 15th frame: of 450 frames placed from
/// seeds, all right, a rival held at most 0.47 of the best's inliers on the car and 0.85 on
/// the rover (brick boxes near its path); with the sweep of turns one wrong step appeared
/// (the rover fed every 12th frame, drive 132: 42 of 42 inliers, 4.5 cm off a 43 cm step),
/// whose rival held 38 of 38 (0.90) at a motion 31 cm away. At 0.8 two right rover frames
/// are `degenerate` too (rivals 4.3 and 4.9 cm away, at 0.85 and 0.84), and no car frame.
const AMBIGUOUS_SEED_FRACTION: f64 = 0.8;

/// A change of translation always allowed, in baselines (standing still, the step and its
/// 5 % are zero; the estimate's own noise is about this size).
const MIN_CHANGE_BASELINES: f64 = 2e-3;

/// The largest translation sigma, without the points that inform it most, a measurement may
/// have, as a fraction of its step (of the baseline, for shorter steps): four sigmas within a
/// tenth of the step. Measured on the rover (the paper's rig) fed every 5th, 8th and 12th
/// frame without the check: the five steps more than 10 % off, which saw only the far wall
/// and a few near points, had 3.5-8.6 %; with a thirtieth, two steps 10.6 % and 12.2 % off
/// (every 12th and 15th frame) went through at 3.3 % and 3.2 %. On the car fed every 1st to
/// 10th frame (1-10 m steps) no frame had more than 1.6 %. A wrong step whose translation
/// rests on many points that agree (tracked on a periodic texture from a wrong start: the
/// rover fed every 15th frame, drive 120, 0.09 %) is beyond this test; see the guided
/// tracking in `SelfChecker::run`.
const THIN_SIGMA_FRACTION: f64 = 1.0 / 40.0;

/// The largest distance, in the rest's own sigmas (squared, six degrees of freedom), by which
/// the points that inform the translation most may move the motion away from where the rest
/// of the inliers put it. Measured: at most 28 on the right steps of the car and the rover
/// fed every 1st to 12th frame (their tails are heavier than a chi-square's); 53 and 59 on
/// the two wrong ones among them it catches (the rover at drive 280, fed every 5th; the car
/// fed every 10th, at drive 440).
const THIN_SHIFT: f64 = 40.0;

/// What the self-check found on one measurement.
#[derive(Debug, Clone, Copy, Default)]
struct Judgement {
    weak_inliers: bool,
    weak_ratio: bool,
    prediction: bool,
    rival: bool,
    /// The translation rests on a few points (`SelfCheck::thin_translation`).
    thin: bool,
    /// Support well above the weak limits (or no history to compare with).
    strong: bool,
    change: Option<(f64, f64)>,
}

impl Judgement {
    /// Support like the recent frames', and a translation that does not rest on a few points.
    fn supported(&self) -> bool {
        !(self.weak_inliers || self.weak_ratio || self.thin)
    }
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
    use crate::base::error::EstimationFailure;
    use crate::pipeline::result::TrackingStatus;

    /// An `ok` measurement of `m` with 20 inliers of 40 and a translation sigma of 5 cm
    /// (each axis), carrying `rival`.
    fn measured(rival: Option<Isometry3<f64>>) -> PoseEstimate {
        let failed = EstimationFailure::NoHypothesis;
        let mut e = PoseEstimate::failed(failed, 100, 40);
        e.status = TrackingStatus::Ok;
        e.num_inliers = 20;
        let mut c = Matrix6::identity() * 1e-8;
        for k in 0..3 {
            c[(k, k)] = 0.05f64.powi(2) / 3.0;
        }
        e.model_covariance = Some(c);
        e.rival = rival;
        e
    }

    fn forward(z: f64) -> Isometry3<f64> {
        Isometry3::translation(0.0, 0.0, -z)
    }

    fn turned(m: Isometry3<f64>, deg: f64) -> Isometry3<f64> {
        let r = nalgebra::UnitQuaternion::from_euler_angles(0.0, deg.to_radians(), 0.0);
        Isometry3::from_parts(m.translation, r)
    }

    #[test]
    fn a_rival_nearer_the_prediction_fires_the_check() {
        // The sixth frame of the car drive fed every sixth frame, in round numbers: predicted
        // 4.5 m, measured 4.97 m (sigma 0.05 m: within the prediction's gate), the rejected
        // matches agreeing on 4.6 m. The prediction gate alone lets it through.
        let check = SelfChecker::new(CheckParams::default(), 0.54);
        let (prior, m) = (turned(forward(4.5), 6.7), turned(forward(4.97), 6.5));
        let j = check.judge(&measured(None), &m, Some(&prior));
        assert!(!j.prediction && !j.rival, "{j:?}");
        let j = check.judge(&measured(Some(turned(forward(4.6), 6.6))), &m, Some(&prior));
        assert!(j.rival && !j.prediction, "{j:?}");
    }

    #[test]
    fn a_rival_farther_away_or_within_the_noise_does_not() {
        let check = SelfChecker::new(CheckParams::default(), 0.54);
        let (prior, m) = (turned(forward(4.5), 6.7), turned(forward(4.97), 6.5));
        // Farther from the prediction in translation, or in rotation: the motion is the
        // likelier one (a moving object's points, noise).
        for r in [turned(forward(5.6), 6.6), turned(forward(4.6), 7.5)] {
            let j = check.judge(&measured(Some(r)), &m, Some(&prior));
            assert!(!j.rival, "{r:?}: {j:?}");
        }
        // Nearer, but within three of the motion's sigmas of it: the same motion.
        let j = check.judge(&measured(Some(turned(forward(4.9), 6.6))), &m, Some(&prior));
        assert!(!j.rival, "{j:?}");
        // Without a prediction there is nothing to prefer the rival by.
        let j = check.judge(&measured(Some(turned(forward(4.6), 6.6))), &m, None);
        assert!(!j.rival, "{j:?}");
    }
}
