//! The check of a run's first pair against the calibration: rows must agree after
//! rectification and disparities must be positive. Swapped images are an error that names the
//! fix; a calibration that does not fit is a warning with the numbers (`CalibrationHealth`).

use super::frame::FrameData;
use crate::base::error::{Error, Result};
use crate::base::image::ImageView;
use crate::features::harris::Corner;
use crate::features::lk::{LkParams, LkRefiner};
use crate::features::ncc::{MatchScratch, StereoMatcher};
use crate::geometry::RectifiedStereo;
use nalgebra::{Matrix3, Vector3};

/// The calibration check of a run's first pair, with its refiner.
#[derive(Debug, Clone)]
pub(super) struct HealthCheck {
    lk: LkRefiner,
    g: RectifiedStereo,
    /// Largest disparity searched, of either sign (px).
    max_shift: usize,
    /// `stereo.min_score`.
    min_score: f32,
}

impl HealthCheck {
    /// Works from now on in `g` (the same pair with another disparity offset).
    pub(super) fn set_geometry(&mut self, g: RectifiedStereo) {
        self.g = g;
    }

    pub(super) fn new(
        lk: LkParams,
        g: RectifiedStereo,
        max_disparity: Option<usize>,
        min_score: f32,
    ) -> Self {
        Self {
            lk: LkRefiner::new(lk),
            g,
            max_shift: max_disparity.unwrap_or(g.width),
            min_score,
        }
    }

    /// Measures how well the calibration fits the pair last detected (`frame`, with
    /// `corners` from it): up to 300 corners are matched over disparities of either sign on
    /// their own row, then refined in 2-D by Lucas-Kanade, which gives how far their rows
    /// disagree after rectification. Most disparities negative: the images are swapped, an
    /// error that says so. When the rows look off (the check warns, the rows' fit of the
    /// matches shows a turn or shift that moves a row by more than `MAX_ROW_ERROR_PX`, or
    /// fewer than `BAND_TRIGGER` of the corners matched on their row), the corners are
    /// matched again across a band of rows (`row_band`), so that rows several pixels off
    /// are still measured. The offsets are fitted by the right camera's small rotation
    /// (`RowFit`).
    pub(super) fn measure(
        &mut self,
        matcher: &StereoMatcher,
        corners: &[Corner],
        frame: &FrameData,
    ) -> Result<CalibrationHealth> {
        let (lv, rv) = (frame.left.view()?, frame.right.view()?);
        let max_shift = self.max_shift;
        let step = corners.len().div_ceil(300).max(1);
        let (mut pos, mut neg) = (0usize, 0usize);
        // (x, y, row offset, right x) of each match refined in 2-D.
        let mut rows: Vec<RowSample> = Vec::new();
        let mut scratch = MatchScratch::default();
        let sampled = corners.len().div_ceil(step);
        for c in corners.iter().step_by(step) {
            let (x, y) = (c.ix as usize, c.iy as usize);
            let Some(d) = matcher.signed_disparity_on(
                [&frame.left, &frame.right],
                &mut scratch,
                x,
                y,
                max_shift,
            ) else {
                continue;
            };
            if d <= -0.5 {
                neg += 1;
                continue;
            }
            if d < 0.5 {
                continue;
            }
            pos += 1;
            let (xf, yf) = (x as f32, y as f32);
            rows.extend(self.refined(&lv, &rv, (xf, yf), (xf - d, yf), f32::INFINITY));
        }
        let decided = pos + neg;
        if decided >= 20 && neg * 10 > decided * 6 {
            return Err(Error::InvalidInput(format!(
                "left and right look swapped: {neg} of {decided} stereo matches have negative \
                 disparity (the scene appears shifted right in the right image); swap the left \
                 and right images (--left and --right)"
            )));
        }
        let negative_fraction = if decided > 0 {
            neg as f64 / decided as f64
        } else {
            f64::NAN
        };
        let mut h = self.summarise(&rows, sampled, negative_fraction, 0);
        // Matched on their rows, the corners keep only where the rows are off by a pixel or
        // so: a turn those matches show at all is larger across the image (the paper's rig
        // told 0.3° of roll, 3.6 px at its sides, reads 0.07° from them, with a median of
        // 0.04 px and 69 of 208 matched).
        let turned = h.row_fit.is_some_and(|f| {
            f.significant().max_row_offset_px(&self.g) > CalibrationHealth::MAX_ROW_ERROR_PX
        });
        if h.warning.is_some() || turned || (rows.len() as f64) < BAND_TRIGGER * sampled as f64 {
            let band = self.row_band();
            let banded = self.band_rows(matcher, corners, frame, step, band)?;
            if banded.len() > rows.len() {
                h = CalibrationHealth {
                    matched_on_rows: rows.len(),
                    ..self.summarise(&banded, sampled, negative_fraction, band)
                };
            }
        }
        Ok(h)
    }

