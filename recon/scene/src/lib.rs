//! `ttt-scene`: the types every part of ttt-studio shares.
//!
//! Cameras (OpenCV convention), Gaussian sets with their spherical
//! harmonics, image metrics and the seeded RNG. No file formats, no candle,
//! no drawing: the model, the formats and the renderers all build on this.

pub mod atomic_write;
pub mod camera;
pub mod demo;
pub mod gaussians;
pub mod mesh;
pub mod metrics;
pub mod pose_selection;
pub mod resolution;
pub mod sh;
pub mod sh_rotation;
pub mod similarity;
pub mod triplane;

pub use camera::{Camera, Intrinsics};
pub use gaussians::GaussianSet;
pub use resolution::Resolution;
