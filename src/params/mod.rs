//! All tunable parameters, nested by stage. `Default` here is the single source of truth; the
//! Python `Params()` reads these values from Rust.
//!
//! No default is in pixels of one camera: every pixel-valued search range is `None` by
//! default and [`Params::resolve`] derives it from the rectified rig (focal length, baseline,
//! image size) and the unit-free scene limits of [`SceneParams`]; a value set explicitly is
//! kept as it is.

use crate::base::error::{Error, Result};
use crate::base::range::{check_fields, field, FieldRange, Range};
use crate::features::harris::HarrisParams;
use crate::features::lk::LkParams;
use crate::features::ncc::StereoParams;
use crate::features::preprocess::PreprocessParams;
use crate::features::scale_space::ScaleSpaceParams;
use crate::features::temporal::TemporalParams;
use crate::geometry::RectifiedStereo;
use crate::motion::MotionParams;
use documented::DocumentedFields;
use serde::{Deserialize, Serialize};

mod file;

/// Physical, unit-free limits of the scene and the motion, from which the pixel search ranges
/// follow for any rig (see [`Params::resolve`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct SceneParams {
    /// Nearest depth that must be matched, in baselines. The disparity range reaches
    /// f / `min_depth_baselines` (capped by the image width): 2 baselines is 40 cm for the
    /// paper's 20 cm rig (914 px), 1.1 m for KITTI (353 px), 10 cm for a 5 cm depth camera.
    pub min_depth_baselines: f64,
    /// Largest image motion between two frames without a motion prior, as a fraction of the
    /// image width (the first pair, after a loss).
    pub max_flow: f64,
    /// Largest error of the constant-velocity prediction, as a fraction of the image width.
    pub predicted_flow: f64,
}

impl SceneParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field(
            "scene.min_depth_baselines",
            Range::above(0.0, 1e6),
            "baselines",
        ),
        field(
            "scene.max_flow",
            Range::above(0.0, 1.0),
            "a fraction of the image width",
        ),
        field(
            "scene.predicted_flow",
            Range::above(0.0, 1.0),
            "a fraction of the image width",
        ),
    ];

    /// Checks every field against its range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            min_depth_baselines: 2.0,
            max_flow: 0.18,
            predicted_flow: 0.04,
        }
    }
}

/// The per-frame self-check of `StereoOdometry`: a motion is reported `ok` only when its
/// support is consistent with the recent frames and with the constant-velocity prediction;
/// a frame that fails is measured again with the full search (every corner re-detected,
/// the whole disparity range, descriptor matching without the prior), then tracked from
/// that measurement's motion, or from seeds (the consensus of a few descriptor matches),
/// before it is declared `degenerate`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct CheckParams {
    /// Run the check (off: every estimate with `motion.min_inliers` inliers is `ok`).
    pub enabled: bool,
    /// Weak support: fewer inliers than this fraction of the median of the recent `ok`
    /// frames.
    pub min_inlier_fraction: f64,
    /// Weak support: an inlier ratio (inliers / matches) below this fraction of the recent
    /// median ratio.
    pub min_ratio_fraction: f64,
    /// The motion disagrees with the constant-velocity prediction when its change exceeds
    /// this many sigmas (translation or rotation; sigma combines the estimate's covariance
    /// with the spread of the recent changes).
    pub prediction_gate: f64,
    /// Smallest change always allowed, as a fraction of the predicted step's translation.
    pub min_step_change: f64,
    /// Smallest rotation change always allowed (deg).
    pub min_rotation_change_deg: f64,
    /// Recent `ok` frames the check compares with.
    pub history: usize,
}

impl CheckParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field("check.enabled", Range::Bool, ""),
        field("check.min_inlier_fraction", Range::closed(0.0, 1.0), ""),
        field("check.min_ratio_fraction", Range::closed(0.0, 1.0), ""),
        field("check.prediction_gate", Range::above(0.0, 1e6), "sigmas"),
        field(
            "check.min_step_change",
            Range::above(0.0, 1e6),
            "a fraction of the step",
        ),
        field(
            "check.min_rotation_change_deg",
            Range::above(0.0, 180.0),
            "deg",
        ),
        field("check.history", Range::int(2, 1000), "frames"),
    ];

    /// Checks every field against its range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

