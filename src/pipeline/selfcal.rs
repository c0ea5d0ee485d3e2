//! The self-calibration stage: the disparity offset δ of the rectified pair, the one
//! calibration error that scales the trajectory (Z = f·b / (d − δ)), estimated while the
//! odometry runs and applied to the geometry.
//!
//! What is estimated, and why this parametrisation: a right principal point off by c px and a
//! convergence angle (the right camera turned about its vertical axis) off by ψ shift every
//! rectified right column alike to first order, by c and f·ψ; only their sum δ is observable
//! from image motion, so δ (px) is the parameter, reported as both readings. The rows (pitch,
//! roll, cy) do not scale depths and are measured by the first pair's calibration check. The
//! baseline's length sets the scale itself and no camera-only method can observe it: it stays as
//! given.
//!
//! How it is observed: each `ok` pair's inliers are adjusted once more with δ free (the
//! two-view bundle adjustment, `motion::measure_disparity_offset`), which a near and a far
//! point moved by one rigid motion make observable. The pairs' measurements are fused into a
//! robust weighted mean (median / MAD gate, weights 1/σ²) with the calibration's prior,
//! N(0, `prior_sigma`²); its sigma is the larger of the information's and the measurements'
//! own scatter, doubled in variance because consecutive pairs share a frame. A pair that
//! cannot tell δ from the scale (a pure rotation, every point at one depth: a large σ) is not
//! used, and the estimate holds.
//!
//! This is an equivalent of estimating δ inside the sliding window as a parameter shared by
//! all its keyframes: a recursive, information-weighted fusion of the same pairwise evidence,
//! which keeps the window's problem, its cost and its results unchanged.

use nalgebra::{Isometry3, Matrix3, Rotation3, Vector3};

use super::calibration::RowFit;
use crate::geometry::camera::StereoRig;
use crate::geometry::RectifiedStereo;
use crate::motion::OffsetMeasurement;
use crate::params::SelfCalParams;

/// The most recent pair measurements kept: a slowly changing calibration (a warming rig) is
/// followed, and the fusion's work stays bounded.
const MAX_SAMPLES: usize = 1000;

