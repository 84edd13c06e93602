//! `ttt-recon`: everything in ttt-studio that is not drawing.
//!
//! Cameras, Gaussian scenes and their file formats. This crate never depends
//! on egui or wgpu: data flows files -> `recon` -> `render` -> `ui`.

pub mod atomic_write;
pub mod camera;
pub mod cameras_json;
pub mod dataset;
pub mod demo;
pub mod gaussians;
pub mod glb;
pub mod metrics;
pub mod model;
pub mod pipeline;
pub mod ply;
pub mod prepare;
pub mod scene_file;
pub mod sh;
pub mod sh_rotation;
pub mod splat;
pub mod streaming;
pub mod train;

pub use camera::{Camera, Intrinsics};
pub use gaussians::GaussianSet;
