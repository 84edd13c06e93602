//! `ttt-studio geometry`: StreamVGGT on images in the fixtures' input layout.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor};
use ttt_geometry::pose::cameras_tensor;
use ttt_geometry::{CacheBudget, StreamVggt, VggtOutput};

/// Run StreamVGGT on images and write its cameras, depth and point maps.
#[derive(clap::Args, Debug)]
pub struct GeometryArgs {
    /// Model weights (.safetensors, or the official .pt: StreamVGGT's checkpoints.pth or VGGT-1B's model.pt).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Model config (a fixture's config.json; sizes it leaves out take the official values).
    #[arg(long)]
    pub config: PathBuf,
    /// Inputs .safetensors with `images` `[S, 3, H, W]`, RGB in [0, 1], H and W multiples of 14.
    #[arg(long, conflicts_with = "input", required_unless_present = "input")]
    pub inputs: Option<PathBuf>,
    /// Or a folder of unposed images (.png, .jpg; name order): estimate their cameras.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// With --inputs: output .safetensors (pose_enc, extrinsics, intrinsics, depth, depth_conf,
    /// world_points, world_points_conf). With --input: a folder for opencv_cameras.json (the images'
    /// own pixels, first camera's frame), depth/*.npy and points.ply.
    #[arg(long)]
    pub out: PathBuf,
    /// One frame at a time with the KV cache (the official `inference`) instead of all at once.
    #[arg(long)]
    pub streaming: bool,
    /// With --streaming: keep every cached frame (StreamVGGT), IncVGGT's top-k most relevant and the
    /// newest, or the newest k + 1 (a fixed window).
    #[arg(long, value_enum, default_value_t = MemoryArg::Full)]
    pub memory: MemoryArg,
    /// Frames kept besides the newest, for --memory topk and window.
    #[arg(long, default_value_t = 5)]
    pub k: usize,
    /// For --memory topk: one selection for every layer (relevance summed over layers) instead of one per layer.
    #[arg(long)]
    pub shared: bool,
    /// With --input and --streaming: feed composite views of the frames (IncVGGT's input side; written
    /// to OUT/composites with composite.json), each at the frames' scale, instead of the frames.
    #[arg(long, requires = "input")]
    pub composite: bool,
    #[command(flatten)]
    pub composite_flags: super::composite::CompositeFlags,
}

/// The streaming cache's policy.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum MemoryArg {
    Full,
    Topk,
    Window,
}

impl GeometryArgs {
    fn budget(&self) -> Result<CacheBudget> {
        if self.memory != MemoryArg::Full && !self.streaming {
            bail!("--memory {:?} bounds the streaming cache: add --streaming", self.memory);
        }
        if self.shared && self.memory != MemoryArg::Topk {
            bail!("--shared chooses how top-k selects: it needs --memory topk");
        }
        Ok(match self.memory {
            MemoryArg::Full => CacheBudget::FULL,
            MemoryArg::Topk => CacheBudget { shared: self.shared, ..CacheBudget::incvggt(self.k) },
            MemoryArg::Window => CacheBudget::window(self.k),
        })
    }
}