/// What the self-calibration knows of the disparity offset.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct CalibrationEstimate {
    /// The estimated disparity offset δ (px, rectified): observed disparities are the true
    /// ones plus δ.
    pub disparity_offset_px: f64,
    /// Its standard deviation (px).
    pub disparity_offset_sigma_px: f64,
    /// δ as the right camera's convergence angle about its vertical axis (deg, δ = f·angle).
    pub convergence_deg: f64,
    /// Its standard deviation (deg).
    pub convergence_sigma_deg: f64,
    /// The offset the pipeline works with now (px); 0 until the first correction, and while
    /// the estimate is below `selfcal.min_correction_deg`.
    pub applied_px: f64,
    /// Frame (trajectory index) at which the correction was last applied, if ever.
    pub applied_at: Option<usize>,
    /// Frame at which a correction was first applied: the frames before it carry the
    /// calibration's error.
    pub first_applied_at: Option<usize>,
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
        // turn the camera by its noise: each part needs a sigma below MAX_ROW_SIGMA_*.
        if !(fit
            .sigma
            .iter()
            .all(|s| !s.is_finite() || s.to_degrees() <= MAX_ROW_SIGMA_DEG)
            && (!fit.shift_sigma_px.is_finite() || fit.shift_sigma_px <= MAX_ROW_SIGMA_PX))
        {
            return None;
        }
        let beyond = |v: f64, sigma: f64| if v.abs() > 3.0 * sigma { v } else { 0.0 };
        let (pitch, roll) = (
            beyond(fit.rotation[0], fit.sigma[0]),
            beyond(fit.rotation[2], fit.sigma[2]),
        );
        let shift = beyond(fit.shift_px, fit.shift_sigma_px);
        let mut applied = *fit;
        applied.rotation = [pitch, 0.0, roll];
        applied.shift_px = shift;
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
        let e_rect = Rotation3::new(omega).into_inner();
        let e = r_rect_right.transpose() * e_rect * r_rect_right;
        let r_told = rig.t_right_left.rotation.to_rotation_matrix().into_inner();
        let centre = -(r_told.transpose() * rig.t_right_left.translation.vector);
        let r_new = Rotation3::from_matrix_unchecked(e * r_told);
        let mut out = *rig;
        out.t_right_left = Isometry3::from_parts(
            (-(r_new * centre)).into(),
            nalgebra::UnitQuaternion::from_rotation_matrix(&r_new),
        );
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
        format!(
            "disparity offset {:+.3} ± {:.3} px (right camera {:+.4}° ± {:.4}° about its \
             vertical axis, or its cx {:+.3} px), {state} from {} pairs ({} held); applied \
             {:+.3} px{}",
            self.disparity_offset_px,
            self.disparity_offset_sigma_px,
            self.convergence_deg,
            self.convergence_sigma_deg,
            -self.disparity_offset_px,
            self.frames_used,
            self.frames_held,
            self.applied_px,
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
    /// What a user must know, if anything: a correction that was applied (the frames before
    /// it carry the calibration's scale error), an offset not observable enough to correct,
    /// or a calibration too far off to trust the correction.
    pub fn warning(&self) -> Option<String> {
        let told = format!(
            "{:+.3} ± {:.3} px, the right camera {:+.4}° about its vertical axis or its cx \
             {:+.3} px",
            self.disparity_offset_px,
            self.disparity_offset_sigma_px,
            self.convergence_deg,
            -self.disparity_offset_px
        );
        if let Some(why) = self.blocked {
            return (self.observed
                && self.disparity_offset_px.abs() > 2.0 * self.disparity_offset_sigma_px)
                .then(|| {
                    format!(
                        "self-calibration: the pairs show a disparity offset ({told}) but it is \
                         not corrected: {why}"
                    )
                });
        }
        if self.convergence_deg.abs() > 2.0 * self.prior_sigma_deg {
            return Some(format!(
                "self-calibration: the calibration looks far off (disparity offset {told}), \
                 beyond its prior of {}°: the trajectory's scale is doubtful; recalibrate the rig",
                self.prior_sigma_deg
            ));
        }
        match self.first_applied_at {
            Some(frame) if self.applied_px == 0.0 => Some(format!(
                "self-calibration: a correction applied from frame {frame} was withdrawn at \
                 frame {} as the estimate ({told}) fell within the smallest correction ({}°); \
                 the frames between carry it",
                self.applied_at.unwrap_or(frame),
                self.min_correction_deg
            )),
            Some(frame) if !self.converged => Some(format!(
                "self-calibration: corrected a disparity offset of {:+.3} px from frame {frame}, \
                 not yet converged ({told}); the frames before it, and the scale until it \
                 converges, carry the calibration's error",
                self.applied_px
            )),
            Some(frame) => Some(format!(
                "self-calibration: the calibration was off (disparity offset {told}) and is \
                 corrected from frame {frame}; the frames before it carry the uncorrected scale \
                 (--save-rig writes the refined rig)"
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

/// The self-calibration stage: the pairs' measurements in, the estimate and the offset to
/// apply out.
#[derive(Debug, Clone)]
pub(super) struct SelfCal {
    params: SelfCalParams,
    /// Rectified focal length (px).
    fx: f64,
    /// (δ measured on top of the geometry + the offset applied then, σ), oldest first.
    samples: Vec<(f64, f64)>,
    /// The offset applied now (px).
    applied: f64,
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
}

impl SelfCal {
    pub(super) fn new(params: SelfCalParams, fx: f64) -> Self {
        Self {
            params,
            fx,
            samples: Vec::new(),
            applied: 0.0,
            applied_at: None,
            first_applied_at: None,
            corrections: 0,
            held: 0,
            blocked: None,
            scratch: Vec::new(),
            rows: None,
        }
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
    /// offset applied now; returns the offset to apply from the next frame on when it has
    /// moved beyond its noise.
    pub(super) fn observe(&mut self, frame: usize, m: Option<OffsetMeasurement>) -> Option<f64> {
        let max_sigma = self.deg_to_px(self.params.max_pair_sigma_deg);
        match m {
            Some(m) if m.sigma.is_finite() && m.sigma > 0.0 && m.sigma <= max_sigma => {
                if self.samples.len() == MAX_SAMPLES {
                    self.samples.remove(0);
                }
                self.samples.push((self.applied + m.delta, m.sigma));
            }
            _ => {
                self.held += 1;
                return None;
            }
        }
        if self.samples.len() < self.params.min_pairs || self.blocked.is_some() {
            return None;
        }
        let mut scratch = std::mem::take(&mut self.scratch);
        let fused = self.fuse(&mut scratch);
        self.scratch = scratch;
        let (mean, sigma) = fused?;
        // Within the smallest correction the calibration stands as given. The estimate must
        // be beyond it by its noise to be applied, and within it by as much to be withdrawn,
        // so that an estimate near the limit does not switch on and off.
        let (band, k) = (
            self.deg_to_px(self.params.min_correction_deg),
            self.params.apply_sigmas * sigma,
        );
        let beyond = if self.applied == 0.0 {
            mean.abs() - k > band
        } else {
            mean.abs() + k >= band
        };
        let target = if beyond { mean } else { 0.0 };
        if (target - self.applied).abs() > k {
            self.applied = target;
            self.applied_at = Some(frame);
            self.first_applied_at.get_or_insert(frame);
            self.corrections += 1;
            return Some(target);
        }
        None
    }

    /// The fused estimate (mean, sigma) of the samples with the prior; `None` without
    /// samples.
    fn fuse(&self, scratch: &mut Vec<f64>) -> Option<(f64, f64)> {
        let n = self.samples.len();
        if n == 0 {
            return None;
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        scratch.clear();
        scratch.extend(self.samples.iter().map(|s| s.0));
        let med = median(scratch);
        scratch.clear();
        scratch.extend(self.samples.iter().map(|s| (s.0 - med).abs()));
        // 4 robust sigmas (1.4826 MAD), and never below each sample's own 3 sigma.
        let mad = 1.4826 * median(scratch);
        let gated = || {
            self.samples
                .iter()
                .filter(move |&&(d, s)| (d - med).abs() <= (4.0 * mad).max(3.0 * s))
        };
        let (mut sw, mut swx, mut kept) = (0.0, 0.0, 0usize);
        for &(d, s) in gated() {
            let w = 1.0 / (s * s);
            sw += w;
            swx += w * d;
            kept += 1;
        }
        if sw <= 0.0 {
            return None;
        }
        let mean = swx / sw;
        let scatter: f64 = gated().map(|&(d, s)| (d - mean).powi(2) / (s * s)).sum();
        // Variance of the weighted mean: from the information, or from the scatter (the
        // measurements' real spread), whichever is larger; consecutive pairs share a frame,
        // which doubles it.
        let info_var = 1.0 / sw;
        let scatter_var = if kept > 1 {
            scatter / ((kept - 1) as f64 * sw)
        } else {
            info_var
        };
        let var = 2.0 * info_var.max(scatter_var);
        // The calibration's prior, centred on δ = 0.
        let prior = self.deg_to_px(self.params.prior_sigma_deg).powi(2);
        let post_var = 1.0 / (1.0 / var + 1.0 / prior);
        Some((post_var * (mean / var), post_var.sqrt()))
    }

    /// What is known now.
    pub(super) fn estimate(&self) -> CalibrationEstimate {
        let prior = self.deg_to_px(self.params.prior_sigma_deg);
        let (mean, sigma) = self.fuse(&mut Vec::new()).unwrap_or((0.0, prior));
        let deg = |px: f64| (px / self.fx).to_degrees();
        CalibrationEstimate {
            disparity_offset_px: mean,
            disparity_offset_sigma_px: sigma,
            convergence_deg: deg(mean),
            convergence_sigma_deg: deg(sigma),
            applied_px: self.applied,
            applied_at: self.applied_at,
            first_applied_at: self.first_applied_at,
            corrections: self.corrections,
            frames_used: self.samples.len(),
            frames_held: self.held,
            converged: !self.samples.is_empty() && deg(sigma) < self.params.converged_sigma_deg,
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
        Some(OffsetMeasurement {
            delta,
            sigma,
            used: 100,
        })
    }

    #[test]
    fn fuses_applies_once_beyond_noise_and_holds_on_weak_pairs() {
        let p = SelfCalParams::default();
        let mut s = SelfCal::new(p, 700.0);
        let mut rng = crate::base::rng::SplitMix64::new(7);
        let mut applied = vec![];
        for k in 0..60 {
            // Pairs measure 1.2 px with 0.3 px of noise, on top of what is applied.
            let noise = 0.3 * (rng.uniform() * 2.0 - 1.0) * 3f64.sqrt();
            let now = s.estimate().applied_px;
            if let Some(a) = s.observe(k, m(1.2 - now + noise, 0.3)) {
                applied.push((k, a));
            }
        }
        // A pure rotation: a measurement that cannot tell (σ of 1°) is held.
        assert_eq!(s.observe(60, m(40.0, 12.0)), None);
        assert_eq!(s.observe(61, None), None);
        let e = s.estimate();
        assert_eq!(e.frames_held, 2);
        assert_eq!(e.frames_used, 60);
        assert!(
            (e.disparity_offset_px - 1.2).abs() < 3.0 * e.disparity_offset_sigma_px,
            "{e:?}"
        );
        assert!(e.disparity_offset_sigma_px < 0.1, "{e:?}");
        // Applied first once the minimum of pairs is in, and again only while it moves.
        assert_eq!(applied[0].0, p.min_pairs - 1);
        assert!(applied.len() <= 4, "{applied:?}");
        let want = format!("disparity offset {:+.3}", e.disparity_offset_px);
        assert!(e.summary().contains(&want), "{}", e.summary());
    }

    #[test]
    fn an_offset_below_the_smallest_correction_is_reported_not_applied() {
        // 0.15 px at f = 700 px is 0.012°, within the default 0.02°.
        for truth in [0.0, 0.15, -0.15] {
            let mut s = SelfCal::new(SelfCalParams::default(), 700.0);
            let mut rng = crate::base::rng::SplitMix64::new(3);
            for k in 0..200 {
                let noise = 0.3 * (rng.uniform() * 2.0 - 1.0) * 3f64.sqrt();
                assert_eq!(s.observe(k, m(truth + noise, 0.3)), None, "frame {k}");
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
            assert_eq!(s.observe(k, m(3.0, 12.0)), None);
        }
        let e = s.estimate();
        assert!(!e.observed && e.frames_held == p.min_pairs);
        assert!(
            e.warning().is_some_and(|w| w.contains("not observable")),
            "{e:?}"
        );
    }

    #[test]
    fn a_blocked_estimate_is_reported_never_applied() {
        let mut s = SelfCal::new(SelfCalParams::default(), 700.0);
        s.block("the rows are off");
        for k in 0..40 {
            assert_eq!(s.observe(k, m(-0.8, 0.2)), None);
        }
        let e = s.estimate();
        assert_eq!((e.corrections, e.applied_px), (0, 0.0));
        assert!((e.disparity_offset_px + 0.8).abs() < 0.05, "{e:?}");
        assert!(e
            .warning()
            .is_some_and(|w| w.contains("not corrected: the rows are off")));
    }
}