    /// Rows searched either side of a corner's own when the rows look off: a turn of the
    /// right camera by `MAX_ROW_ERROR_DEG` about its x axis, at least 2 px.
    pub(super) fn row_band(&self) -> usize {
        let b = self.g.fy * MAX_ROW_ERROR_DEG.to_radians().tan();
        (b.ceil() as usize).clamp(2, self.g.height / 8 + 2)
    }

    /// Every `step`-th corner matched across the rows within `band` of its own (positive
    /// disparities up to the largest searched), then refined in 2-D from the best row.
    fn band_rows(
        &mut self,
        matcher: &StereoMatcher,
        corners: &[Corner],
        frame: &FrameData,
        step: usize,
        band: usize,
    ) -> Result<Vec<RowSample>> {
        let (lv, rv) = (frame.left.view()?, frame.right.view()?);
        let mut scratch = MatchScratch::default();
        let mut rows = Vec::new();
        for c in corners.iter().step_by(step) {
            let (x, y) = (c.ix as usize, c.iy as usize);
            let Some(m) = matcher.band_match_on(
                [&frame.left, &frame.right],
                &mut scratch,
                (x, y),
                band,
                (1, self.max_shift),
            ) else {
                continue;
            };
            let (xf, yf) = (x as f32, y as f32);
            let start = (xf - m.disparity, yf + m.row_offset as f32);
            // Lucas-Kanade stays near the band's peak when the peak was right.
            rows.extend(self.refined(&lv, &rv, (xf, yf), start, 1.5));
        }
        Ok(rows)
    }

    /// The left corner `at` refined in 2-D by Lucas-Kanade from `start` in the right image:
    /// kept when its ZNCC reaches the check's minimum and it moved at most `max_dy` rows.
    fn refined(
        &mut self,
        lv: &ImageView<'_>,
        rv: &ImageView<'_>,
        (x, y): (f32, f32),
        (xs, ys): (f32, f32),
        max_dy: f32,
    ) -> Option<RowSample> {
        let r = self.lk.refine(lv, x, y, rv, xs, ys, false)?;
        (r.zncc >= self.min_score && (r.y - ys).abs() <= max_dy).then_some(RowSample {
            x,
            y,
            dv: (r.y - y) as f64,
            xr: r.x,
        })
    }

    /// The health from the refined matches `rows` of `sampled` corners.
    fn summarise(
        &self,
        rows: &[RowSample],
        sampled: usize,
        negative_fraction: f64,
        band: usize,
    ) -> CalibrationHealth {
        let g = self.g;
        // Median offset of the matches in a part of the image (None with fewer than 5).
        let part = |keep: &dyn Fn(&RowSample) -> bool| {
            let v: Vec<f64> = rows.iter().filter(|r| keep(r)).map(|r| r.dv).collect();
            (v.len() >= 5).then_some(v).and_then(median)
        };
        let (cx, cy) = ((g.width as f32 - 1.0) / 2.0, (g.height as f32 - 1.0) / 2.0);
        let halves = [
            (part(&|r| r.x < cx), part(&|r| r.x >= cx)),
            (part(&|r| r.y < cy), part(&|r| r.y >= cy)),
        ];
        let spread = halves
            .iter()
            .filter_map(|h| match h {
                (Some(a), Some(b)) => Some((a - b).abs()),
                _ => None,
            })
            .fold(0.0, f64::max);
        let mut h = CalibrationHealth {
            row_offset_px: median(rows.iter().map(|r| r.dv).collect()).unwrap_or(f64::NAN),
            row_spread_px: spread,
            negative_fraction,
            matches: rows.len(),
            matched_on_rows: rows.len(),
            sampled,
            row_band_px: band,
            // Matches found across a band of rows are often mostly wrong: a brick wall's
            // courses and a ground seen at a slant offer many rows that score as well.
            row_fit: RowFit::fit(rows, &g, band > 0),
            warning: None,
        };
        h.warning = h.assess();
        h
    }
}

