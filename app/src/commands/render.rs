//! `ttt-studio render`: one camera of a camera file to a PNG.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ttt_datasets::cameras_json::read_cameras_json;
use ttt_raster::RenderSettings;

use super::args::{parse_rgb, Backend};

/// Render one camera of an opencv_cameras.json to an 8-bit RGB PNG.
#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    /// The scene (.ply, .glb, .splat or .spz).
    #[arg(long)]
    pub scene: PathBuf,
    /// Cameras in the opencv_cameras.json format.
    #[arg(long)]
    pub cameras: PathBuf,
    /// Which frame of the camera file.
    #[arg(long, default_value_t = 0)]
    pub frame: usize,
    /// Output width (default: the frame's w; height follows the aspect if only one is given).
    #[arg(long)]
    pub width: Option<u32>,
    /// Output height (default: the frame's h).
    #[arg(long)]
    pub height: Option<u32>,
    /// Background colour as r,g,b in 0..1.
    #[arg(long, default_value = "0,0,0", value_parser = parse_rgb)]
    pub background: [f32; 3],
    /// Highest SH degree to evaluate.
    #[arg(long, default_value_t = 3)]
    pub sh_degree: u32,
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
}

impl RenderArgs {
    /// Renders the frame and writes the PNG.
    pub fn run(self) -> Result<()> {
        let frames = read_cameras_json(&self.cameras)?;
        let Some(frame) = frames.get(self.frame) else {
            bail!("{}: has {} frames, there is no frame {}", self.cameras.display(), frames.len(), self.frame);
        };
        let cam = frame.camera;
        let (w, h) = match (self.width, self.height) {
            (Some(w), Some(h)) => (w, h),
            (Some(w), None) => (w, ((w as f32) * cam.height as f32 / cam.width as f32).round().max(1.0) as u32),
            (None, Some(h)) => (((h as f32) * cam.width as f32 / cam.height as f32).round().max(1.0) as u32, h),
            (None, None) => (cam.width, cam.height),
        };
        if w == 0 || h == 0 || w > 16384 || h > 16384 {
            bail!("image size {w}x{h} is out of range (1..=16384)");
        }
        let cam = cam.resized(w, h);
        let scene = ttt_formats::scene_file::read_scene(&self.scene)?;
        let settings = RenderSettings { background: self.background, sh_degree_cap: self.sh_degree };
        let start = Instant::now();
        let image = match self.backend {
            Backend::Cpu => ttt_raster::cpu::render(&scene, &cam, &settings),
            Backend::Gpu => {
                let ctx = ttt_render::GpuContext::headless()?;
                tracing::info!(adapter = %ctx.adapter_info.name, "GPU backend");
                ttt_render::render_offscreen(&ctx, &scene, &cam, &settings)?
            }
        };
        tracing::info!(ms = start.elapsed().as_secs_f64() * 1e3, "rendered");
        ttt_raster::save_png(&image, &self.out)
            .with_context(|| format!("{}: could not write the PNG", self.out.display()))?;
        eprintln!("wrote {} ({w}x{h}, {} Gaussians, {:?} backend)", self.out.display(), scene.len(), self.backend);
        Ok(())
    }
}
