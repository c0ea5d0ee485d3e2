//! Foundations: the error type, the image container and its sampling, the worker pool, the
//! SIMD helpers, the seeded random numbers and the parameters' ranges. Nothing here knows about stereo.

#[macro_use]
pub(crate) mod simd;
pub mod error;
pub mod file;
pub mod image;
pub(crate) mod par;
pub mod range;
pub(crate) mod rng;