/// Fraction of the sampled corners below which the rows are searched across a band.
const BAND_TRIGGER: f64 = 0.3;

/// The largest turn of the right camera about its x axis (deg) whose row offset the check
/// still finds (the band of rows it searches).
pub const MAX_ROW_ERROR_DEG: f64 = 0.5;

/// One stereo match refined in 2-D: the left corner, the right row less the left's, the
/// right column.
#[derive(Debug, Clone, Copy)]
struct RowSample {
    x: f32,
    y: f32,
    dv: f64,
    xr: f32,
}

/// The rows' offsets fitted by a small rotation of the right camera against the
/// calibration and a shift of its rows, in the rectified right camera's axes (x right, y
/// down, z forward). A right camera turned by ω = (α, β, γ), its rows shifted by s, sees a
/// point of normalised rectified coordinates (x, y) on the row f·(y − α(1 + y²) + βxy + γx)
/// plus s instead of f·y: α is pitch, β the convergence, γ roll, s a right cy error.
///
/// Pitch and cy move the rows alike but for the α·y² term, so the two are told apart only
/// as far as the image's rows spread: both are fitted, and the one with the weaker evidence
/// is dropped unless each stands beyond 10 sigmas (a pitch corrected as a shift, or the
/// reverse, would leave α·f·y² px of rows and α·f·xy px of disparity). The convergence β
/// shows in the rows through xy alone; it is reported, not applied: real rectified pairs
/// carry an xy pattern of their own (KITTI_sequence_1's reads as 0.54° ± 0.014°, where the
/// motion's disparity offset reads 0.017°), and the disparity offset corrects the
/// convergence from the motion.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct RowFit {
    /// The turn ω (rad) about x, y and z.
    pub rotation: [f64; 3],
    /// Its sigmas (rad) from the residuals; pitch's is infinite when pitch was not fitted
    /// (the shift carries the rows).
    pub sigma: [f64; 3],
    /// The shift s of the right rows (rectified px; 0 when not fitted).
    pub shift_px: f64,
    /// Its sigma (px; infinite when not fitted).
    pub shift_sigma_px: f64,
    /// RMS of the residuals the fit leaves (px).
    pub residual_px: f64,
    /// Matches used (after the outlier gate).
    pub used: usize,
}

impl RowFit {
    /// The fit of pitch, convergence, roll and shift, less pitch or shift (the one with the
    /// weaker evidence) unless both stand beyond `BOTH_SIGMAS`; `None` with fewer than
    /// `MIN_FIT_MATCHES` matches or a singular design. `mostly_wrong`: the matches may be
    /// more than half outliers, which a median's gate does not survive. When the fit then
    /// leaves residuals beyond Lucas-Kanade's noise (`CONSENSUS_GATE_PX`), the outliers
    /// carried it: it starts again from the largest set of matches one plane of rows
    /// explains ([`row_consensus`]) and gates by the spread of the matches it keeps.
    fn fit(rows: &[RowSample], g: &RectifiedStereo, mostly_wrong: bool) -> Option<Self> {
        let mut start = None;
        let mut full = Self::fit_with(rows, g, [true; 4], None);
        if mostly_wrong && full.is_none_or(|f| f.residual_px > CONSENSUS_GATE_PX) {
            start = Some(row_consensus(rows, g)?);
            full = Self::fit_with(rows, g, [true; 4], start.as_deref());
        }
        let start = start.as_deref();
        let full = full?;
        let t_pitch = full.rotation[0].abs() / full.sigma[0];
        let t_shift = full.shift_px.abs() / full.shift_sigma_px;
        if t_pitch > BOTH_SIGMAS && t_shift > BOTH_SIGMAS {
            return Some(full);
        }
        let mask = if t_pitch >= t_shift {
            [true, true, true, false]
        } else {
            [false, true, true, true]
        };
        Self::fit_with(rows, g, mask, start)
    }

