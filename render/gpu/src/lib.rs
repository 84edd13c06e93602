//! `ttt-render`: the wgpu splat renderer, used by the viewer (inside egui
//! through a paint callback) and offscreen (render to PNG); it runs on any
//! adapter, lavapipe included.
//!
//! Design: a compute pass projects every Gaussian (same maths as the CPU
//! reference) into a screen-space splat with the union of the 16x16 tiles it
//! touches, clipped to the box where its alpha can reach 1/255 (outside it
//! every pixel is skipped anyway); the CPU sorts the Gaussians by view depth;
//! then one instanced quad per splat, covering that box, is composited front to back
//! with the fixed-function "under" blend into a float accumulation texture.
//! Why quads and not a compute tile rasterizer as in gsplat or Brush: the
//! quad path needs no GPU prefix sums or radix sort, runs on every adapter
//! (lavapipe included) without subgroup or atomics features, and with the
//! tile-aligned quads it composites the same splats in the same order per
//! pixel as the tile rasterizer, so it matches the CPU reference up to the
//! early-stop rule (which fixed-function blending cannot do: at most 1e-4 per
//! pixel) and the accumulation precision. The cost is the CPU depth sort when
//! the camera moves (rayon, about 30-60 ms per 1M Gaussians on 2 cores).

mod context;
mod field;
mod offscreen;
mod renderer;

pub use context::{wanted_features, wanted_limits, GpuContext, GpuError};
pub use field::{render_field_offscreen, FieldRenderer, MAX_FIELD_CHANNELS, MAX_FIELD_HIDDEN};
pub use offscreen::render_offscreen;
pub use renderer::SplatRenderer;
pub use wgpu::Features;
