//! The self-calibration stage: the disparity offset of the rectified pair, the one
//! calibration error that scales the trajectory (Z = f·b / (d − δ − κ·x_r²)), estimated while
//! the odometry runs and applied to the geometry.
//!
//! What is estimated, and why this parametrisation: a right principal point off by c px moves
//! every rectified right column alike, by c; a convergence angle (the right camera turned
//! about its vertical axis) off by ψ moves them by f·ψ·(1 + x_r²), x_r the right column's
//! normalised x. To first order the two are alike, and a constant offset alone cannot tell
//! them apart nor follow the turn across a wide image (a 0.1° turn of the hand-held rig's lens,
//! x_r up to 0.9, was read as 0.46 px of its 0.74 at the centre). The parameters are the
//! offset at the centre δ and its growth κ: δ = c + f·ψ, κ = f·ψ, so that both readings, ψ
//! = κ / f and c = δ − κ, are reported. The rows (pitch, roll, cy) do not scale depths and are
//! measured by the first pair's calibration check. The baseline's length sets the scale itself
//! and no camera-only method can observe it: it stays as given.
//!
//! How it is observed: each `ok` pair's inliers are adjusted once more with δ and κ free (the
//! two-view bundle adjustment, `motion::measure_disparity_offset`): a near and a far point
//! moved by one rigid motion make δ observable, a point seen at two columns and points across
//! the image make κ so. The pairs' measurements are fused into a robust information-weighted
//! mean (median / MAD gate on each part, weights the inverse covariances) with the
//! calibration's prior, N(0, `prior_sigma`²) on each; its covariance is the larger of the
//! information's and the measurements' own scatter, doubled because consecutive pairs share
//! a frame. A pair that cannot tell δ from the scale (a pure rotation, every point at one
//! depth: a large σ) is not used, and the estimate holds. Each part is applied once beyond
//! `selfcal.min_correction_deg` by `apply_sigmas` of its sigmas.
//!
//! This is an equivalent of estimating δ and κ inside the sliding window as parameters shared
//! by all its keyframes: a recursive, information-weighted fusion of the same pairwise
//! evidence, which keeps the window's problem, its cost and its results unchanged.

use nalgebra::{Isometry3, Matrix2, Matrix3, Rotation3, Vector2, Vector3};

use super::calibration::RowFit;
use crate::geometry::camera::StereoRig;
use crate::geometry::RectifiedStereo;
use crate::motion::OffsetMeasurement;
use crate::params::SelfCalParams;

/// The most recent pair measurements kept: a slowly changing calibration (a warming rig) is
/// followed, and the fusion's work stays bounded.
const MAX_SAMPLES: usize = 1000;

/// Sigmas beyond zero the pairs' estimate must be for a step to be reported at it before the
/// first correction (`SelfCal::provisional`): so few pairs cannot yet be gated by their median.
/// The true rig of tests/moving_object.rs, past a box that holds most of its matches, read
/// 1.29 ± 0.57 and 1.20 ± 0.42 px from its first pairs (2.3 and 2.9 sigmas): reported at them,
/// its 1.5 cm steps were 0.8 % and 1.1 % off instead of within 0.3 %.
const PROVISIONAL_SIGMAS: f64 = 3.0;

/// What the self-calibration knows of the disparity offset.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct CalibrationEstimate {
    /// The estimated disparity offset δ (px, rectified): observed disparities are the true
    /// ones plus δ + κ·x_r² (x_r the right column's normalised x; δ at the image's centre).
    pub disparity_offset_px: f64,
    /// Its standard deviation (px).
    pub disparity_offset_sigma_px: f64,
    /// The estimated growth κ of the offset towards the image's sides (px).
    pub disparity_curvature_px: f64,
    /// Its standard deviation (px).
    pub disparity_curvature_sigma_px: f64,
    /// κ as the right camera's turn about its vertical axis, the convergence (deg, κ =
    /// f·angle): the calibration's convergence is this much too small.
    pub convergence_deg: f64,
    /// Its standard deviation (deg).
    pub convergence_sigma_deg: f64,
    /// The rest of δ, δ - κ, as the right camera's principal point: its cx is told this much
    /// too large (rectified px).
    pub cx_error_px: f64,
    /// Its standard deviation (px).
    pub cx_error_sigma_px: f64,
    /// The offset the pipeline works with now (px); 0 until the first correction, and while
    /// the estimate is below `selfcal.min_correction_deg`.
    pub applied_px: f64,
    /// The growth of it the pipeline works with now (px), likewise; 0 while the convergence
    /// is not confirmed, when the offset is applied as a constant (δ with κ held at 0, what
    /// the pairs show on average).
    pub applied_curvature_px: f64,
    /// The convergence the first pair's rows read (deg; their x·y term), when they were fitted.
    pub convergence_from_rows_deg: Option<f64>,
    /// Its sigma (deg).
    pub convergence_from_rows_sigma_deg: f64,
    /// Whether the first pair's rows read the convergence the disparities' growth reads (two
    /// independent observations of one turn: the rows' beyond 3 of its sigmas, within 0.02°
    /// of sigma, and the two within 3 combined sigmas and 30 %): only then is κ applied.
    pub convergence_confirmed: bool,
    /// Frame (trajectory index) at which the correction was last applied, if ever.
    pub applied_at: Option<usize>,
    /// Frame at which a correction was first applied.
    pub first_applied_at: Option<usize>,
    /// The first frame whose step took the first correction's scale: the steps into the
    /// frames before it carry the calibration's error. With the sliding window, the frames
    /// after its fixed keyframe at the first correction were rescaled with it (1: every
    /// step); without, the correction starts with the step into `first_applied_at`, which
    /// is measured at it.
    pub rescaled_from: Option<usize>,
    /// Corrections applied so far.
    pub corrections: usize,
    /// Pairs whose measurement was used.
    pub frames_used: usize,
    /// `ok` pairs that could not tell δ from the scale (held).
    pub frames_held: usize,
    /// Whether the sigma is below `selfcal.converged_sigma_deg`.
    pub converged: bool,
    /// Whether enough pairs measured it (`selfcal.min_pairs`) to correct or confirm the
    /// calibration.
    pub observed: bool,
    /// The pairs it takes (`selfcal.min_pairs`).
    pub min_pairs: usize,
    /// Why no correction is applied whatever the estimate: the first pair's calibration
    /// check found the rows off, and disparities matched on wrong rows bias the offset
    /// (measured: a hand-held rig told 0.3° of roll estimates -0.8 px, which would take its
    /// drift from 1.5 % to 4.5 %).
    pub blocked: Option<&'static str>,
    /// The rectified focal length the angles are read with (px).
    pub focal_px: f64,
    /// The prior's sigma (deg): how far the calibration was trusted.
    pub prior_sigma_deg: f64,
    /// The smallest offset corrected (deg, `selfcal.min_correction_deg`).
    pub min_correction_deg: f64,
    /// The rows' correction made before the run started, if any.
    pub rows: Option<RowCorrection>,
}