    /// Least squares of the regressors `active` (α, β, γ, s) with a 3-MAD gate, refitted
    /// twice; from the matches `start` keeps when given (the gate's MAD then taken over the
    /// matches kept, not all).
    fn fit_with(
        rows: &[RowSample],
        g: &RectifiedStereo,
        active: [bool; 4],
        start: Option<&[bool]>,
    ) -> Option<Self> {
        if rows.len() < MIN_FIT_MATCHES {
            return None;
        }
        // Regressors of dv/f: -(1 + y²), x y, x, 1 (normalised rectified right coordinates).
        let design = |r: &RowSample| {
            let x = (r.xr as f64 - g.cx) / g.fx;
            let y = (r.y as f64 - g.cy) / g.fy;
            let full = nalgebra::Vector4::new(-(1.0 + y * y), x * y, x, 1.0);
            nalgebra::Vector4::from_fn(|i, _| if active[i] { full[i] } else { 0.0 })
        };
        let k = active.iter().filter(|&&a| a).count();
        let mut keep = start.map_or_else(|| vec![true; rows.len()], <[bool]>::to_vec);
        let mut out = None;
        for _ in 0..3 {
            let (mut ata, mut atb) = (nalgebra::Matrix4::zeros(), nalgebra::Vector4::zeros());
            let mut n = 0usize;
            for (r, _) in rows.iter().zip(&keep).filter(|(_, &k)| k) {
                let a = design(r);
                ata += a * a.transpose();
                atb += a * (r.dv / g.fy);
                n += 1;
            }
            if n < MIN_FIT_MATCHES {
                return out;
            }
            // A regressor left out is held at 0: its row and column of the normal equations
            // are the identity's.
            for (i, _) in active.iter().enumerate().filter(|(_, &a)| !a) {
                ata[(i, i)] = 1.0;
            }
            let inv = ata.try_inverse()?;
            let w = inv * atb;
            let res: Vec<f64> = rows
                .iter()
                .map(|r| r.dv - g.fy * design(r).dot(&w))
                .collect();
            let ss: f64 = res
                .iter()
                .zip(&keep)
                .filter(|(_, &k)| k)
                .map(|(e, _)| e * e)
                .sum();
            let var = ss / (n.saturating_sub(k).max(1)) as f64;
            let s = |i: usize| {
                if active[i] {
                    (var * inv[(i, i)]).sqrt() / g.fy
                } else {
                    f64::INFINITY
                }
            };
            // The fitted coefficients are (α, β, γ, s/f): the regressors' order.
            out = Some(Self {
                rotation: [w[0], w[1], w[2]],
                sigma: [s(0), s(1), s(2)],
                shift_px: g.fy * w[3],
                shift_sigma_px: g.fy * s(3),
                residual_px: var.sqrt(),
                used: n,
            });
            keep = mad_gate(&res, start.map(|_| keep.as_slice()));
        }
        out
    }

    /// The fit with each of pitch, roll and shift set to 0 unless beyond 3 of its sigmas.
    pub(super) fn significant(&self) -> Self {
        let beyond = |v: f64, sigma: f64| if v.abs() > 3.0 * sigma { v } else { 0.0 };
        let mut out = *self;
        out.rotation[0] = beyond(self.rotation[0], self.sigma[0]);
        out.rotation[2] = beyond(self.rotation[2], self.sigma[2]);
        out.shift_px = beyond(self.shift_px, self.shift_sigma_px);
        out
    }

