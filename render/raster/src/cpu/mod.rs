//! The CPU reference rasterizer, following gsplat 1.5 "classic" exactly:
//! pinhole projection, EWA splatting with the 0.3 low-pass and the frustum
//! clamp, SH colour in the view direction, 16x16 tiles sorted by depth and
//! front-to-back compositing with the 1/255 cut-off, 0.999 cap and early stop.

pub mod backward;
mod project;
mod raster;

pub use backward::{render_backward, render_recorded, ForwardRecord};
pub use project::{project_gaussians, ProjectedSplat};
pub use raster::rasterize;

use ttt_scene::{Camera, GaussianSet};

use crate::{Image, RenderSettings};

/// Renders `set` from `camera`: RGB over the background, alpha and expected depth.
pub fn render(set: &GaussianSet, camera: &Camera, settings: &RenderSettings) -> Image {
    let _span =
        tracing::debug_span!("render_cpu", gaussians = set.len(), w = camera.width, h = camera.height).entered();
    let splats = project_gaussians(set, camera, settings.sh_degree_cap);
    rasterize(&splats, camera.width, camera.height, settings.background)
}

#[cfg(test)]
mod tests;