impl GeometryArgs {
    /// Loads the model, runs the frames and writes the outputs.
    pub fn run(self) -> Result<()> {
        let device = Device::Cpu;
        let budget = self.budget()?;
        let model = StreamVggt::load(&self.checkpoint, &self.config, &device)?;
        if let Some(dir) = &self.input {
            return self.folder(&model, dir, budget);
        }
        let inputs = self.inputs.as_ref().expect("clap requires --inputs or --input");
        let images = read_images(inputs, &device)?;
        let (s, _, h, w) = images.dims4()?;
        let start = Instant::now();
        let outputs: Vec<VggtOutput> = if self.streaming {
            let mut stream = model.stream_with(budget);
            (0..s)
                .map(|i| stream.step(&images.narrow(0, i, 1)?).with_context(|| format!("frame {i}")))
                .collect::<Result<_>>()?
        } else {
            vec![model.forward(&images)?]
        };
        let cat = |f: fn(&VggtOutput) -> &Tensor| -> Result<Tensor> {
            let parts: Vec<&Tensor> = outputs.iter().map(f).collect();
            Ok(Tensor::cat(&parts, 0)?.unsqueeze(0)?)
        };
        let pose = cat(VggtOutput::pose_enc)?;
        let (extrinsics, intrinsics) = cameras_tensor(&pose.squeeze(0)?, h, w)?;
        let tensors = HashMap::from([
            ("pose_enc".to_string(), pose),
            ("extrinsics".to_string(), extrinsics),
            ("intrinsics".to_string(), intrinsics),
            ("depth".to_string(), cat(|o| &o.depth)?),
            ("depth_conf".to_string(), cat(|o| &o.depth_conf)?),
            ("world_points".to_string(), cat(|o| &o.world_points)?),
            ("world_points_conf".to_string(), cat(|o| &o.world_points_conf)?),
        ]);
        ttt_scene::atomic_write::write_atomic_via(&self.out, |tmp| candle_core::safetensors::save(&tensors, tmp))
            .with_context(|| format!("{}: cannot write", self.out.display()))?;
        eprintln!(
            "wrote {} ({s} frames of {w}x{h}, {}, {:.2} s)",
            self.out.display(),
            if self.streaming { "streaming" } else { "all at once" },
            start.elapsed().as_secs_f64()
        );
        Ok(())
    }
}

impl GeometryArgs {
    /// Cameras, depth and points for a folder of images.
    fn folder(&self, model: &StreamVggt, dir: &std::path::Path, budget: CacheBudget) -> Result<()> {
        let bar = indicatif::ProgressBar::new(0);
        let mut progress = |done: usize, total: usize| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        };
        let budget = self.streaming.then_some(budget);
        let (input, frame_width) = if self.composite {
            if !self.streaming {
                bail!("--composite feeds views of different sizes, one at a time: add --streaming");
            }
            let opts = self.composite_flags.options()?;
            let (frames, dataset) = super::composite::frames_of(dir)?;
            let input_size = ttt_datasets::image_file::oriented_dimensions(&frames[0].path)?;
            let run = ttt_pipeline::composite::compose_frames(
                &frames,
                dataset.as_ref(),
                &opts,
                self.composite_flags.max_size,
                &|_, _| {},
            )?;
            let folder = self.out.join("composites");
            super::composite::write_composites(
                &run,
                &folder,
                &opts,
                model.config.patch_size as u32,
                false,
                input_size,
            )?;
            let (tin, tout) = run.tokens(model.config.patch_size as u32);
            eprintln!(
                "{} frames -> {} composites in {} (tokens {tin} -> {tout} at the frames' size)",
                run.frames.len(),
                run.composites.len(),
                folder.display()
            );
            (folder, Some(run.working_size.0))
        } else {
            (dir.to_path_buf(), None)
        };
        let summary =
            ttt_pipeline::poses::estimate_poses_at(model, &input, &self.out, budget, frame_width, &mut progress)
                .with_context(|| format!("estimating the poses of {}", input.display()))?;
        bar.finish_and_clear();
        eprintln!(
            "wrote {} ({} frames at {}x{}, {} points in points.ply, {:.1} s)",
            summary.cameras_file.display(),
            summary.frames,
            summary.network_size.0,
            summary.network_size.1,
            summary.points,
            summary.seconds
        );
        Ok(())
    }
}

/// The `images` tensor, checked: four dimensions, three channels, finite values.
fn read_images(path: &std::path::Path, device: &Device) -> Result<Tensor> {
    let mut t = candle_core::safetensors::load(path, device)
        .map_err(|e| anyhow::anyhow!("{}: not a readable safetensors file ({e})", path.display()))?;
    let Some(images) = t.remove("images") else { bail!("{}: no tensor \"images\"", path.display()) };
    let dims = images.dims().to_vec();
    if dims.len() != 4 || dims[1] != 3 || dims[0] == 0 {
        bail!("{}: \"images\" has shape {dims:?}, expected [frames, 3, height, width]", path.display());
    }
    let images = images.to_dtype(DType::F32)?;
    let values: Vec<f32> = images.flatten_all()?.to_vec1()?;
    if values.iter().any(|v| !v.is_finite()) {
        bail!("{}: \"images\" holds values that are not finite", path.display());
    }
    Ok(images)
}
