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

/// `ttt-studio convert`: any supported scene file to any other (by extension).
pub fn convert(input: &Path, output: &Path) -> Result<()> {
    let scene = ttt_recon::scene_file::read_scene(input)?;
    ttt_recon::scene_file::write_scene(output, &scene)?;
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

/// Options of `ttt-studio forward`.
pub struct ForwardArgs {
    pub checkpoint: PathBuf,
    pub config: PathBuf,
    pub inputs: PathBuf,
    pub out: PathBuf,
    pub schedule: Option<crate::cli::ScheduleArg>,
    pub ns_precision: crate::cli::NsPrecisionArg,
}

/// `ttt-studio forward`: the model on a fixture-layout input file.
pub fn forward(args: &ForwardArgs) -> Result<()> {
    use ttt_recon::model::{io, ModelConfig, NsPrecision, Schedule, SceneViews, StateDict, TttLrm};
    let device = candle_core::Device::Cpu;
    let mut config = ModelConfig::from_file(&args.config)?;
    config.ns_precision = match args.ns_precision {
        crate::cli::NsPrecisionArg::F32 => NsPrecision::F32,
        crate::cli::NsPrecisionArg::Bf16 => NsPrecision::Bf16,
    };
    let schedule = match args.schedule {
        Some(crate::cli::ScheduleArg::Full) => Schedule::Full,
        Some(crate::cli::ScheduleArg::Ar) => Schedule::Ar,
        None => config.schedule,
    };
    let weights = StateDict::load(&args.checkpoint, &device)?;
    let model = TttLrm::from_state_dict(config, &weights, &device)?;
    let scenes = io::read_forward_inputs(&args.inputs, &device).map_err(|e| anyhow::anyhow!("{}: {e}", args.inputs.display()))?;
    let start = Instant::now();
    let mut outputs = Vec::with_capacity(scenes.len());
    for (i, s) in scenes.iter().enumerate() {
        let (_, _, h, w) = s.images.dims4()?;
        let p = model.config.patch;
        if h % p != 0 || w % p != 0 {
            bail!("{}: images are {h}x{w}, not a multiple of the patch size {p}", args.inputs.display());
        }
        if schedule == Schedule::Ar && s.cameras.len() % model.config.miniupdate_views != 0 {
            tracing::warn!(views = s.cameras.len(), chunk = model.config.miniupdate_views, "the ar schedule's last chunk is shorter");
        }
        let scene = SceneViews { images: &s.images, cameras: &s.cameras, virtual_cameras: &s.virtual_cameras, virtual_indices: &s.virtual_indices };
        outputs.push(model.forward(&scene, schedule, &mut None).with_context(|| format!("scene {i}"))?);
    }
    io::write_outputs(&args.out, &outputs).map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
    eprintln!(
        "wrote {} ({} scene(s), {} Gaussians each, {:.2} s)",
        args.out.display(),
        outputs.len(),
        outputs.first().map_or(0, |g| g.len()),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
