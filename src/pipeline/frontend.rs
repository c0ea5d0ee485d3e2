//! The per-pair stage's state: the rectifier, detector, matcher and refiner with their
//! reusable buffers, and the frame (rectified pair, stereo features, descriptors) kept as the
//! reference for the next one. Checks each pair's size, rectifies and pre-processes it; the
//! stereo, tracking, motion and calibration steps are in the sibling modules.

use nalgebra::Vector3;

use crate::camera::StereoRig;
use crate::error::{Error, Result};
use crate::harris::{Buckets, Corner, HarrisDetector, HarrisParams};
use crate::image::{GrayImage, ImageView};
use crate::lk::LkRefiner;
use crate::motion::StereoObs;
use crate::ncc::{MatchScratch, StereoMatcher};
use crate::par::Workers;
use crate::params::Params;
use crate::preprocess::{equalize_histogram_into, gaussian_blur_into};
use crate::rectify::{RectifiedStereo, Rectifier};
use crate::temporal::GridIndex;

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

/// Scratch space of the per-feature stereo step (one per thread).
#[derive(Debug, Clone, Default)]
pub(super) struct StereoScratch {
    pub(super) matcher: MatchScratch,
    pub(super) lk: Option<LkRefiner>,
    /// LK for tracks started from a predicted position (wider `max_shift`).
    pub(super) lk_track: Option<LkRefiner>,
    pub(super) desc: Vec<f32>,
}

/// Chunk length for splitting `n` features over `pool`: at least 16 features a chunk
/// ([`Workers::chunk_len`]).
pub(super) fn par_chunk_len(n: usize, pool: &Workers) -> usize {
    pool.chunk_len(n, 16)
}

/// Per-frame processing with reusable stage buffers.
#[derive(Debug, Clone)]
pub(super) struct Frontend {
    pub(super) params: Params,
    pub(super) rect: Rectifier,
    pub(super) harris: HarrisDetector,
    pub(super) stereo: StereoMatcher,
    pub(super) lk: LkRefiner,
    pub(super) corners: Vec<Corner>,
    pub(super) grid: GridIndex,
    /// Tracked features per detection bucket, and corners added to it (scratch).
    pub(super) bucket_count: Vec<usize>,
    pub(super) bucket_new: Vec<usize>,
    /// The disparities of a pair's features per detection bucket (scratch of
    /// [`super::stereo::LocalDisparities`]).
    pub(super) disp_cells: Vec<(f32, f32, u32)>,
    /// Corners that are not seeds (scratch of `seeds_first`).
    pub(super) corners_rest: Vec<Corner>,
    pub(super) scratch_img: GrayImage,
    pub(super) scratch: StereoScratch,
    /// One per chunk of the parallel stereo and tracking steps (kept from frame to frame).
    pub(super) chunk_scratch: Vec<StereoScratch>,
    /// One per thread of the parallel matching of new corners (kept from frame to frame).
    pub(super) match_workers: Vec<super::stereo::MatchWorker>,
    /// Worker pool when `params.threads != 1`.
    pub(super) pool: Option<std::sync::Arc<Workers>>,
}

impl Frontend {
    pub(super) fn new(rig: &StereoRig, params: &Params) -> Result<Self> {
        params.validate()?;
        let rect = Rectifier::new(rig)?;
        // Every pixel range the user left open follows from the rectified rig.
        let params = &params.resolve(&rect.geometry);
        Ok(Self {
            params: *params,
            rect,
            // Patches are anchored at integer pixels and LK gives the sub-pixel correspondences,
            // so the detector's own sub-pixel refinement would be unused work.
            harris: HarrisDetector::new(HarrisParams {
                subpixel: false,
                ..params.harris
            })?,
            stereo: StereoMatcher::new(params.stereo)?,
            lk: LkRefiner::new(params.lk),
            corners: Vec::new(),
            grid: GridIndex::default(),
            bucket_count: Vec::new(),
            bucket_new: Vec::new(),
            disp_cells: Vec::new(),
            corners_rest: Vec::new(),
            scratch_img: GrayImage::default(),
            scratch: StereoScratch::default(),
            chunk_scratch: Vec::new(),
            match_workers: Vec::new(),
            pool: match params.threads {
                1 => None,
                // 0: one thread per available core.
                n => Some(std::sync::Arc::new(
                    Workers::new(n).map_err(|e| Error::param("threads", e.to_string()))?,
                )),
            },
        })
    }

    /// The detection buckets of the rectified images.
    pub(super) fn buckets(&self) -> Buckets {
        let g = self.rect.geometry;
        let size = self.params.harris.bucket_size_for(g.width, g.height);
        Buckets::new(size, g.width, g.height)
    }

    pub(super) fn geometry(&self) -> RectifiedStereo {
        self.rect.geometry
    }

    pub(super) fn check_size(&self, img: &ImageView<'_>, which: &str) -> Result<()> {
        let g = &self.rect.geometry;
        if img.width() != g.width || img.height() != g.height {
            return Err(Error::InvalidImage(format!(
                "{which} image is {}x{} but the calibration says {}x{}",
                img.width(),
                img.height(),
                g.width,
                g.height
            )));
        }
        Ok(())
    }

    pub(super) fn preprocess(&mut self, img: &mut GrayImage) -> Result<()> {
        let pp = self.params.preprocess;
        if pp.equalize_histogram {
            equalize_histogram_into(&img.view()?, &mut self.scratch_img);
            std::mem::swap(img, &mut self.scratch_img);
        }
        if pp.denoise_sigma > 0.0 {
            gaussian_blur_into(&img.view()?, pp.denoise_sigma, &mut self.scratch_img)?;
            std::mem::swap(img, &mut self.scratch_img);
        }
        Ok(())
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
        self.check_size(left, "left")?;
        self.check_size(right, "right")?;
        // The two warps are independent: side by side with more than one thread.
        self.rect.rectify_into_in(
            self.pool.as_deref(),
            left,
            right,
            &mut out.left,
            &mut out.right,
        )?;
        self.preprocess(&mut out.left)?;
        self.preprocess(&mut out.right)
    }
}