/// The correction of the rows the first pair's calibration check led to: the right camera
/// turned against the calibration about its rectified x axis (pitch) and its optical axis
/// (roll), and its principal point's cy moved, as fitted to the rows of the stereo matches
/// ([`RowFit`]), and the pair rectified again with the corrected camera.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct RowCorrection {
    /// The turn applied about the rectified right camera's x axis (deg).
    pub pitch_deg: f64,
    /// Its sigma (deg; infinite when pitch was not fitted).
    pub pitch_sigma_deg: f64,
    /// The turn applied about its optical axis (deg).
    pub roll_deg: f64,
    /// Its sigma (deg).
    pub roll_sigma_deg: f64,
    /// The change applied to the right camera's cy (its pixels).
    pub cy_px: f64,
    /// Its sigma (px; infinite when the shift was not fitted).
    pub cy_sigma_px: f64,
    /// The turn about its vertical axis the rows' xy term reads as (deg; reported, not
    /// applied: see [`RowFit`]; the disparity offset corrects the convergence).
    pub yaw_from_rows_deg: f64,
    /// Its sigma (deg).
    pub yaw_from_rows_sigma_deg: f64,
    /// Whether the corrected rig was taken as an exactly rectified pair (it was one within
    /// the correction's sigmas): its images are used as they are, without resampling.
    pub rectified: bool,
    /// The largest row offset in the image before the correction (px, from the fit).
    pub rows_before_px: f64,
    /// The median row offset after it (px, measured again on the first pair).
    pub rows_after_px: f64,
    /// Matches the fit used.
    pub matches: usize,
}

impl RowCorrection {
    /// The correction `fit` warrants on `g` for a right camera of focal length `right_fy`
    /// (px): each of pitch, roll and shift kept when beyond 3 of its sigmas, and applied when
    /// they move a row by more than `min_px` somewhere in the image.
    pub(super) fn from_fit(
        fit: &RowFit,
        g: &RectifiedStereo,
        right_fy: f64,
        min_px: f64,
    ) -> Option<Self> {
        if fit.used < MIN_ROW_MATCHES {
            return None;
        }
        // A fit too loose to say much (matches that slide along edges, a weak texture) would
        // turn the camera by its noise: each part applied needs a sigma below
        // MAX_ROW_SIGMA_*. The convergence's is not one of them: it shows in the rows
        // through x·y alone, which a narrow field of view hardly spans (the paper's rig:
        // ± 0.03°, where pitch's is ± 0.001°).
        if !([fit.sigma[0], fit.sigma[2]]
            .iter()
            .all(|s| !s.is_finite() || s.to_degrees() <= MAX_ROW_SIGMA_DEG)
            && (!fit.shift_sigma_px.is_finite() || fit.shift_sigma_px <= MAX_ROW_SIGMA_PX))
        {
            return None;
        }
        let mut applied = fit.significant();
        applied.rotation[1] = 0.0;
        let [pitch, _, roll] = applied.rotation;
        let shift = applied.shift_px;
        let before = applied.max_row_offset_px(g);
        // A rectified row shift s is a right cy told too large by s·f_right/f_rect.
        let to_raw = right_fy / g.fy;
        (before > min_px).then(|| Self {
            pitch_deg: pitch.to_degrees(),
            pitch_sigma_deg: fit.sigma[0].to_degrees(),
            roll_deg: roll.to_degrees(),
            roll_sigma_deg: fit.sigma[2].to_degrees(),
            cy_px: shift * to_raw,
            cy_sigma_px: fit.shift_sigma_px * to_raw,
            yaw_from_rows_deg: fit.rotation[1].to_degrees(),
            yaw_from_rows_sigma_deg: fit.sigma[1].to_degrees(),
            rectified: false,
            rows_before_px: before,
            rows_after_px: f64::NAN,
            matches: fit.used,
        })
    }

    /// `rig` with its right camera turned by the correction (its centre kept) and its cy
    /// moved: `r_rect_right` is the rectifying rotation of the right camera the rows were
    /// measured in. A right camera turned by E' in rectified axes against the calibration is
    /// the calibrated one turned by E = Rᵀ E' R in its own (R = `r_rect_right`):
    /// R_right_left = E R_told. A result within 3 sigmas of an exactly rectified pair (same
    /// intrinsics, no distortion, no rotation, the baseline along x) is made that pair, and
    /// `self.rectified` says so: resampling images that need none only blurs them.
    pub(super) fn apply(&mut self, rig: &StereoRig, r_rect_right: &Matrix3<f64>) -> StereoRig {
        let omega = Vector3::new(self.pitch_deg, 0.0, self.roll_deg).map(f64::to_radians);
        let mut out = turn_right(rig, r_rect_right, &omega);
        out.right.cy += self.cy_px;
        self.rectified = false;
        if let Some(r) = self.as_rectified(&out) {
            self.rectified = true;
            out = r;
        }
        out
    }

