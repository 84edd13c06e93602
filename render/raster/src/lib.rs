//! `ttt-raster`: Gaussian splats on the CPU, no GPU and no wgpu.
//!
//! - [`cpu`]: the reference rasterizer, following gsplat's classic 3DGS
//!   conventions exactly, and its exact backward pass.
//! - [`diff`]: the rasterizer as a candle op on [`packed`] Gaussians, so
//!   training and refinement differentiate through it.
//!
//! The wgpu renderer (`ttt-render`) shares [`RenderSettings`] and [`consts`].

pub mod cpu;
pub mod diff;
mod image_out;
pub mod packed;

pub use image_out::{save_png, Image};

/// Settings shared by both renderers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    /// Colour blended in with the final transmittance.
    pub background: [f32; 3],
    /// Highest SH degree to evaluate (the scene's degree caps it as well).
    pub sh_degree_cap: u32,
}

impl RenderSettings {
    /// The official renderer's white background, on which the model is trained and scored.
    pub const WHITE: RenderSettings = RenderSettings { background: [1.0; 3], sh_degree_cap: 3 };
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self { background: [0.0; 3], sh_degree_cap: 3 }
    }
}

/// gsplat classic constants, shared by both renderers.
pub mod consts {
    /// Low-pass added to the 2D covariance diagonal (gsplat `eps2d`).
    pub const EPS_2D: f32 = 0.3;
    /// Gaussians with view depth at or below this are dropped.
    pub const NEAR_PLANE: f32 = 0.01;
    /// Gaussians with view depth at or beyond this are dropped.
    pub const FAR_PLANE: f32 = 1e12;
    /// Contributions with alpha below this are skipped.
    pub const ALPHA_MIN: f32 = 1.0 / 255.0;
    /// Per-Gaussian alpha cap.
    pub const ALPHA_MAX: f32 = 0.999;
    /// Compositing stops before transmittance would fall to this.
    pub const T_MIN: f32 = 1e-4;
    /// Tile size in pixels.
    pub const TILE: u32 = 16;
    /// Frustum clamp margin, as a fraction of the half field of view tangent.
    pub const CLAMP_MARGIN: f32 = 0.3;
    /// Standard deviations per axis of the box that culls and bins a splat (gsplat 1.5.3).
    pub const BOX_SIGMAS: f32 = 3.33;
}
