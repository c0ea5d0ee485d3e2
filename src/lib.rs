//! stereovo: stereo visual odometry after Rashmi K V, "Visual Odometry using Stereo Vision":
//! rectification (Fusiello et al. 2000), Harris corners, NCC matching, triangulation and QUEST
//! (Shuster & Oh 1981), extended with sub-pixel Lucas-Kanade refinement, robust RANSAC and a
//! reprojection-error refinement.

// `!(x > 0.0)` is used on purpose: it is true for NaN, which must be rejected too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
#![warn(missing_docs)]

#[macro_use]
mod simd;
pub mod calib;
pub mod camera;
#[cfg(feature = "cli")]
pub mod cli;
pub mod error;
pub mod eval;
pub mod harris;
pub mod image;
pub mod lk;
pub mod motion;
pub mod ncc;
mod par;
pub mod params;
pub mod pipeline;
pub mod pose;
pub mod preprocess;
#[cfg(feature = "python")]
mod python;
pub mod quest;
pub mod recording;
pub mod rectify;
pub mod scenarios;
pub mod synth;
pub mod temporal;
pub mod trajectory;
pub mod triangulate;

pub use camera::{Camera, Distortion, StereoRig};
pub use error::{Error, EstimationFailure, Result};
pub use image::{GrayImage, ImageView};
pub use params::Params;
pub use pipeline::{estimate_pose, PoseEstimate, StereoOdometry, TrackingStatus};
pub use pose::{Motion, Pose};
