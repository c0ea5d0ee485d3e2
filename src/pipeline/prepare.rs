//! The first stage of a pair: its size checked against the calibration, both images
//! rectified by warping (Fusiello, Trucco & Verri 2000; the maps are built once in
//! `Rectifier`) and optionally pre-processed (histogram equalisation, Gaussian denoising), as
//! the paper's pipeline does before detection.

use nalgebra::{Isometry3, Matrix6, Vector3};

use super::frame::FrameData;
use crate::base::error::{Error, Result};
use crate::base::image::{GrayImage, ImageView};
use crate::base::par::Workers;
use crate::features::preprocess::{equalize_histogram_into, gaussian_blur_into, PreprocessParams};
use crate::geometry::camera::StereoRig;
use crate::geometry::RectifiedStereo;
use crate::rectify::Rectifier;

/// Rectification and pre-processing, with the warp maps and a scratch image.
#[derive(Debug, Clone)]
pub(super) struct Prepare {
    rect: Rectifier,
    params: PreprocessParams,
    scratch: GrayImage,
}

impl Prepare {
    pub(super) fn new(rig: &StereoRig, params: PreprocessParams) -> Result<Self> {
        Ok(Self {
            rect: Rectifier::new(rig)?,
            params,
            scratch: GrayImage::default(),
        })
    }

    /// The rectified geometry the pipeline works in.
    pub(super) fn geometry(&self) -> RectifiedStereo {
        self.rect.geometry
    }

    /// A motion of the rectified left camera, for the physical left camera.
    pub(super) fn motion_to_physical(&self, m: &Isometry3<f64>) -> Isometry3<f64> {
        self.rect.motion_to_physical(m)
    }

    /// A covariance of a rectified motion, for the physical left camera.
    pub(super) fn covariance_to_physical(&self, c: &Matrix6<f64>) -> Matrix6<f64> {
        self.rect.covariance_to_physical(c)
    }

    /// A covariance factor (6 x 7) of a rectified motion, for the physical left camera.
    pub(super) fn factor_to_physical(
        &self,
        f: &crate::geometry::pose::SystematicFactor,
    ) -> crate::geometry::pose::SystematicFactor {
        self.rect.factor_to_physical(f)
    }

    /// A point of the rectified left frame, in the physical left camera.
    pub(super) fn point_to_physical(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rect.point_to_physical(p)
    }

    /// The rotation from the physical left camera into the rectified left frame.
    pub(super) fn r_rect_left(&self) -> nalgebra::Matrix3<f64> {
        self.rect.r_rect_left
    }

    /// The rotation from the physical right camera into the rectified right frame.
    pub(super) fn r_rect_right(&self) -> nalgebra::Matrix3<f64> {
        self.rect.r_rect_right
    }

    fn check_size(&self, img: &ImageView<'_>, which: &str) -> Result<()> {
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

    fn preprocess(&mut self, img: &mut GrayImage) -> Result<()> {
        let pp = self.params;
        if pp.equalize_histogram {
            equalize_histogram_into(&img.view()?, &mut self.scratch);
            std::mem::swap(img, &mut self.scratch);
        }
        if pp.denoise_sigma > 0.0 {
            gaussian_blur_into(&img.view()?, pp.denoise_sigma, &mut self.scratch)?;
            std::mem::swap(img, &mut self.scratch);
        }
        Ok(())
    }

    /// Checks, rectifies and pre-processes one pair into `out.left` / `out.right` (the two
    /// warps side by side on `pool`).
    pub(super) fn run(
        &mut self,
        pool: Option<&Workers>,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        out: &mut FrameData,
    ) -> Result<()> {
        self.check_size(left, "left")?;
        self.check_size(right, "right")?;
        self.rect
            .rectify_into_in(pool, left, right, &mut out.left, &mut out.right)?;
        self.preprocess(&mut out.left)?;
        self.preprocess(&mut out.right)
    }
}