    /// The exactly rectified pair `rig` is within 3 sigmas of the correction, if any (about
    /// the vertical axis, which it does not turn, 3 sigmas of the rows' reading of it).
    fn as_rectified(&self, rig: &StereoRig) -> Option<StereoRig> {
        let (l, r) = (&rig.left, &rig.right);
        let sigma_rad = |s: f64| 3.0 * if s.is_finite() { s.to_radians() } else { 0.0 };
        let angle_tol = [
            sigma_rad(self.pitch_sigma_deg),
            sigma_rad(self.yaw_from_rows_sigma_deg),
            sigma_rad(self.roll_sigma_deg),
        ];
        let cy_tol = 3.0
            * if self.cy_sigma_px.is_finite() {
                self.cy_sigma_px
            } else {
                0.0
            };
        let same = |a: f64, b: f64, tol: f64| (a - b).abs() <= tol + 1e-9 * l.fx;
        let t = rig.t_right_left.translation.vector;
        let b = t.norm();
        let angles = rig.t_right_left.rotation.scaled_axis();
        let fits = l.distortion.is_none()
            && r.distortion.is_none()
            && same(l.fx, r.fx, 0.0)
            && same(l.fy, r.fy, 0.0)
            && same(l.cx, r.cx, 0.0)
            && same(l.cy, r.cy, cy_tol)
            && (0..3).all(|i| angles[i].abs() <= angle_tol[i] + 1e-12)
            && t.x < 0.0
            && t.y.abs() <= angle_tol[2].max(angle_tol[0]) * b + 1e-9 * b
            && t.z.abs() <= angle_tol[1] * b + 1e-9 * b;
        fits.then(|| {
            let mut out = *rig;
            out.right = out.left;
            out.t_right_left = Isometry3::translation(-b, 0.0, 0.0);
            out
        })
    }

    /// One line: the parts applied and the rows before and after.
    pub fn summary(&self) -> String {
        self.describe()
            .trim_start_matches("corrected before the run: ")
            .to_string()
    }

    /// The words of the health check's warning for it: the parts applied.
    pub(super) fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.pitch_deg != 0.0 {
            parts.push(format!(
                "turned {:+.4}° ± {:.4}° about its x axis (pitch)",
                self.pitch_deg, self.pitch_sigma_deg
            ));
        }
        if self.roll_deg != 0.0 {
            parts.push(format!(
                "turned {:+.4}° ± {:.4}° about its optical axis (roll)",
                self.roll_deg, self.roll_sigma_deg
            ));
        }
        if self.cy_px != 0.0 {
            parts.push(format!(
                "cy moved {:+.2} ± {:.2} px",
                self.cy_px, self.cy_sigma_px
            ));
        }
        format!(
            "corrected before the run: right camera {}{}, from {} matches; rows off by up to \
             {:.2} px before, {:+.2} px (median) after",
            parts.join(", "),
            if self.rectified {
                " (a rectified pair within its sigmas: taken as one)"
            } else {
                ""
            },
            self.matches,
            self.rows_before_px,
            self.rows_after_px
        )
    }
}

/// `rig` with its right camera turned by `omega` (rad, rotation vector) in the rectified
/// right camera's axes, its centre kept. `r_rect_right` is the rectifying rotation of the
/// right camera: a turn E' in rectified axes is E = Rᵀ E' R in the camera's own (R =
/// `r_rect_right`), R_right_left = E R_told.
pub(super) fn turn_right(
    rig: &StereoRig,
    r_rect_right: &Matrix3<f64>,
    omega: &Vector3<f64>,
) -> StereoRig {
    let e_rect = Rotation3::new(*omega).into_inner();
    let e = r_rect_right.transpose() * e_rect * r_rect_right;
    let r_told = rig.t_right_left.rotation.to_rotation_matrix().into_inner();
    let centre = -(r_told.transpose() * rig.t_right_left.translation.vector);
    let r_new = Rotation3::from_matrix_unchecked(e * r_told);
    let mut out = *rig;
    out.t_right_left = Isometry3::from_parts(
        (-(r_new * centre)).into(),
        nalgebra::UnitQuaternion::from_rotation_matrix(&r_new),
    );
    out
}

/// The largest sigma of a turn in a row correction (deg).
const MAX_ROW_SIGMA_DEG: f64 = 0.02;

/// The largest sigma of the rows' shift in a row correction (px).
const MAX_ROW_SIGMA_PX: f64 = 0.5;

/// Matches a row correction needs.
const MIN_ROW_MATCHES: usize = 30;

impl CalibrationEstimate {
    /// One line: what was estimated and applied, and how sure.
    pub fn summary(&self) -> String {
        let state = if self.converged {
            "converged"
        } else if !self.observed {
            "not observed enough"
        } else {
            "not converged"
        };
        let rows = match self.convergence_from_rows_deg {
            Some(r) => format!(
                "the rows read {r:+.4}° ± {:.4}°",
                self.convergence_from_rows_sigma_deg
            ),
            None => "the rows were not fitted".into(),
        };
        let reading = if self.convergence_confirmed {
            format!(
                "the right camera's convergence {:+.4}° ± {:.4}° too small ({rows}: \
                 confirmed), its cx {:+.3} ± {:.3} px too large",
                self.convergence_deg,
                self.convergence_sigma_deg,
                self.cx_error_px,
                self.cx_error_sigma_px
            )
        } else {
            format!(
                "the growth reads a convergence {:+.4}° ± {:.4}° too small, not confirmed \
                 ({rows}): the offset is taken as constant",
                self.convergence_deg, self.convergence_sigma_deg
            )
        };
        format!(
            "disparity offset {:+.3} ± {:.3} px + {:+.3} ± {:.3} px·x² ({reading}), {state} \
             from {} pairs ({} held); applied {:+.3} px + {:+.3} px·x²{}",
            self.disparity_offset_px,
            self.disparity_offset_sigma_px,
            self.disparity_curvature_px,
            self.disparity_curvature_sigma_px,
            self.frames_used,
            self.frames_held,
            self.applied_px,
            self.applied_curvature_px,
            match (self.first_applied_at, self.applied_at) {
                (Some(first), Some(last)) if first != last => {
                    format!(" from frame {first} (last at {last})")
                }
                (_, Some(f)) => format!(" from frame {f}"),
                (_, None) if self.blocked.is_some() => " (not corrected: the rows are off)".into(),
                (_, None) if self.observed => format!(
                    " (the calibration is kept: corrections start at {}°)",
                    self.min_correction_deg
                ),
                (_, None) => String::new(),
            }
        ) + &self
            .rows
            .map_or_else(String::new, |c| format!("; rows: {}", c.summary()))
    }
}

