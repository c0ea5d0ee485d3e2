//! Foundations: the error type, the image container and its sampling, the worker pool, the
//! SIMD helpers and the seeded random numbers. Nothing here knows about stereo.

#[macro_use]
pub(crate) mod simd;
pub mod error;
pub mod image;
pub(crate) mod par;
pub(crate) mod rng;
