//! stereovo: stereo visual odometry after Rashmi K V, "Visual Odometry using Stereo Vision":
//! rectification (Fusiello et al. 2000), Harris corners, NCC matching, triangulation and QUEST
//! (Shuster & Oh 1981), extended with sub-pixel Lucas-Kanade refinement, robust RANSAC and a
//! reprojection-error refinement.

pub mod camera;
pub mod error;
pub mod harris;
pub mod image;
pub mod lk;
pub mod motion;
pub mod ncc;
pub mod pose;
pub mod preprocess;
pub mod quest;
pub mod rectify;
pub mod triangulate;

pub use error::{Error, Result};