impl CalibrationEstimate {
    /// Which frames the first correction did not reach.
    fn uncorrected(&self) -> String {
        match self.rescaled_from {
            Some(r) if r <= 1 => "every frame before it was rescaled with it".to_string(),
            Some(r) => format!(
                "the frames before {r} carry the calibration's scale error (those from {r} on \
                 were rescaled with it)"
            ),
            None => "the frames before it carry the calibration's scale error".to_string(),
        }
    }

    /// What a user must know, if anything: a correction that was applied (and which frames
    /// it did not reach), an offset not observable enough to correct,
    /// or a calibration too far off to trust the correction.
    pub fn warning(&self) -> Option<String> {
        let told = format!(
            "{:+.3} ± {:.3} px + {:+.3} ± {:.3} px·x²: {}",
            self.disparity_offset_px,
            self.disparity_offset_sigma_px,
            self.disparity_curvature_px,
            self.disparity_curvature_sigma_px,
            if self.convergence_confirmed {
                format!(
                    "the right camera's convergence {:+.4}° too small, its cx {:+.3} px too \
                     large",
                    self.convergence_deg, self.cx_error_px
                )
            } else {
                "a constant offset, the rows confirming no turn".to_string()
            }
        );
        if let Some(why) = self.blocked {
            return (self.observed
                && (self.disparity_offset_px.abs() > 2.0 * self.disparity_offset_sigma_px
                    || self.disparity_curvature_px.abs()
                        > 2.0 * self.disparity_curvature_sigma_px))
                .then(|| {
                    format!(
                        "self-calibration: the pairs show a disparity offset ({told}) but it is \
                         not corrected: {why}"
                    )
                });
        }
        let largest_deg = (self.disparity_offset_px.abs())
            .max(self.disparity_curvature_px.abs())
            .atan2(self.focal_px)
            .to_degrees();
        if largest_deg > 2.0 * self.prior_sigma_deg {
            return Some(format!(
                "self-calibration: the calibration looks far off (disparity offset {told}), \
                 beyond its prior of {}°: the trajectory's scale is doubtful; recalibrate the rig",
                self.prior_sigma_deg
            ));
        }
        match self.first_applied_at {
            Some(frame) if self.applied_px == 0.0 && self.applied_curvature_px == 0.0 => {
                Some(format!(
                    "self-calibration: a correction applied from frame {frame} was withdrawn at \
                 frame {} as the estimate ({told}) fell within the smallest correction ({}°); \
                 the frames between carry it",
                    self.applied_at.unwrap_or(frame),
                    self.min_correction_deg
                ))
            }
            Some(frame) if !self.converged => Some(format!(
                "self-calibration: corrected a disparity offset of {:+.3} px + {:+.3} px·x² from \
                 frame {frame}, not yet converged ({told}); {}, and until it converges the \
                 scale carries part of the calibration's error",
                self.applied_px,
                self.applied_curvature_px,
                self.uncorrected()
            )),
            Some(frame) => Some(format!(
                "self-calibration: the calibration was off (disparity offset {told}) and is \
                 corrected from frame {frame}; {} (--save-rig writes the refined rig)",
                self.uncorrected()
            )),
            // Early in a run nothing is said; once as many pairs as it takes have gone by
            // without enough measurements, it is.
            None if !self.observed && self.frames_used + self.frames_held >= self.min_pairs => {
                Some(format!(
                "self-calibration: the disparity offset was not observable enough to check the \
                 calibration ({} pairs used, {} held: a pure rotation or a scene at one depth \
                 says nothing of it); the scale rests on the calibration as given",
                    self.frames_used, self.frames_held
                ))
            }
            None => None,
        }
    }
}

/// A correction of the offsets ([`SelfCal::observe`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Correction {
    /// The offset and its growth (δ, κ, px) the geometry works with from now on.
    pub(super) offsets: Vector2<f64>,
    /// At the first correction, what it adds to the offsets the pair that led to it was
    /// measured with: that pair's own step is measured at it too (its two-view adjustment
    /// held at the corrected offsets), not in the geometry before, which carries the
    /// calibration's whole error (the car fed every 10th frame, told the right cx 1 px off,
    /// had that step 15 % short). Later corrections are small, within a few of the
    /// estimate's sigmas, and the step stays as measured: measured at them too, the car told
    /// its right camera turned 0.1° and 0.3° drifted 0.102 % and 0.056 % over 40 frames,
    /// against 0.075 % and 0.023 % (its true rig 0.068 %).
    pub(super) first_added: Option<Vector2<f64>>,
}

/// The self-calibration stage: the pairs' measurements in, the estimate and the offset to
/// apply out.
#[derive(Debug, Clone)]
pub(super) struct SelfCal {
    params: SelfCalParams,
    /// Rectified focal length (px).
    fx: f64,
    /// The pairs' measurements of (δ, κ) on top of what was applied then, plus it, oldest
    /// first.
    samples: Vec<Sample>,
    /// The offset and its growth applied now (px).
    applied: Vector2<f64>,
    applied_at: Option<usize>,
    first_applied_at: Option<usize>,
    corrections: usize,
    held: usize,
    /// Why corrections are not applied (see [`CalibrationEstimate::blocked`]).
    blocked: Option<&'static str>,
    /// Scratch of the fusion.
    scratch: Vec<f64>,
    /// The rows' correction made before the run.
    rows: Option<RowCorrection>,
    /// The first pair's rows' reading of the convergence (rad, as κ / f) and its sigma.
    rows_turn: Option<(f64, f64)>,
}

/// How far the rows' and the disparities' readings of the convergence may differ beyond
/// their sigmas, as a fraction of the disparities' (measured on the renders: the car told
/// 0.05-0.3° reads 5-18 % less from the disparities than from the rows, which read it to
/// 3 %). On real rectified pairs the two can disagree outright: KITTI_sequence_1 as
/// calibrated reads -0.54° ± 0.014° from the rows and -0.07° ± 0.006° from the disparities,
/// a pattern no turn makes, and its ground truth's scale agrees with the calibration's.
const CONFIRM_FRACTION: f64 = 0.3;

/// One pair's (δ, κ) with its information (the inverse of its covariance, 1/px²) and the
/// two parts' sigmas (px), computed once when it is taken.
#[derive(Debug, Clone, Copy)]
struct Sample {
    x: Vector2<f64>,
    info: Matrix2<f64>,
    sigma: [f64; 2],
}

