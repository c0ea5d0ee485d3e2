//! Foundations: the error type, the image container and its sampling, the worker pool, the
//! SIMD helpers, the seeded random numbers, the parameters' ranges and the image size bound. Nothing here knows about stereo.

#[macro_use]
pub(crate) mod simd;
pub mod error;
pub mod file;
pub mod image;
pub mod limits;
pub(crate) mod par;
pub mod range;
pub(crate) mod rng;
