//! The command implementations behind the CLI.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ttt_recon::cameras_json::read_cameras_json;
use ttt_recon::ply::{read_ply, write_ply};
use ttt_render::{gpu, RenderSettings};

use crate::cli::Backend;

/// Options of `ttt-studio render`.
pub struct RenderArgs {
    pub scene: PathBuf,
    pub cameras: PathBuf,
    pub frame: usize,
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub background: [f32; 3],
    pub sh_degree: u32,
    pub backend: Backend,
    pub out: PathBuf,
}

/// `ttt-studio render`: one frame of a camera file to a PNG.
pub fn render(args: &RenderArgs) -> Result<()> {
    let frames = read_cameras_json(&args.cameras)?;
    let Some(frame) = frames.get(args.frame) else {
        bail!("{}: has {} frames, there is no frame {}", args.cameras.display(), frames.len(), args.frame);
    };
    let cam = frame.camera;
    let (w, h) = match (args.width, args.height) {
        (Some(w), Some(h)) => (w, h),
        (Some(w), None) => (w, ((w as f32) * cam.height as f32 / cam.width as f32).round().max(1.0) as u32),
        (None, Some(h)) => (((h as f32) * cam.width as f32 / cam.height as f32).round().max(1.0) as u32, h),
        (None, None) => (cam.width, cam.height),
    };
    if w == 0 || h == 0 || w > 16384 || h > 16384 {
        bail!("image size {w}x{h} is out of range (1..=16384)");
    }
    let cam = cam.resized(w, h);
    let scene = read_ply(&args.scene)?;
    let settings = RenderSettings { background: args.background, sh_degree_cap: args.sh_degree };
    let start = Instant::now();
    let image = match args.backend {
        Backend::Cpu => ttt_render::cpu::render(&scene, &cam, &settings),
        Backend::Gpu => {
            let ctx = gpu::GpuContext::headless()?;
            tracing::info!(adapter = %ctx.adapter_info.name, "GPU backend");
            gpu::render_offscreen(&ctx, &scene, &cam, &settings)?
        }
    };
    tracing::info!(ms = start.elapsed().as_secs_f64() * 1e3, "rendered");
    ttt_render::save_png(&image, &args.out).with_context(|| format!("{}: could not write the PNG", args.out.display()))?;
    eprintln!("wrote {} ({w}x{h}, {} Gaussians, {:?} backend)", args.out.display(), scene.len(), args.backend);
    Ok(())
}

/// `ttt-studio convert`: read any supported PLY, write the INRIA layout.
pub fn convert(input: &Path, output: &Path) -> Result<()> {
    let scene = read_ply(input)?;
    write_ply(output, &scene)?;
    eprintln!("wrote {} ({} Gaussians, SH degree {})", output.display(), scene.len(), scene.sh_degree);
    Ok(())
}

/// `ttt-studio demo-scene`: the procedural demo scene as a PLY.
pub fn demo_scene(out: &Path, count: usize) -> Result<()> {
    if count == 0 {
        bail!("--count must be at least 1");
    }
    let scene = ttt_recon::demo::demo_scene(count);
    write_ply(out, &scene)?;
    eprintln!("wrote {} ({} Gaussians)", out.display(), scene.len());
    Ok(())
}
