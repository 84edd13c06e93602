//! Optimising Gaussians by gradient descent through a differentiable
//! rasterizer: parameter packing, losses, Adam, initialisation from sparse
//! points, and test-time refinement. The rasterizer itself lives in `render`
//! and is passed in through `DifferentiableRenderer`, so this crate stays
//! free of drawing code.

pub mod adam;
pub mod init;
pub mod losses;
pub mod lrm;
pub mod packed;
pub mod procedural;
pub mod refine;
pub mod trainer;

pub use refine::{refine, DifferentiableRenderer, RefineOptions, RefineProgress, RefineResult, RefineView};