    /// The largest row offset (px) the fit's pitch, roll and shift make at the corners of a
    /// `g`-sized image.
    pub fn max_row_offset_px(&self, g: &RectifiedStereo) -> f64 {
        let [a, _, c] = self.rotation;
        let (xm, ym) = (
            (g.cx.max(g.width as f64 - 1.0 - g.cx)) / g.fx,
            (g.cy.max(g.height as f64 - 1.0 - g.cy)) / g.fy,
        );
        let s = self.shift_px / g.fy;
        let pitch = (s - a * (1.0 + ym * ym)).abs().max((s - a).abs());
        g.fy * (pitch + (c * xm).abs())
    }
}

/// Which residuals lie within 3 MADs (as sigmas) of zero, or `MIN_GATE_PX`; the MAD of those
/// `among` keeps when given, else of all.
fn mad_gate(res: &[f64], among: Option<&[bool]>) -> Vec<bool> {
    let scale: Vec<f64> = match among {
        Some(k) => res
            .iter()
            .zip(k)
            .filter(|(_, &k)| k)
            .map(|(e, _)| e.abs())
            .collect(),
        None => res.iter().map(|e| e.abs()).collect(),
    };
    let mad = median(scale).unwrap_or(0.0);
    let gate = (3.0 * 1.4826 * mad).max(MIN_GATE_PX);
    res.iter().map(|e| e.abs() <= gate).collect()
}

/// The matches within `CONSENSUS_GATE_PX` of the row offsets c₀ + c₁·x + c₂·x·y that explain
/// the most of them, the plane drawn through three matches at a time (`CONSENSUS_DRAWS`
/// draws from a fixed seed: the same on every machine); `None` when fewer than
/// `MIN_FIT_MATCHES` agree. Pitch and cy (a constant, less the small α·y²), roll (x) and
/// the convergence (x·y) make that plane; wrong matches scatter across the band searched.
fn row_consensus(rows: &[RowSample], g: &RectifiedStereo) -> Option<Vec<bool>> {
    let n = rows.len();
    if n < MIN_FIT_MATCHES {
        return None;
    }
    let design = |r: &RowSample| {
        let x = (r.xr as f64 - g.cx) / g.fx;
        let y = (r.y as f64 - g.cy) / g.fy;
        Vector3::new(1.0, x, x * y)
    };
    let mut rng = crate::base::rng::SplitMix64::new(CONSENSUS_SEED);
    let (mut best, mut best_count) = (None, 0usize);
    for _ in 0..CONSENSUS_DRAWS {
        let (i, j, k) = (rng.below(n), rng.below(n), rng.below(n));
        if i == j || j == k || i == k {
            continue;
        }
        let a = Matrix3::from_rows(&[
            design(&rows[i]).transpose(),
            design(&rows[j]).transpose(),
            design(&rows[k]).transpose(),
        ]);
        let Some(c) = a
            .try_inverse()
            .map(|inv| inv * Vector3::new(rows[i].dv, rows[j].dv, rows[k].dv))
        else {
            continue;
        };
        let count = rows
            .iter()
            .filter(|r| (r.dv - design(r).dot(&c)).abs() <= CONSENSUS_GATE_PX)
            .count();
        if count > best_count {
            (best, best_count) = (Some(c), count);
        }
    }
    let c = best.filter(|_| best_count >= MIN_FIT_MATCHES)?;
    Some(
        rows.iter()
            .map(|r| (r.dv - design(r).dot(&c)).abs() <= CONSENSUS_GATE_PX)
            .collect(),
    )
}

/// Draws of the consensus of the rows: with 3 matches a draw and a quarter of the matches
/// right, 400 draws miss an all-right draw with odds of 2e-3.
const CONSENSUS_DRAWS: usize = 400;

/// Seed of the consensus's draws.
const CONSENSUS_SEED: u64 = 0x0000_05EE_D0F0_0075;

/// How far (px) a match may lie from the consensus's plane of rows: Lucas-Kanade's noise on a
/// slanted ground (0.4 px on the paper's rig) and the α·y² the plane leaves (0.25 px at the
/// paper rig's top rows for 0.1° of pitch).
const CONSENSUS_GATE_PX: f64 = 1.5;

