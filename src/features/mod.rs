//! The per-image and per-feature kernels: pre-processing (histogram equalisation, Gaussian
//! denoising), Harris corners, NCC matching along rows, Lucas-Kanade sub-pixel refinement, and
//! the temporal matching of patch descriptors, and multi-scale corners for matching across a
//! change of scale.

pub mod harris;
pub mod lk;
pub mod ncc;
pub mod preprocess;
pub mod scale_space;
pub mod temporal;
