//! The CPU reference rasterizer, following gsplat 1.5 "classic" exactly:
//! pinhole projection, EWA splatting with the 0.3 low-pass and the frustum
//! clamp, SH colour in the view direction, 16x16 tiles sorted by depth and
//! front-to-back compositing with the 1/255 cut-off, 0.999 cap and early stop.

pub mod backward;
mod project;
mod project_backward;
mod raster;

pub use backward::{gradients_views, render_backward, render_recorded, render_recorded_views, ForwardRecord};
pub use project::{project_gaussians, project_world, world_gaussians, ProjectedSplat, WorldGaussian};
pub use project_backward::{project_backward, project_backward_views, ViewGradients};
pub use raster::rasterize;

use rayon::prelude::*;
use ttt_scene::{Camera, GaussianSet};

use crate::{Image, RenderSettings};

/// Renders `set` from `camera`: RGB over the background, alpha and expected depth.
pub fn render(set: &GaussianSet, camera: &Camera, settings: &RenderSettings) -> Image {
    let _span =
        tracing::debug_span!("render_cpu", gaussians = set.len(), w = camera.width, h = camera.height).entered();
    let splats = project_gaussians(set, camera, settings.sh_degree_cap);
    rasterize(&splats, camera.width, camera.height, settings.background)
}

/// `render` from every camera of `cameras` (the views in parallel), sharing the
/// projection's camera-independent work; each image is the one `render` gives, bit for bit.
pub fn render_views(set: &GaussianSet, cameras: &[Camera], settings: &RenderSettings) -> Vec<Image> {
    let _span = tracing::debug_span!("render_cpu_views", gaussians = set.len(), views = cameras.len()).entered();
    let world = world_gaussians(set);
    cameras
        .par_iter()
        .map(|camera| {
            let splats = project_world(set, &world, camera, settings.sh_degree_cap);
            rasterize(&splats, camera.width, camera.height, settings.background)
        })
        .collect()
}

#[cfg(test)]
mod tests;