/// How far beyond its sigma each of pitch and shift must stand for both to be kept: they
/// differ only by y², so the lens's residual distortion leaks between them (EuRoC MH_01 told
/// 0.1° of pitch fits 0.156° ± 0.022° and 0.57 ± 0.19 px of shift together, 0.1° alone).
const BOTH_SIGMAS: f64 = 10.0;

/// Matches below which the rows are not fitted.
const MIN_FIT_MATCHES: usize = 20;

/// The smallest outlier gate (px): Lucas-Kanade's own noise on a clean pair.
const MIN_GATE_PX: f64 = 0.1;

/// The upper median of `v` (`None` when empty).
pub(super) fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// How well the calibration fits the images, measured on the first stereo pair of a run:
/// after rectification a point must lie on the same row in both images, at a positive
/// disparity.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct CalibrationHealth {
    /// Median vertical offset of the matches (right row minus left row, px).
    pub row_offset_px: f64,
    /// Largest difference of that median between the image's left and right halves, or its
    /// top and bottom halves (px): a rotation error between the cameras shows here.
    pub row_spread_px: f64,
    /// Fraction of the decided matches whose disparity is negative.
    pub negative_fraction: f64,
    /// Matches the row offset was measured on, of `sampled` corners.
    pub matches: usize,
    /// Corners sampled.
    pub sampled: usize,
    /// Corners matched on their own row (before any search across rows).
    pub matched_on_rows: usize,
    /// Rows searched either side of each corner's own (px): 0 when the corners matched on
    /// their own rows, else the band of rows the matches were found in.
    pub row_band_px: usize,
    /// The rows' offsets fitted by a turn of the right camera (`None` with too few matches).
    pub row_fit: Option<RowFit>,
    /// Why the calibration looks wrong for these images; `None` when it fits.
    pub warning: Option<String>,
}

impl CalibrationHealth {
    /// Rows that disagree by more than this (px) mean the calibration does not fit.
    pub const MAX_ROW_ERROR_PX: f64 = 0.5;

