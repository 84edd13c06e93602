//! `ttt-studio forward`: the model on tensors in the fixtures' input layout.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ttt_model::{io, ModelConfig, SceneViews, Schedule, StateDict, TttLrm};

use super::args::{NsPrecisionArg, ScheduleArg};

/// Run tttLRM on tensors in the fixtures' input layout and write the five Gaussian tensors.
#[derive(clap::Args, Debug)]
pub struct ForwardArgs {
    /// Model weights (.safetensors, or a PyTorch .pt such as the official checkpoints).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Model config (official .yaml, or a fixture's config.json).
    #[arg(long)]
    pub config: PathBuf,
    /// Inputs: image, fxfycxcy, c2w, virtual_fxfycxcy, virtual_c2w, virtual_input_indices.
    #[arg(long)]
    pub inputs: PathBuf,
    /// Output .safetensors with xyz, features, scaling, rotation, opacity.
    #[arg(long)]
    pub out: PathBuf,
    /// Override the config's schedule.
    #[arg(long, value_enum)]
    pub schedule: Option<ScheduleArg>,
    /// Newton-Schulz precision.
    #[arg(long, value_enum, default_value_t = NsPrecisionArg::F32)]
    pub ns_precision: NsPrecisionArg,
}

impl ForwardArgs {
    /// Loads the model, runs every scene of the inputs and writes the outputs.
    pub fn run(self) -> Result<()> {
        let device = candle_core::Device::Cpu;
        let mut config = ModelConfig::from_file(&self.config)?;
        config.ns_precision = self.ns_precision.into();
        let schedule = self.schedule.map_or(config.schedule, Schedule::from);
        let weights = StateDict::load(&self.checkpoint, &device)?;
        let model = TttLrm::from_state_dict(config, &weights, &device)?;
        let scenes = io::read_forward_inputs(&self.inputs, &device)
            .map_err(|e| anyhow::anyhow!("{}: {e}", self.inputs.display()))?;
        let start = Instant::now();
        let mut outputs = Vec::with_capacity(scenes.len());
        for (i, s) in scenes.iter().enumerate() {
            let (_, _, h, w) = s.images.dims4()?;
            let p = model.config.patch;
            if h % p != 0 || w % p != 0 {
                bail!("{}: images are {h}x{w}, not a multiple of the patch size {p}", self.inputs.display());
            }
            if schedule == Schedule::Ar && s.cameras.len() % model.config.miniupdate_views != 0 {
                tracing::warn!(
                    views = s.cameras.len(),
                    chunk = model.config.miniupdate_views,
                    "the ar schedule's last chunk is shorter"
                );
            }
            let scene = SceneViews {
                images: &s.images,
                cameras: &s.cameras,
                virtual_cameras: &s.virtual_cameras,
                virtual_indices: &s.virtual_indices,
            };
            outputs.push(model.forward(&scene, schedule, &mut None).with_context(|| format!("scene {i}"))?);
        }
        io::write_outputs(&self.out, &outputs).map_err(|e| anyhow::anyhow!("{}: {e}", self.out.display()))?;
        eprintln!(
            "wrote {} ({} scene(s), {} Gaussians each, {:.2} s)",
            self.out.display(),
            outputs.len(),
            outputs.first().map_or(0, |g| g.len()),
            start.elapsed().as_secs_f64()
        );
        Ok(())
    }
}
