//! What sits beside the pipeline and is never imported by it: calibration files by format,
//! recordings (image folders, datasets, bags) and their pairing, trajectory files (KITTI, TUM)
//! and the evaluation against ground truth.

pub mod calib;
pub mod eval;
pub mod recording;
pub mod trajectory;
