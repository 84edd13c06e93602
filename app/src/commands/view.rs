//! `ttt-studio view` (the default): the workbench window.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;

use crate::{StudioApp, StudioOptions};

/// Open the viewer window (the default without a subcommand).
#[derive(clap::Args, Debug, Default)]
pub struct ViewArgs {
    /// A scene (.ply, .compressed.ply, .glb, .splat, .spz) to view, or an image set (dataset folder or camera file) to stream;
    /// the bundled procedural scene when none is given.
    pub file: Option<PathBuf>,
    /// Start streaming the image set as soon as it is open (as if Play were pressed).
    #[arg(long)]
    pub play: bool,
    /// Stream with this checkpoint (.safetensors or official .pt) instead of the bundled model.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Its config (default: config.json or config.yaml beside it).
    #[arg(long, requires = "checkpoint")]
    pub config: Option<PathBuf>,
    /// A StreamVGGT checkpoint that estimates the cameras of an image folder without any.
    #[arg(long)]
    pub geometry_checkpoint: Option<PathBuf>,
    /// Its config.json (default: beside it).
    #[arg(long, requires = "geometry_checkpoint")]
    pub geometry_config: Option<PathBuf>,
}

impl ViewArgs {
    /// Opens the window and runs it until it closes.
    pub fn run(self) -> Result<()> {
        let options = eframe::NativeOptions {
            viewport: egui::ViewportBuilder::default()
                .with_title("ttt-studio")
                .with_inner_size([1280.0, 800.0])
                .with_drag_and_drop(true),
            renderer: eframe::Renderer::Wgpu,
            wgpu_options: wgpu_configuration(),
            ..Default::default()
        };
        // Without a file, the bundled scene (shipped inside the binary), prepared and waiting for Play.
        let open = match self.file {
            Some(f) => Some(f),
            None => match ttt_process::bundled::scene_dir() {
                Ok(dir) => Some(dir),
                Err(e) => {
                    eprintln!("warning: the bundled scene could not be written out: {e:#}");
                    None
                }
            },
        };
        let model = self
            .checkpoint
            .map(|weights| ttt_process::models::ModelChoice::Checkpoint { weights, config: self.config });
        let geometry = self.geometry_checkpoint.map(|w| {
            let beside = ttt_process::GeometryChoice::beside(w);
            ttt_process::GeometryChoice { config: self.geometry_config.unwrap_or(beside.config.clone()), ..beside }
        });
        let opts = StudioOptions { open, play: self.play, model, geometry, ..Default::default() };
        eframe::run_native("ttt-studio", options, Box::new(|cc| Ok(Box::new(StudioApp::new(cc, opts)))))
            .map_err(|e| anyhow::anyhow!("could not open the window: {e}"))
    }
}

/// egui's wgpu setup, asking the device for the renderer's features and the
/// adapter's buffer limits so million-splat scenes fit.
fn wgpu_configuration() -> egui_wgpu::WgpuConfiguration {
    let mut setup = egui_wgpu::WgpuSetupCreateNew::without_display_handle();
    setup.device_descriptor = Arc::new(|adapter| {
        let base = wgpu::Limits { max_texture_dimension_2d: 8192, ..wgpu::Limits::default() };
        wgpu::DeviceDescriptor {
            label: Some("ttt-studio"),
            required_features: ttt_render::wanted_features(adapter),
            required_limits: ttt_render::wanted_limits(adapter, base),
            ..Default::default()
        }
    });
    egui_wgpu::WgpuConfiguration { wgpu_setup: egui_wgpu::WgpuSetup::CreateNew(setup), ..Default::default() }
}
