//! `ttt-studio view` (the default): the workbench window.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;

use crate::{StudioApp, StudioOptions};

/// Open the viewer window (the default without a subcommand).
#[derive(clap::Args, Debug, Default)]
pub struct ViewArgs {
    /// A scene (.ply, .compressed.ply, .glb, .splat, .spz) or a triplane field (.triplane) to view, or an image set (dataset folder or camera file) to stream;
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
    /// The decoder to show: `triplane` reads the fast weights into a triplane field (without
    /// --checkpoint the bundled tttlrm-small-triplane streams); switchable in the window.
    #[arg(long, value_enum, default_value_t = super::args::DecoderChoice::Gaussian)]
    pub decoder: super::args::DecoderChoice,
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
        let triplane = self.decoder == super::args::DecoderChoice::Triplane;
        let model = match self.checkpoint {
            Some(weights) => Some(ttt_process::models::ModelChoice::Checkpoint { weights, config: self.config }),
            None if triplane => Some(ttt_process::models::ModelChoice::BundledTriplane),
            None => None,
        };
        let decoder = if triplane {
            ttt_ui::stream_controls::Decoder::Triplane
        } else {
            ttt_ui::stream_controls::Decoder::Gaussian
        };
        let geometry = self.geometry_checkpoint.map(|w| {
            let beside = ttt_process::GeometryChoice::beside(w);
            ttt_process::GeometryChoice { config: self.geometry_config.unwrap_or(beside.config.clone()), ..beside }
        });
        let opts = StudioOptions { open, play: self.play, model, geometry, decoder, ..Default::default() };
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
