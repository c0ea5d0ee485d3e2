//! What sits beside the pipeline and is never imported by it: calibration files by format,
//! recordings (image folders, datasets, bags) and their pairing, trajectory files (KITTI, TUM),
//! the evaluation against ground truth, and the numbers of odometry messages.

pub mod calib;
pub mod eval;
pub mod odom;
pub mod output;
pub mod recording;
pub mod trajectory;
