//! `ttt-ui`: the egui panels and widgets of ttt-studio.
//!
//! Each panel is a small struct with a `ui(&mut self, ui)` method. No model
//! code lives here and no wgpu pipelines: the viewport only hands the
//! renderer of `ttt-render` to egui through a paint callback.

pub mod chunk_plots;
pub mod comparison;
pub mod composite_panel;
pub mod frusta;
pub mod geometry_panel;
pub mod help;
pub mod orbit;
pub mod status_bar;
pub mod stream_controls;
pub mod view_settings;
pub mod view_strip;
pub mod viewport;

pub use orbit::{OrbitCamera, UpAxis};
pub use viewport::{SceneHandle, Viewport};
