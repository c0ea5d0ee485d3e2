//! stereovo: stereo visual odometry after Rashmi K V, "Visual Odometry using Stereo Vision":
//! rectification (Fusiello et al. 2000), Harris corners, NCC matching, triangulation and QUEST
//! (Shuster & Oh 1981), extended with sub-pixel Lucas-Kanade refinement, robust RANSAC and a
//! reprojection-error refinement.
//!
//! The crate is built in floors, each importing only from those below it:
//!
//! | floor | folders |
//! | --- | --- |
//! | foundations | [`base`] (error, image, worker pool) and [`geometry`] (camera, pose, rectified stereo, triangulation, QUEST) |
//! | kernels | [`features`] (pre-processing, Harris, NCC, Lucas-Kanade, descriptors) and [`rectify`] |
//! | motion | [`motion`] (RANSAC, refinement, two-view bundle adjustment) |
//! | pipeline | [`params`] and [`pipeline`] (the per-frame stages and the frame loop) |
//! | beside the pipeline | [`io`] (calibration files, recordings, trajectories, evaluation), never imported by it |
//! | faces | the CLI (`cli`), the Python module, and [`synth`] (the renderer behind `stereovo demo`) |

// `!(x > 0.0)` is used on purpose: it is true for NaN, which must be rejected too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
#![warn(missing_docs)]

#[macro_use]
pub mod base;
pub mod features;
pub mod geometry;
pub mod io;
pub mod motion;
pub mod params;
pub mod pipeline;
pub mod rectify;
#[cfg(feature = "synth")]
pub mod synth;

#[cfg(feature = "cli")]
pub mod cli;
#[cfg(feature = "python")]
mod python;

pub use base::error::{Error, EstimationFailure, Result};
pub use base::image::{GrayImage, Image, ImageView};
pub use geometry::camera::{Camera, Distortion, StereoRig};
pub use geometry::pose::{Motion, Pose};
pub use geometry::RectifiedStereo;
pub use params::Params;
pub use pipeline::{
    estimate_pose, CalibrationEstimate, PoseEstimate, RowCorrection, StereoOdometry, TrackingStatus,
};
