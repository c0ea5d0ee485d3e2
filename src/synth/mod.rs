//! Test fixtures users also run: a deterministic stereo renderer with known poses
//! (`render`) and the rendered rigs and scenes the tests, benches and `stereovo demo` use
//! (`scenarios`). Behind the `synth` feature (on by default, and needed by the CLI and the
//! Python module); nothing below the faces of the crate imports it.

pub mod drives;
pub mod render;
pub mod scenarios;

pub use render::*;
