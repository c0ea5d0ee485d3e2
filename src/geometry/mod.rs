//! Geometry every floor above uses: cameras and rigs, poses and motions, the rectified stereo
//! geometry with its observations and correspondences, triangulation (Z = f·b/d), and QUEST
//! (Shuster & Oh 1981) for the rotation that best aligns two sets of vectors.

pub mod camera;
pub mod pose;
pub mod quest;
pub mod stereo;
pub mod triangulate;

pub use stereo::{Correspondence, RectifiedStereo, StereoObs};