impl Default for CheckParams {
    fn default() -> Self {
        Self {
            enabled: true,
            min_inlier_fraction: 0.3,
            min_ratio_fraction: 0.5,
            prediction_gate: 5.0,
            min_step_change: 0.05,
            min_rotation_change_deg: 0.05,
            history: 10,
        }
    }
}

/// The self-calibration of `StereoOdometry` (`SelfCal`): the disparity offset δ that a right
/// principal point or a convergence angle slightly off puts into every disparity, measured
/// from each `ok` pair's inliers (a near and a far point moved by one rigid motion agree only
/// at the right δ), fused, and applied to the geometry once it has moved beyond its noise.
/// Angles are the convergence angle about the vertical axis that shifts disparities by δ,
/// δ = f · angle, so that they mean the same on every rig.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct SelfCalParams {
    /// Estimate and apply the disparity offset (off: the calibration is taken as exact, and
    /// results are those of the estimator without it, bit for bit).
    pub enabled: bool,
    /// Spread of the given calibration's convergence angle (deg): the prior of δ, centred on
    /// the calibration (δ = 0).
    pub prior_sigma_deg: f64,
    /// A pair whose measurement is less certain than this (deg) says too little to be used
    /// (a pure rotation, every point at one depth): the estimate is held.
    pub max_pair_sigma_deg: f64,
    /// Pairs measured before the first correction. Every frame before it carries the
    /// calibration's whole scale error, and an estimate from few pairs is applied only once
    /// beyond the smallest correction by `apply_sigmas` of its (larger) sigmas: on the car
    /// told 0.1° of convergence, 3 pairs give 0.199 % drift and 8 pairs 0.482 % (the true
    /// rig 0.105 %).
    pub min_pairs: usize,
    /// The correction is applied again when the estimate has moved this many of its sigmas
    /// away from the applied one.
    pub apply_sigmas: f64,
    /// Smallest offset corrected (deg): below it a constant offset cannot be told from the
    /// calibration's other residual errors, which it does not model (measured on a real rig
    /// as calibrated: KITTI_sequence_1 shows 0.017° ± 0.002°, where the ground truth's scale
    /// prefers none), so the estimate is reported and the calibration kept as given. An
    /// estimate is applied once beyond it by `apply_sigmas` sigmas, withdrawn once within it
    /// by as much; and only while its sigma is below it (a correction cannot be finer than
    /// what it corrects).
    pub min_correction_deg: f64,
    /// The estimate is converged when its sigma is below this (deg).
    pub converged_sigma_deg: f64,
    /// Rows off by more than this (px, anywhere in the image, by the first pair's check) are
    /// corrected before the run starts: the right camera's pitch, roll and cy are refitted
    /// and the pair rectified again. Below it the calibration's rows are kept as given: the
    /// check tolerates 0.5 px, and real rectified pairs show a few tenths of their own
    /// (KITTI_sequence_1: 0.38 px at its corners).
    pub min_row_correction_px: f64,
}

impl SelfCalParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field("selfcal.enabled", Range::Bool, ""),
        field("selfcal.prior_sigma_deg", Range::above(0.0, 10.0), "deg"),
        field("selfcal.max_pair_sigma_deg", Range::above(0.0, 10.0), "deg"),
        field("selfcal.min_pairs", Range::int(2, 100_000), "pairs"),
        field("selfcal.apply_sigmas", Range::above(0.0, 100.0), "sigmas"),
        field(
            "selfcal.min_correction_deg",
            Range::closed(0.0, 10.0),
            "deg",
        ),
        field(
            "selfcal.converged_sigma_deg",
            Range::above(0.0, 10.0),
            "deg",
        ),
        field(
            "selfcal.min_row_correction_px",
            Range::closed(0.0, 100.0),
            "px",
        ),
    ];

    /// Checks every field against its range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

