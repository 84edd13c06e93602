//! Optimising Gaussians by gradient descent through a differentiable
//! rasterizer: parameter packing, losses, Adam, initialisation from sparse
//! points, test-time refinement, LRM training on procedural or real data, and
//! the held-out scoring that the model card and the workbench share. The
//! rasterizer is `ttt-raster`'s CPU op, passed in as a `DifferentiableRenderer`.

pub mod adam;
pub mod data;
pub mod densify;
pub mod exposure;
pub mod field_refine;
pub mod fill;
pub mod held_out;
pub mod init;
pub mod losses;
pub mod lrm;
pub mod model_eval;
pub mod prefetch;
pub mod procedural;
pub mod recipe;
pub mod refine;
pub mod trainer;

pub use refine::{refine, DifferentiableRenderer, RefineOptions, RefineProgress, RefineResult, RefineView};