    fn assess(&self) -> Option<String> {
        let lim = Self::MAX_ROW_ERROR_PX;
        if self.sampled >= 50 && self.matches * 10 < self.sampled {
            return Some(format!(
                "calibration does not fit these images: only {} of {} corners found a stereo \
                 match on their row (rows may disagree by more than 2 px: wrong calibration file, \
                 or images of another size or camera)",
                self.matches, self.sampled
            ));
        }
        if self.row_offset_px.abs() > lim || self.row_spread_px > lim {
            return Some(format!(
                "calibration does not fit these images: after rectification matched rows \
                 disagree by {:+.2} px (median of {} matches), by up to {:.2} px between image \
                 halves (limit {lim} px); check the calibration (rotation between the cameras, \
                 principal points) and that the images are the calibrated size",
                self.row_offset_px, self.matches, self.row_spread_px
            ));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rectified pair of 700 px focal length, 1200 x 360 px.
    fn geometry() -> RectifiedStereo {
        let cam =
            crate::geometry::camera::Camera::new(700.0, 700.0, 600.0, 180.0, 1200, 360).unwrap();
        let t = nalgebra::Isometry3::translation(-0.5, 0.0, 0.0).to_homogeneous();
        let rig = crate::geometry::camera::StereoRig::new(cam, cam, &t).unwrap();
        crate::rectify::Rectifier::new(&rig).unwrap().geometry
    }

    /// Matches over the image with the rows a turn `w` and a shift `s` (px) make, noise of
    /// `noise` px, and one in ten a gross outlier.
    fn samples(g: &RectifiedStereo, w: [f64; 3], s: f64, noise: f64) -> Vec<RowSample> {
        let mut rng = crate::base::rng::SplitMix64::new(5);
        (0..300)
            .map(|i| {
                let (xr, y) = (
                    rng.uniform() * (g.width - 1) as f64,
                    rng.uniform() * (g.height - 1) as f64,
                );
                let (xn, yn) = ((xr - g.cx) / g.fx, (y - g.cy) / g.fy);
                let clean = g.fy * (-w[0] * (1.0 + yn * yn) + w[1] * xn * yn + w[2] * xn) + s;
                let e = noise * (rng.uniform() * 2.0 - 1.0) * 3f64.sqrt();
                RowSample {
                    x: (xr + 20.0) as f32,
                    y: y as f32,
                    dv: clean + e + if i % 10 == 0 { 6.0 } else { 0.0 },
                    xr: xr as f32,
                }
            })
            .collect()
    }

    #[test]
    fn the_row_fit_recovers_a_turn_and_tells_pitch_from_a_shift() {
        let g = geometry();
        let deg = f64::to_radians;
        // A turn of pitch 0.3°, yaw -0.1°, roll 0.2°: recovered within 3 sigmas, the
        // outliers gated, no shift fitted.
        let f = RowFit::fit(
            &samples(&g, [deg(0.3), deg(-0.1), deg(0.2)], 0.0, 0.05),
            &g,
            false,
        )
        .unwrap();
        for (i, want) in [0.3, -0.1, 0.2].into_iter().enumerate() {
            let got = f.rotation[i].to_degrees();
            assert!(
                (got - want).abs() < 3.0 * f.sigma[i].to_degrees() + 1e-4,
                "{f:?}"
            );
        }
        assert!(
            f.sigma[0].is_finite() && f.shift_px == 0.0 && f.used < 300 && f.used >= 260,
            "{f:?}"
        );
        assert!(f.residual_px < 0.06, "{f:?}");
        // A shift of 2 px alone: fitted as the shift, not as a pitch.
        let f = RowFit::fit(&samples(&g, [0.0; 3], 2.0, 0.05), &g, false).unwrap();
        assert!(
            f.sigma[0].is_infinite() && (f.shift_px - 2.0).abs() < 0.02,
            "{f:?}"
        );
        // The largest row offset of a pitch is at the top and bottom rows.
        let mut p = f;
        p.rotation = [deg(0.1), 0.0, 0.0];
        p.shift_px = 0.0;
        let ym: f64 = 180.0 / 700.0;
        let want = 700.0 * deg(0.1) * (1.0 + ym * ym);
        assert!((p.max_row_offset_px(&g) - want).abs() < 1e-9);
        // Too few matches: no fit.
        assert!(RowFit::fit(&samples(&g, [0.0; 3], 0.0, 0.05)[..10], &g, false).is_none());
    }

    #[test]
    fn matches_mostly_wrong_across_a_band_still_give_the_rows() {
        let g = geometry();
        let deg = f64::to_radians;
        // A pitch of 0.3° (3.7 px of rows) and a roll of 0.1°, with 60 % of the matches
        // anywhere in a band of ±16 rows, as a brick wall's courses give them.
        let mut rng = crate::base::rng::SplitMix64::new(9);
        let mut rows = samples(&g, [deg(0.3), 0.0, deg(0.1)], 0.0, 0.1);
        for (i, r) in rows.iter_mut().enumerate() {
            if i % 5 < 3 {
                r.dv = rng.uniform() * 32.0 - 16.0;
            }
        }
        // The median's gate is carried away by them.
        let plain = RowFit::fit(&rows, &g, false).unwrap();
        assert!(plain.residual_px > 3.0, "{plain:?}");
        let f = RowFit::fit(&rows, &g, true).unwrap();
        for (i, want) in [0.3, 0.0, 0.1].into_iter().enumerate() {
            let got = f.rotation[i].to_degrees();
            assert!(
                (got - want).abs() < 3.0 * f.sigma[i].to_degrees() + 1e-4,
                "{i}: {f:?}"
            );
        }
        // 120 right, and a few wrong ones that fall on the plane by chance (126).
        assert!(
            f.residual_px < 0.15 && f.used >= 110 && f.used <= 135,
            "{f:?}"
        );
        // Clean matches across a band fit as they do on their rows.
        let clean = samples(&g, [deg(0.3), 0.0, deg(0.1)], 0.0, 0.05);
        assert_eq!(
            RowFit::fit(&clean, &g, true),
            RowFit::fit(&clean, &g, false)
        );
    }
}