/// The fused estimate of (δ, κ) and its covariance.
#[derive(Debug, Clone, Copy)]
struct Fused {
    mean: Vector2<f64>,
    cov: Matrix2<f64>,
}

impl Fused {
    fn sigma(&self, i: usize) -> f64 {
        self.cov[(i, i)].max(0.0).sqrt()
    }

    /// The constant offset: δ given κ = 0 (the Gaussian conditional), with κ held at 0.
    fn constant(&self) -> Self {
        let c = &self.cov;
        let (gain, var) = if c[(1, 1)] > 0.0 {
            (
                c[(0, 1)] / c[(1, 1)],
                c[(0, 0)] - c[(0, 1)] * c[(0, 1)] / c[(1, 1)],
            )
        } else {
            (0.0, c[(0, 0)])
        };
        Self {
            mean: Vector2::new(self.mean[0] - gain * self.mean[1], 0.0),
            cov: Matrix2::new(var.max(0.0), 0.0, 0.0, 0.0),
        }
    }
}

impl SelfCal {
    pub(super) fn new(params: SelfCalParams, fx: f64) -> Self {
        Self {
            params,
            fx,
            samples: Vec::new(),
            applied: Vector2::zeros(),
            applied_at: None,
            first_applied_at: None,
            corrections: 0,
            held: 0,
            blocked: None,
            scratch: Vec::new(),
            rows: None,
            rows_turn: None,
        }
    }

    /// Records the first pair's rows' reading of the convergence: `turn` (rad, as κ / f) ±
    /// `sigma`.
    pub(super) fn set_rows_turn(&mut self, turn: f64, sigma: f64) {
        self.rows_turn = Some((turn, sigma));
    }

    /// Whether the rows confirm the convergence `f` reads (see [`CONFIRM_FRACTION`]): a fit
    /// of the rows precise enough for a correction of its own (`MAX_ROW_SIGMA_DEG`) that
    /// sees a turn beyond 3 of its sigmas, which agrees with κ / f within 3 of their combined
    /// sigmas and the fraction.
    fn confirmed(&self, f: &Fused) -> bool {
        let Some((rows, rows_sigma)) = self.rows_turn else {
            return false;
        };
        let (turn, sigma) = (f.mean[1] / self.fx, f.sigma(1) / self.fx);
        rows_sigma.to_degrees() <= MAX_ROW_SIGMA_DEG
            && rows.abs() > 3.0 * rows_sigma
            && (rows - turn).abs() <= 3.0 * rows_sigma.hypot(sigma) + CONFIRM_FRACTION * turn.abs()
    }

    /// Records the rows' correction made before the run.
    pub(super) fn set_rows(&mut self, rows: RowCorrection) {
        self.rows = Some(rows);
    }

    /// The parameters.
    pub(super) fn params(&self) -> &SelfCalParams {
        &self.params
    }

    /// No correction from now on (the offset is still estimated and reported): `why` says
    /// what makes the measurements untrustworthy.
    pub(super) fn block(&mut self, why: &'static str) {
        self.blocked = Some(why);
    }

    fn deg_to_px(&self, deg: f64) -> f64 {
        self.fx * deg.to_radians()
    }

    /// Takes the measurement of an `ok` frame (`frame`, its trajectory index), made with the
    /// offset applied now; returns the correction to apply when the estimate has moved beyond
    /// its noise from the offsets applied.
    pub(super) fn observe(
        &mut self,
        frame: usize,
        m: Option<OffsetMeasurement>,
    ) -> Option<Correction> {
        let max_sigma = self.deg_to_px(self.params.max_pair_sigma_deg);
        match m {
            Some(m)
                if m.sigma.is_finite()
                    && m.sigma > 0.0
                    && m.sigma <= max_sigma
                    && m.curvature_sigma.is_finite()
                    && m.covariance.determinant() > 0.0 =>
            {
                let Some(info) = m.covariance.try_inverse() else {
                    self.held += 1;
                    return None;
                };
                if self.samples.len() == MAX_SAMPLES {
                    self.samples.remove(0);
                }
                let c = &m.covariance;
                self.samples.push(Sample {
                    x: self.applied + Vector2::new(m.delta, m.curvature),
                    info,
                    sigma: [c[(0, 0)].max(0.0).sqrt(), c[(1, 1)].max(0.0).sqrt()],
                });
            }
            _ => {
                self.held += 1;
                return None;
            }
        }
        if self.samples.len() < self.params.min_pairs || self.blocked.is_some() {
            return None;
        }
        let f = self.fused_to_apply()?;
        // Within the smallest correction the calibration stands as given, part by part. A
        // part must be beyond it by its noise to be applied, and within it by as much to be
        // withdrawn, so that an estimate near the limit does not switch on and off.
        let band = self.deg_to_px(self.params.min_correction_deg);
        let mut target = Vector2::zeros();
        let mut moved = false;
        for i in 0..2 {
            // A part known less well than the smallest correction cannot be corrected by it
            // (the true rig of tests/moving_object.rs, past a box that holds most of its
            // matches, read +1.2 ± 0.35 px from its first 3 pairs): it stays as it is.
            if f.sigma(i) > band {
                target[i] = self.applied[i];
                continue;
            }
            let k = self.params.apply_sigmas * f.sigma(i);
            let beyond = if self.applied[i] == 0.0 {
                f.mean[i].abs() - k > band
            } else {
                f.mean[i].abs() + k >= band
            };
            target[i] = if beyond { f.mean[i] } else { 0.0 };
            moved |= (target[i] - self.applied[i]).abs() > k;
        }
        if !moved {
            return None;
        }
        let first_added = self
            .first_applied_at
            .is_none()
            .then(|| target - self.applied);
        self.applied = target;
        self.applied_at = Some(frame);
        self.first_applied_at.get_or_insert(frame);
        self.corrections += 1;
        Some(Correction {
            offsets: target,
            first_added,
        })
    }