impl Default for SelfCalParams {
    fn default() -> Self {
        Self {
            enabled: true,
            prior_sigma_deg: 0.2,
            max_pair_sigma_deg: 0.05,
            min_pairs: 3,
            apply_sigmas: 2.0,
            min_correction_deg: 0.02,
            converged_sigma_deg: 0.005,
            min_row_correction_px: 0.5,
        }
    }
}

/// When a new frame replaces the reference (key) frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct KeyframeParams {
    /// A frame whose inliers moved less than this (mean, px) from the keyframe is measured
    /// against the keyframe but does not replace it, so a standing or creeping vehicle does not
    /// integrate per-frame noise. 0 makes every frame a keyframe.
    pub min_flow_px: f64,
}

impl KeyframeParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[field(
        "keyframe.min_flow_px",
        Range::closed(0.0, 1000.0),
        "px; 0 makes every frame a keyframe",
    )];

    /// Checks every field against its range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

impl Default for KeyframeParams {
    fn default() -> Self {
        Self { min_flow_px: 1.0 }
    }
}

/// The sliding window over keyframes (see `StereoOdometry`): persistent landmarks followed
/// from the template of the keyframe that created them, and a bundle adjustment of the last
/// `size` keyframes' poses and landmarks, the oldest held fixed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct WindowParams {
    /// Keyframes in the window (6, the size measured in `docs/accuracy.md`); 0 switches it
    /// off (`--no-window`): the frame-to-frame estimator, bit for bit. 1 keeps the fixed
    /// keyframe alone (nothing to refine).
    pub size: usize,
    /// A frame becomes a keyframe when the image has moved this much since the last one: the
    /// summed mean flow of the frames' inliers, as a fraction of the focal length.
    pub parallax: f64,
    /// ... or when fewer than this fraction of the last keyframe's features are still tracked
    /// (the product of the frames' tracked fractions since).
    pub min_tracked_fraction: f64,
    /// ... or after this many frames.
    pub max_frames: usize,
    /// Landmarks a keyframe makes of its features (spread over them).
    pub landmarks: usize,
    /// Levenberg-Marquardt iterations of the bundle adjustment per keyframe.
    pub iterations: usize,
    /// Huber threshold of the reprojection cost (px).
    pub huber: f64,
    /// The front end's motion between consecutive keyframes joins the landmarks in the
    /// cost, weighted by its covariance (in the landmarks' residual units) times
    /// `edge_weight`. Landmarks alone are weak over a few metres, where only tens of them
    /// link two keyframes; the chain alone accumulates heading error (see
    /// `docs/accuracy.md`).
    pub odometry_edges: bool,
    /// The odometry edges' weight: how much less the chain's covariance is trusted than it
    /// says, its errors being correlated from frame to frame. Lower trusts the landmarks
    /// more: better over hundreds of metres, worse over a few. On the rendered car drive
    /// (`gate_spread` 0) 0.3 gives segments of 100-800 m 0.192 % and of 10-40 m 0.097 %, 0.03 gives 0.148 % and
    /// 0.130 %, 1 gives 0.241 % and 0.092 % (frame to frame: 0.444 %, 0.100 %;
    /// `docs/accuracy.md`).
    pub edge_weight: f64,
    /// A landmark seen again in a new keyframe is kept only within this reprojection error
    /// of where the window predicts it (px).
    pub gate_px: f64,
    /// ... and within this many times the median error of all the landmarks the new keyframe
    /// sees again (but at least 0.5 px); 0 leaves `gate_px` alone. A moving
    /// object's silhouette, followed 1-2 px off where the scene is followed 0.2 px off,
    /// stays out: with a box crossing the view of the paper's rover the final rotation error
    /// is 0.006° with it (6) and 0.035° without.
    pub gate_spread: f64,
    /// Follow landmarks into a new keyframe under an affine warp of their keyframe's patch
    /// (started from the zoom their depths predict) instead of the zoom alone. Over a
    /// keyframe's baseline a slanted patch (the ground, seen at a grazing angle) deforms by
    /// more than a zoom, and a zoomed template is followed with a bias. On the rendered rover
    /// drive (edges x0.03) the window's segments are 0.056 % with it and 0.124 % without
    /// (path length +0.043 % and +0.125 %; frame to frame 0.063 %); the car drive's barely
    /// move (100-800 m: 0.148 % and 0.138 %; 10-40 m: 0.130 % and 0.139 %).
    pub affine: bool,
}

