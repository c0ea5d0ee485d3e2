//! The check of a run's first pair against the calibration: rows must agree after
//! rectification and disparities must be positive. Swapped images are an error that names the
//! fix; a calibration that does not fit is a warning with the numbers (`CalibrationHealth`).

use super::frame::FrameData;
use crate::base::error::{Error, Result};
use crate::features::harris::Corner;
use crate::features::lk::{LkParams, LkRefiner};
use crate::features::ncc::{MatchScratch, StereoMatcher};
use crate::geometry::RectifiedStereo;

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
    /// `corners` from it): up to 300 corners are matched over
    /// disparities of either sign, then refined in 2-D by Lucas-Kanade, which gives how far
    /// their rows disagree after rectification. Most disparities negative: the images are
    /// swapped, an error that says so.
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
        // (x, y, row offset) of each match refined in 2-D.
        let mut rows: Vec<(f32, f32, f64)> = Vec::new();
        let mut scratch = MatchScratch::default();
        let min_score = self.min_score;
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
            if let Some(r) = self.lk.refine(&lv, xf, yf, &rv, xf - d, yf, false) {
                if r.zncc >= min_score {
                    rows.push((xf, yf, (r.y - yf) as f64));
                }
            }
        }
        let decided = pos + neg;
        if decided >= 20 && neg * 10 > decided * 6 {
            return Err(Error::InvalidInput(format!(
                "left and right look swapped: {neg} of {decided} stereo matches have negative \
                 disparity (the scene appears shifted right in the right image); swap the left \
                 and right images (--left and --right)"
            )));
        }
        let g = self.g;
        // Median offset of the matches in a part of the image (None with fewer than 5).
        let part = |keep: &dyn Fn(&(f32, f32, f64)) -> bool| {
            let v: Vec<f64> = rows.iter().filter(|r| keep(r)).map(|r| r.2).collect();
            (v.len() >= 5).then_some(v).and_then(median)
        };
        let (cx, cy) = ((g.width as f32 - 1.0) / 2.0, (g.height as f32 - 1.0) / 2.0);
        let halves = [
            (part(&|r| r.0 < cx), part(&|r| r.0 >= cx)),
            (part(&|r| r.1 < cy), part(&|r| r.1 >= cy)),
        ];
        let spread = halves
            .iter()
            .filter_map(|h| match h {
                (Some(a), Some(b)) => Some((a - b).abs()),
                _ => None,
            })
            .fold(0.0, f64::max);
        let mut h = CalibrationHealth {
            row_offset_px: median(rows.iter().map(|r| r.2).collect()).unwrap_or(f64::NAN),
            row_spread_px: spread,
            negative_fraction: if decided > 0 {
                neg as f64 / decided as f64
            } else {
                f64::NAN
            },
            matches: rows.len(),
            sampled,
            warning: None,
        };
        h.warning = h.assess();
        Ok(h)
    }
}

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