    /// The offsets (δ, κ, px) the pairs measured so far show, before the first correction
    /// while fewer than `selfcal.min_pairs` have: each part where it is beyond the smallest
    /// correction and `PROVISIONAL_SIGMAS` of its sigma (κ only when confirmed, else the constant
    /// offset), else 0; `None` when neither part is, or once the correction decides (a
    /// correction applied, enough pairs, or blocked). A step measured now at the
    /// calibration's offsets carries its whole scale error, which the pairs already show:
    /// the car told 0.3° of convergence reported its first two steps 8.9 % and 10.3 % short
    /// at the calibration's offsets; at the offset its pairs show they are 1.5 % and 1.2 %
    /// off.
    pub(super) fn provisional(&mut self) -> Option<Vector2<f64>> {
        if self.first_applied_at.is_some()
            || self.blocked.is_some()
            || self.samples.len() >= self.params.min_pairs
        {
            return None;
        }
        let f = self.fused_to_apply()?;
        let band = self.deg_to_px(self.params.min_correction_deg);
        let mut target = Vector2::zeros();
        for i in 0..2 {
            if f.mean[i].abs() > band.max(PROVISIONAL_SIGMAS * f.sigma(i)) {
                target[i] = f.mean[i];
            }
        }
        (target != Vector2::zeros()).then_some(target)
    }

    /// The fused estimate as it would be applied: an unconfirmed growth is not, and the
    /// offset is then taken as constant. `None` without samples.
    fn fused_to_apply(&mut self) -> Option<Fused> {
        let mut scratch = std::mem::take(&mut self.scratch);
        let fused = self.fuse(&mut scratch);
        self.scratch = scratch;
        let f = fused?;
        Some(if self.confirmed(&f) { f } else { f.constant() })
    }

    /// The fused estimate of the samples with the prior; `None` without samples.
    fn fuse(&self, scratch: &mut Vec<f64>) -> Option<Fused> {
        let n = self.samples.len();
        if n == 0 {
            return None;
        }
        // Each part's median and robust spread (1.4826 MAD).
        let mut centre = [0.0; 2];
        let mut spread = [0.0; 2];
        for i in 0..2 {
            let median = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            scratch.clear();
            scratch.extend(self.samples.iter().map(|s| s.x[i]));
            centre[i] = median(scratch);
            scratch.clear();
            scratch.extend(self.samples.iter().map(|s| (s.x[i] - centre[i]).abs()));
            spread[i] = 1.4826 * median(scratch);
        }
        // Within 4 robust sigmas of the median in each part, and never below each sample's
        // own 3 sigma.
        let gated = || {
            self.samples.iter().filter(move |s| {
                (0..2)
                    .all(|i| (s.x[i] - centre[i]).abs() <= (4.0 * spread[i]).max(3.0 * s.sigma[i]))
            })
        };
        let (mut info, mut weighted, mut kept) = (Matrix2::zeros(), Vector2::zeros(), 0usize);
        for s in gated() {
            info += s.info;
            weighted += s.info * s.x;
            kept += 1;
        }
        let info_cov = info.try_inverse()?;
        let mean = info_cov * weighted;
        let scatter: f64 = gated()
            .map(|s| {
                let r = s.x - mean;
                (r.transpose() * s.info * r)[0]
            })
            .sum();
        // Covariance of the weighted mean: from the information, or from the scatter (the
        // measurements' real spread: χ² over its 2 (kept - 1) degrees of freedom), whichever
        // is larger; consecutive pairs share a frame, which doubles it.
        let factor = if kept > 1 {
            (scatter / (2 * (kept - 1)) as f64).max(1.0)
        } else {
            1.0
        };
        let cov = info_cov * (2.0 * factor);
        // The calibration's prior, centred on the calibration (δ = κ = 0), of one spread in
        // each part.
        let prior = self.deg_to_px(self.params.prior_sigma_deg).powi(2);
        let data_info = cov.try_inverse()?;
        let post = (data_info + Matrix2::identity() / prior).try_inverse()?;
        Some(Fused {
            mean: post * (data_info * mean),
            cov: post,
        })
    }