impl WindowParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field(
            "window.size",
            Range::int(0, 64),
            "keyframes; 0 is frame to frame; bounds the adjustment's work",
        ),
        field(
            "window.parallax",
            Range::above(0.0, 10.0),
            "a fraction of the focal length",
        ),
        field("window.min_tracked_fraction", Range::below(0.0, 1.0), ""),
        field("window.max_frames", Range::int(1, 1000), "frames"),
        field("window.landmarks", Range::int(1, 100_000), "per keyframe"),
        field("window.iterations", Range::int(0, 100), "per keyframe"),
        field("window.huber", Range::above(0.0, 100.0), "px"),
        field("window.odometry_edges", Range::Bool, ""),
        field("window.edge_weight", Range::above(0.0, 1e6), ""),
        field("window.gate_px", Range::above(0.0, 1000.0), "px"),
        field(
            "window.gate_spread",
            Range::closed(0.0, 1000.0),
            "0 is gate_px alone",
        ),
        field("window.affine", Range::Bool, ""),
    ];

    /// Checks every field against its range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

impl Default for WindowParams {
    fn default() -> Self {
        Self {
            size: 6,
            parallax: 0.25,
            min_tracked_fraction: 0.1,
            max_frames: 12,
            landmarks: 200,
            iterations: 3,
            huber: 1.0,
            odometry_edges: true,
            edge_weight: 0.3,
            gate_px: 2.0,
            gate_spread: 6.0,
            affine: true,
        }
    }
}

/// Parameters of the whole pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct Params {
    /// Optional image pre-processing (the paper's histogram equalisation and denoising).
    pub preprocess: PreprocessParams,
    /// Harris corner detection and its bucketing.
    pub harris: HarrisParams,
    /// Left-right NCC matching along the rectified rows.
    pub stereo: StereoParams,
    /// Lucas-Kanade sub-pixel refinement of every correspondence.
    pub lk: LkParams,
    /// Matching and tracking the reference frame's features into the current frame.
    pub temporal: TemporalParams,
    /// RANSAC around QUEST, then the refinement and the two-view bundle adjustment.
    pub motion: MotionParams,
    /// When a frame becomes the new reference.
    pub keyframe: KeyframeParams,
    /// The sliding-window bundle adjustment over keyframes.
    pub window: WindowParams,
    /// The scene limits from which the pixel ranges are derived.
    pub scene: SceneParams,
    /// The per-frame self-check of `StereoOdometry`.
    pub check: CheckParams,
    /// The self-calibration of the disparity offset.
    pub selfcal: SelfCalParams,
    /// Multi-scale corners, matched when a frame has no usable motion prior.
    pub scale_space: ScaleSpaceParams,
    /// Worker threads for the per-feature stages: 1 = single-threaded, 0 (the default) = all
    /// cores. Results are bit-identical for every value.
    pub threads: usize,
}

impl Params {
    /// The range of `threads`.
    pub const THREADS: FieldRange = field(
        "threads",
        Range::int(0, 256),
        "0 is all cores; more threads than cores gain nothing",
    );

    /// Every field's documented range, in the order of [`Params::field_names`]: the table of
    /// `docs/parameters.md`. Each section's `validate` checks its own.
    pub fn ranges() -> Vec<FieldRange> {
        let mut v = Vec::new();
        for t in [
            PreprocessParams::RANGES,
            HarrisParams::RANGES,
            StereoParams::RANGES,
            LkParams::RANGES,
            TemporalParams::RANGES,
            MotionParams::RANGES,
            KeyframeParams::RANGES,
            WindowParams::RANGES,
            SceneParams::RANGES,
            CheckParams::RANGES,
            SelfCalParams::RANGES,
            ScaleSpaceParams::RANGES,
        ] {
            v.extend_from_slice(t);
        }
        v.push(Self::THREADS);
        v
    }

