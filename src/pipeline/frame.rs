//! The records the stages hand each other: a stereo feature (its observation in the rectified
//! pair and its 3-D point) and a processed frame (the rectified, pre-processed pair with its
//! features and their descriptors), kept as the reference for the next frame.

use nalgebra::Vector3;

use crate::base::image::GrayImage;
use crate::geometry::StereoObs;

/// A feature with a stereo match: anchor pixel in the rectified left image, sub-pixel right
/// column, 3-D point in the rectified left frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct StereoFeature {
    pub(super) obs: StereoObs,
    pub(super) p: Vector3<f64>,
}

/// One processed stereo frame, kept as the reference for the next.
#[derive(Debug, Clone, Default)]
pub(super) struct FrameData {
    pub(super) left: GrayImage,
    pub(super) right: GrayImage,
    pub(super) feats: Vec<StereoFeature>,
    pub(super) desc: Vec<f32>,
}

impl FrameData {
    /// Forgets the features, keeping the pair.
    pub(super) fn clear_features(&mut self) {
        self.feats.clear();
        self.desc.clear();
    }
}
