//! All tunable parameters, nested by stage. `Default` here is the single source of truth; the
//! Python `Params()` reads these values from Rust.

use crate::error::Result;
use crate::harris::HarrisParams;
use crate::lk::LkParams;
use crate::motion::MotionParams;
use crate::ncc::StereoParams;
use crate::preprocess::PreprocessParams;
use crate::temporal::TemporalParams;

/// When a new frame replaces the reference (key) frame.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct KeyframeParams {
    /// A frame whose inliers moved less than this (mean, px) from the keyframe is measured
    /// against the keyframe but does not replace it, so a standing or creeping vehicle does not
    /// integrate per-frame noise. 0 makes every frame a keyframe.
    pub min_flow_px: f64,
}

impl Default for KeyframeParams {
    fn default() -> Self {
        Self { min_flow_px: 1.0 }
    }
}

/// Parameters of the whole pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[non_exhaustive]
pub struct Params {
    pub preprocess: PreprocessParams,
    pub harris: HarrisParams,
    pub stereo: StereoParams,
    pub lk: LkParams,
    pub temporal: TemporalParams,
    pub motion: MotionParams,
    pub keyframe: KeyframeParams,
    /// Worker threads for the per-feature stages: 1 = single-threaded, 0 (the default) = all
    /// cores. Results are bit-identical for every value.
    pub threads: usize,
}

impl Params {
    /// Checks every stage's parameters; the error names the offending field.
    pub fn validate(&self) -> Result<()> {
        self.harris.validate()?;
        self.stereo.validate()?;
        self.temporal.validate()?;
        self.motion.validate()?;
        if !(self.preprocess.denoise_sigma >= 0.0 && self.preprocess.denoise_sigma <= 10.0) {
            return Err(crate::Error::param(
                "preprocess.denoise_sigma",
                "must be in [0, 10]",
            ));
        }
        if !(self.keyframe.min_flow_px >= 0.0 && self.keyframe.min_flow_px.is_finite()) {
            return Err(crate::Error::param(
                "keyframe.min_flow_px",
                "must be finite and >= 0",
            ));
        }
        if self.lk.radius == 0 || self.lk.radius > 20 {
            return Err(crate::Error::param("lk.radius", "must be in 1..=20"));
        }
        Ok(())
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
        self
    }

    /// Settings for the paper's rig (1392 x 1040, f ≈ 1828 px, 20 cm baseline, objects from
    /// 90 cm): disparities up to ~420 px and large inter-frame image motion.
    pub fn paper_rig() -> Self {
        let mut p = Self::default();
        p.stereo.max_disparity = 480;
        p.temporal.search_radius = 260;
        p.temporal.search_radius_predicted = 60;
        p.harris.bucket_size = 64;
        p
    }
}