    /// Checks every stage's parameters, each section by its own `validate`; the error names
    /// the offending field. The pipeline calls this once, when it is built.
    pub fn validate(&self) -> Result<()> {
        if !Self::THREADS.range.accepts_int(self.threads as i128) {
            return Err(Error::param(
                "threads",
                format!(
                    "must be in {} ({}), got {}",
                    Self::THREADS.range.describe(),
                    Self::THREADS.note,
                    self.threads
                ),
            ));
        }
        self.harris.validate()?;
        self.stereo.validate()?;
        self.temporal.validate()?;
        self.motion.validate()?;
        self.preprocess.validate()?;
        self.keyframe.validate()?;
        self.window.validate()?;
        self.lk.validate()?;
        self.scene.validate()?;
        self.check.validate()?;
        self.selfcal.validate()?;
        self.scale_space.validate()?;
        Ok(())
    }

    /// These parameters with every pixel range that is `None` derived from the rectified rig
    /// `g` and the scene limits:
    /// - `stereo.max_disparity` = f / `scene.min_depth_baselines`, within the image;
    /// - `temporal.search_radius` = `scene.max_flow` x width, `search_radius_predicted` =
    ///   `scene.predicted_flow` x width;
    /// - `harris.bucket_size` from `harris.buckets` (see
    ///   [`HarrisParams::bucket_size_for`](crate::features::harris::HarrisParams::bucket_size_for)).
    ///
    /// Values set explicitly are kept. `StereoOdometry::params` returns the resolved set.
    pub fn resolve(&self, g: &RectifiedStereo) -> Params {
        let mut p = *self;
        let w = g.width as f64;
        if p.stereo.max_disparity.is_none() {
            // Patches need 2r+1 columns in both images, so no disparity beyond this exists.
            let widest = g.width.saturating_sub(2 * p.stereo.radius + 2);
            let d = (g.fx / p.scene.min_depth_baselines).ceil() as usize;
            p.stereo.max_disparity = Some(d.min(widest).max(p.stereo.min_disparity + 3));
        }
        if p.temporal.search_radius.is_none() {
            p.temporal.search_radius = Some(((p.scene.max_flow * w) as usize).max(1));
        }
        if p.temporal.search_radius_predicted.is_none() {
            p.temporal.search_radius_predicted =
                Some(((p.scene.predicted_flow * w) as usize).max(1));
        }
        if p.harris.bucket_size.is_none() {
            p.harris.bucket_size = Some(p.harris.bucket_size_for(g.width, g.height));
        }
        p
    }

    /// The paper's pure method: QUEST on 3-D-3-D pairs of features re-detected in every frame,
    /// no weighting, no reprojection refinement, no scale-aware patches (sub-pixel LK matching
    /// stays on).
    pub fn paper_quest() -> Self {
        Self::default().with_paper_quest()
    }

    /// These parameters with the stages the paper does not have switched off (see
    /// [`Params::paper_quest`]).
    pub fn with_paper_quest(mut self) -> Self {
        self.motion.uncertainty_weighting = false;
        self.motion.refine = false;
        self.temporal.track = false;
        self.temporal.scale_aware = false;
        self.selfcal.enabled = false;
        self.scale_space.enabled = false;
        // Every corner searched without its neighbours' disparities, and the full 3-sigma
        // Harris window, as the paper: re-detecting every frame without refinement, the method
        // leans on each frame's corners and their disparities (KITTI: 0.087 -> 0.102 deg/frame
        // with the default local ranges).
        self.stereo.local_ranges = false;
        self.harris.truncate = 3.0;
        self
    }

    /// The paper's rig (1392 x 1040, f ≈ 1828 px, 20 cm baseline) with its pixel ranges
    /// written out: the values the defaults derive for it (914 px of disparity, 250 / 55 px
    /// temporal windows, 90 px buckets), so both give the same results. Kept for scripts
    /// that name it; the defaults need no preset.
    pub fn paper_rig() -> Self {
        let mut p = Self::default();
        p.stereo.max_disparity = Some(914);
        p.temporal.search_radius = Some(250);
        p.temporal.search_radius_predicted = Some(55);
        p.harris.bucket_size = Some(90);
        p
    }
}