    /// What is known now.
    pub(super) fn estimate(&self) -> CalibrationEstimate {
        let prior = self.deg_to_px(self.params.prior_sigma_deg);
        let f = self.fuse(&mut Vec::new()).unwrap_or(Fused {
            mean: Vector2::zeros(),
            cov: Matrix2::identity() * prior * prior,
        });
        let deg = |px: f64| (px / self.fx).to_degrees();
        let cx_var = f.cov[(0, 0)] + f.cov[(1, 1)] - 2.0 * f.cov[(0, 1)];
        let confirmed = !self.samples.is_empty() && self.confirmed(&f);
        CalibrationEstimate {
            disparity_offset_px: f.mean[0],
            disparity_offset_sigma_px: f.sigma(0),
            disparity_curvature_px: f.mean[1],
            disparity_curvature_sigma_px: f.sigma(1),
            convergence_deg: deg(f.mean[1]),
            convergence_sigma_deg: deg(f.sigma(1)),
            cx_error_px: f.mean[0] - f.mean[1],
            cx_error_sigma_px: cx_var.max(0.0).sqrt(),
            applied_px: self.applied[0],
            applied_curvature_px: self.applied[1],
            convergence_from_rows_deg: self.rows_turn.map(|(t, _)| t.to_degrees()),
            convergence_from_rows_sigma_deg: self
                .rows_turn
                .map_or(f64::NAN, |(_, s)| s.to_degrees()),
            convergence_confirmed: confirmed,
            applied_at: self.applied_at,
            first_applied_at: self.first_applied_at,
            rescaled_from: None,
            corrections: self.corrections,
            frames_used: self.samples.len(),
            frames_held: self.held,
            converged: !self.samples.is_empty()
                && deg(f.sigma(0).max(f.sigma(1))) < self.params.converged_sigma_deg,
            focal_px: self.fx,
            prior_sigma_deg: self.params.prior_sigma_deg,
            min_correction_deg: self.params.min_correction_deg,
            observed: self.samples.len() >= self.params.min_pairs,
            min_pairs: self.params.min_pairs,
            blocked: self.blocked,
            rows: self.rows,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_correction_turns_the_told_rig_back_to_the_true_one() {
        // A rectified pair told with its right camera turned 0.3° about x and 0.2° about z,
        // its cy 1.5 px off; the correction of the opposite turn and shift (rectified axes
        // are the camera's here) gives the true rig, exactly once taken as rectified.
        let cam =
            crate::geometry::camera::Camera::new(700.0, 700.0, 600.0, 180.0, 1200, 360).unwrap();
        let t = Isometry3::translation(-0.5, 0.0, 0.0).to_homogeneous();
        let truth = StereoRig::new(cam, cam, &t).unwrap();
        let q = nalgebra::UnitQuaternion::from_scaled_axis(
            Vector3::new(0.3, 0.0, 0.2).map(f64::to_radians),
        );
        let mut told = truth;
        told.t_right_left = Isometry3::from_parts(
            (q * truth.t_right_left.translation.vector).into(),
            q * truth.t_right_left.rotation,
        );
        told.right.cy += 1.5;
        let mut c = RowCorrection {
            pitch_deg: -0.3,
            pitch_sigma_deg: 0.001,
            roll_deg: -0.2,
            roll_sigma_deg: 0.001,
            cy_px: -1.5,
            cy_sigma_px: 0.01,
            yaw_from_rows_deg: 0.0,
            yaw_from_rows_sigma_deg: 0.005,
            rectified: false,
            rows_before_px: 4.0,
            rows_after_px: 0.0,
            matches: 100,
        };
        // Turns compose: with the rectifying rotation of the told rig the pair is back to
        // within rounding of the truth, then snapped to it.
        let r = crate::rectify::Rectifier::new(&told).unwrap().r_rect_right;
        let back = c.apply(&told, &r);
        assert!(c.rectified);
        // The baseline is the told rig's length, to rounding.
        assert_eq!((back.left, back.right), (truth.left, truth.right));
        assert_eq!(back.t_right_left.rotation, truth.t_right_left.rotation);
        assert!(
            (back.t_right_left.translation.vector - truth.t_right_left.translation.vector).norm()
                < 1e-12
        );
        assert!(c.summary().contains("-0.3000°"), "{}", c.summary());
        // A correction that leaves the pair beyond its sigmas of rectified is kept as it is.
        c.pitch_deg = -0.25;
        let near = c.apply(&told, &r);
        assert!(!c.rectified);
        let angle = (near.t_right_left.rotation.inverse() * truth.t_right_left.rotation).angle();
        assert!((angle.to_degrees() - 0.05).abs() < 0.005, "{angle}");
        assert!((near.right.cy - truth.right.cy).abs() < 1e-12);
    }

    fn m(delta: f64, sigma: f64) -> Option<OffsetMeasurement> {
        // No growth across the image, measured 1.5x less well than the offset.
        Some(OffsetMeasurement {
            delta,
            sigma,
            curvature: 0.0,
            curvature_sigma: 1.5 * sigma,
            covariance: Matrix2::new(sigma * sigma, 0.0, 0.0, 2.25 * sigma * sigma),
            used: 100,
            motion: Isometry3::identity(),
            motion_gain: nalgebra::SMatrix::zeros(),
        })
    }

    #[test]
    fn fuses_applies_once_beyond_noise_and_holds_on_weak_pairs() {
        let p = SelfCalParams::default();
        let mut s = SelfCal::new(p, 700.0);
        let mut rng = crate::base::rng::SplitMix64::new(7);
        let mut applied = vec![];
        for k in 0..60 {
            // Pairs measure 1.2 px with 0.2 px of noise, on top of what is applied.
            let noise = 0.2 * (rng.uniform() * 2.0 - 1.0) * 3f64.sqrt();
            let now = s.estimate().applied_px;
            if let Some(a) = s.observe(k, m(1.2 - now + noise, 0.2)).map(|c| c.offsets) {
                applied.push((k, a));
            }
        }
        // A pure rotation: a measurement that cannot tell (σ of 1°) is held.
        assert_eq!(s.observe(60, m(40.0, 12.0)).map(|c| c.offsets), None);
        assert_eq!(s.observe(61, None).map(|c| c.offsets), None);
        let e = s.estimate();
        assert_eq!(e.frames_held, 2);
        assert_eq!(e.frames_used, 60);
        assert!(
            (e.disparity_offset_px - 1.2).abs() < 3.0 * e.disparity_offset_sigma_px,
            "{e:?}"
        );
        assert!(e.disparity_offset_sigma_px < 0.1, "{e:?}");
        // Applied first once the minimum of pairs is in (its sigma, 0.16 px, below the
        // smallest correction, 0.24 px), and again only while it moves.
        assert_eq!(applied[0].0, p.min_pairs - 1);
        assert!(applied.len() <= 4, "{applied:?}");
        let want = format!("disparity offset {:+.3}", e.disparity_offset_px);
        assert!(e.summary().contains(&want), "{}", e.summary());
    }

    #[test]
    fn a_growth_is_applied_only_when_the_rows_confirm_the_turn() {
        // Pairs that read a turn of 0.1° at f = 700 px (δ = κ = 1.22 px) with 0.2 / 0.3 px of
        // noise, anti-correlated as the bundle adjustment's are.
        let (f, psi) = (700.0, 0.1f64.to_radians());
        let k = f * psi;
        let pair = |rng: &mut crate::base::rng::SplitMix64, applied: Vector2<f64>| {
            let (a, b) = (rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0);
            let noise = Vector2::new(0.2 * a, 0.3 * b) * 3f64.sqrt();
            let x = Vector2::new(k, k) - applied + noise;
            Some(OffsetMeasurement {
                delta: x[0],
                sigma: 0.2,
                curvature: x[1],
                curvature_sigma: 0.3,
                covariance: Matrix2::new(0.04, -0.018, -0.018, 0.09),
                used: 100,
                motion: Isometry3::identity(),
                motion_gain: nalgebra::SMatrix::zeros(),
            })
        };
        for (rows, confirmed) in [
            // The rows read the same turn: both parts are applied.
            (Some((psi * 1.05, 0.005f64.to_radians())), true),
            // They read none, or another (a real rig's x·y pattern), or too loosely.
            (Some((0.0, 0.005f64.to_radians())), false),
            (Some((psi * 5.0, 0.005f64.to_radians())), false),
            (Some((psi, 0.04f64.to_radians())), false),
            (None, false),
        ] {
            let mut s = SelfCal::new(SelfCalParams::default(), f);
            if let Some((t, sigma)) = rows {
                s.set_rows_turn(t, sigma);
            }
            let mut rng = crate::base::rng::SplitMix64::new(11);
            for frame in 0..80 {
                let applied =
                    Vector2::new(s.estimate().applied_px, s.estimate().applied_curvature_px);
                s.observe(frame, pair(&mut rng, applied));
            }
            let e = s.estimate();
            assert_eq!(
                e.convergence_confirmed,
                confirmed,
                "{rows:?}: {}",
                e.summary()
            );
            assert!((e.convergence_deg - 0.1).abs() < 0.01, "{}", e.summary());
            if confirmed {
                assert!((e.applied_curvature_px - k).abs() < 0.15, "{}", e.summary());
                assert!((e.applied_px - k).abs() < 0.15, "{}", e.summary());
                assert!(e.summary().contains("confirmed)"), "{}", e.summary());
            } else {
                // The constant offset the pairs show, δ given κ = 0: δ - ρ σ_δ/σ_κ κ with
                // the measurements' correlation, 1.22 + 0.2·1.22 = 1.47 px.
                assert_eq!(e.applied_curvature_px, 0.0, "{}", e.summary());
                assert!((e.applied_px - 1.2 * k).abs() < 0.15, "{}", e.summary());
                assert!(e.summary().contains("taken as constant"), "{}", e.summary());
            }
        }
    }

    #[test]
    fn an_offset_known_less_well_than_the_smallest_correction_is_not_applied() {
        // 1.2 px measured by pairs of 0.6 px sigma: beyond the smallest correction (0.24 px at
        // f = 700 px) by 2 sigmas from the fourth pair on, but not known to 0.24 px until
        // some 12 pairs.
        let mut s = SelfCal::new(SelfCalParams::default(), 700.0);
        let mut first = None;
        for k in 0..40 {
            let now = s.estimate().applied_px;
            if s.observe(k, m(1.2 - now, 0.6)).map(|c| c.offsets).is_some() && first.is_none() {
                first = Some((k, s.estimate()));
            }
        }
        let (k, e) = first.expect("applied once known");
        assert!(k >= 8, "applied at {k}: {}", e.summary());
        assert!(e.disparity_offset_sigma_px <= 0.245, "{}", e.summary());
    }

    #[test]
    fn an_offset_below_the_smallest_correction_is_reported_not_applied() {
        // 0.15 px at f = 700 px is 0.012°, within the default 0.02°.
        for truth in [0.0, 0.15, -0.15] {
            let mut s = SelfCal::new(SelfCalParams::default(), 700.0);
            let mut rng = crate::base::rng::SplitMix64::new(3);
            for k in 0..200 {
                let noise = 0.3 * (rng.uniform() * 2.0 - 1.0) * 3f64.sqrt();
                assert_eq!(
                    s.observe(k, m(truth + noise, 0.3)).map(|c| c.offsets),
                    None,
                    "frame {k}"
                );
            }
            let e = s.estimate();
            assert_eq!(e.corrections, 0);
            assert!((e.disparity_offset_px - truth).abs() < 0.1, "{e:?}");
            assert!(
                e.summary().contains("the calibration is kept"),
                "{}",
                e.summary()
            );
            assert_eq!(e.warning(), None);
        }
    }

    #[test]
    fn pairs_that_cannot_tell_are_held_and_said_once_enough_have_gone_by() {
        let p = SelfCalParams::default();
        let mut s = SelfCal::new(p, 700.0);
        for k in 0..p.min_pairs {
            assert_eq!(s.estimate().warning(), None, "early, frame {k}");
            // A pure rotation: σ of 1°, far above selfcal.max_pair_sigma_deg.
            assert_eq!(s.observe(k, m(3.0, 12.0)).map(|c| c.offsets), None);
        }
        let e = s.estimate();
        assert!(!e.observed && e.frames_held == p.min_pairs);
        assert!(
            e.warning().is_some_and(|w| w.contains("not observable")),
            "{e:?}"
        );
    }

    #[test]
    fn before_the_first_correction_a_clear_offset_is_provisional() {
        // f = 700 px: the smallest correction is 0.24 px. One pair of 1.2 ± 0.2 px (0.28 px
        // fused: doubled for the shared frames) is beyond it and 3 sigmas; one of 0.3 px is
        // not, nor one of 1.2 ± 0.3 px (0.42 px fused).
        let mut s = SelfCal::new(SelfCalParams::default(), 700.0);
        assert_eq!(s.provisional(), None, "nothing measured yet");
        assert!(
            s.observe(1, m(1.2, 0.2)).is_none(),
            "one pair corrects nothing"
        );
        let p = s.provisional().expect("a clear offset");
        assert!((p[0] - 1.2).abs() < 0.05 && p[1] == 0.0, "{p:?}");
        for weak in [m(0.3, 0.2), m(1.2, 0.3)] {
            let mut s = SelfCal::new(SelfCalParams::default(), 700.0);
            s.observe(1, weak);
            assert_eq!(s.provisional(), None, "{weak:?}");
        }
        // Blocked: the offset is never applied, provisionally neither.
        let mut b = SelfCal::new(SelfCalParams::default(), 700.0);
        b.block("the rows are off");
        b.observe(1, m(1.2, 0.2));
        assert_eq!(b.provisional(), None);
        // Once the correction decides (here: applied at the third pair), nothing provisional.
        s.observe(2, m(1.2, 0.2));
        assert!(
            s.observe(3, m(1.2, 0.2)).is_some(),
            "{}",
            s.estimate().summary()
        );
        assert_eq!(s.provisional(), None);
    }

    #[test]
    fn a_blocked_estimate_is_reported_never_applied() {
        let mut s = SelfCal::new(SelfCalParams::default(), 700.0);
        s.block("the rows are off");
        for k in 0..40 {
            assert_eq!(s.observe(k, m(-0.8, 0.2)).map(|c| c.offsets), None);
        }
        let e = s.estimate();
        assert_eq!((e.corrections, e.applied_px), (0, 0.0));
        assert!((e.disparity_offset_px + 0.8).abs() < 0.05, "{e:?}");
        assert!(e
            .warning()
            .is_some_and(|w| w.contains("not corrected: the rows are off")));
    }
}
