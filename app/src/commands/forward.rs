//! `ttt-studio forward`: the model on tensors in the fixtures' input layout.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ttt_model::{io, ModelConfig, SceneViews, Schedule, StateDict, TttLrm};

use super::args::{FastWeightPrecisionArg, NsPrecisionArg, ScheduleArg};
use super::ranks::{peak_rss_bytes, Ranks};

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
    /// Precision of the fast-weight products (with `--ns-precision bf16`, the fastest mode).
    #[arg(long, value_enum, default_value_t = FastWeightPrecisionArg::F32)]
    pub fast_weight_precision: FastWeightPrecisionArg,
    #[command(flatten)]
    pub distributed: DistributedArgs,
}

/// Sequence parallelism over MPI (a build with `--features mpi`, run under mpirun).
#[derive(clap::Args, Debug, Clone)]
pub struct DistributedArgs {
    /// Shard the views over the ranks of this MPI run (`mpirun -np N ttt-studio ... --distributed`):
    /// each LaCT update sums its gradients over the ranks, rank 0 gathers and writes the result.
    #[arg(long)]
    pub distributed: bool,
    /// With --distributed: check after every LaCT update that the fast weights are bit-identical
    /// on every rank (one small all-reduce per update).
    #[arg(long, requires = "distributed")]
    pub verify_fast_weights: bool,
    /// With --distributed: rank 0 writes each rank's wall time, peak RSS and all-reduced bytes here.
    #[arg(long, requires = "distributed")]
    pub report_json: Option<PathBuf>,
}

impl ForwardArgs {
    /// Loads the model, runs every scene of the inputs and writes the outputs.
    pub fn run(self) -> Result<()> {
        if self.distributed.distributed {
            return self.run_distributed();
        }
        let (model, schedule, scenes) = self.load()?;
        let start = Instant::now();
        let mut outputs = Vec::with_capacity(scenes.len());
        for (i, s) in scenes.iter().enumerate() {
            outputs.push(model.forward(&scene_views(s), schedule, &mut None).with_context(|| format!("scene {i}"))?);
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

    /// The model, schedule and scenes, checked.
    fn load(&self) -> Result<(TttLrm, Schedule, Vec<io::ForwardScene>)> {
        let device = candle_core::Device::Cpu;
        let mut config = ModelConfig::from_file(&self.config)?;
        config.ns_precision = self.ns_precision.into();
        config.fast_weight_precision = self.fast_weight_precision.into();
        let schedule = self.schedule.map_or(config.schedule, Schedule::from);
        let weights = StateDict::load(&self.checkpoint, &device)?;
        let model = TttLrm::from_state_dict(config, &weights, &device)?;
        let scenes = io::read_forward_inputs(&self.inputs, &device)
            .map_err(|e| anyhow::anyhow!("{}: {e}", self.inputs.display()))?;
        for s in &scenes {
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
        }
        Ok((model, schedule, scenes))
    }

    /// Every rank loads the model and inputs and runs its shard; rank 0 writes.
    fn run_distributed(&self) -> Result<()> {
        let ranks = Ranks::start(self.distributed.verify_fast_weights)?;
        let (model, schedule, scenes) = ranks.agree(self.load())?;
        let comm = ranks.collective();
        let start = Instant::now();
        let mut outputs = Vec::with_capacity(scenes.len());
        for (i, s) in scenes.iter().enumerate() {
            let out = model.forward_sharded(&scene_views(s), schedule, &comm).with_context(|| format!("scene {i}"));
            if let Some(g) = ranks.or_abort(out) {
                outputs.push(g);
            }
        }
        let seconds = start.elapsed().as_secs_f64();
        let report = report(&ranks, seconds)?;
        if ranks.is_root() {
            io::write_outputs(&self.out, &outputs).map_err(|e| anyhow::anyhow!("{}: {e}", self.out.display()))?;
            eprintln!(
                "wrote {} ({} scene(s), {} Gaussians each, {seconds:.2} s over {} ranks)",
                self.out.display(),
                outputs.len(),
                outputs.first().map_or(0, |g| g.len()),
                ranks.size()
            );
            eprintln!("{}", report.summary);
            if let Some(path) = &self.distributed.report_json {
                super::support::write_json(path, &report.json)?;
            }
        }
        Ok(())
    }
}

/// One scene of the inputs as the model takes it.
fn scene_views(s: &io::ForwardScene) -> SceneViews<'_> {
    SceneViews {
        images: &s.images,
        cameras: &s.cameras,
        virtual_cameras: &s.virtual_cameras,
        virtual_indices: &s.virtual_indices,
    }
}

/// What a distributed run cost each rank, gathered on every rank.
pub struct RankReport {
    pub summary: String,
    pub json: serde_json::Value,
}

/// Wall time, peak RSS and all-reduce traffic of every rank, and the fast-weight check.
pub fn report(ranks: &Ranks, seconds: f64) -> Result<RankReport> {
    let (bytes, calls, verified) = ranks.traffic();
    let walls = ranks.all_gather(seconds)?;
    let rss = ranks.all_gather(peak_rss_bytes() as f64)?;
    let sent = ranks.all_gather(bytes as f64)?;
    let calls_all = ranks.all_gather(calls as f64)?;
    let verified_all = ranks.all_gather(verified as f64)?;
    let per_rank: Vec<serde_json::Value> = (0..ranks.size())
        .map(|r| {
            serde_json::json!({
                "rank": r,
                "wall_s": walls[r],
                "peak_rss_bytes": rss[r] as u64,
                "allreduce_bytes": sent[r] as u64,
                "allreduce_calls": calls_all[r] as u64,
                "verified_updates": verified_all[r] as u64,
            })
        })
        .collect();
    let per_call = bytes.checked_div(calls).unwrap_or(0);
    let mut summary = format!(
        "ranks: {}; wall {:.2}-{:.2} s; peak RSS {:.0}-{:.0} MiB per rank; {} all-reduces of {} bytes per rank",
        ranks.size(),
        walls.iter().copied().fold(f64::INFINITY, f64::min),
        walls.iter().copied().fold(0.0, f64::max),
        rss.iter().copied().fold(f64::INFINITY, f64::min) / 1048576.0,
        rss.iter().copied().fold(0.0, f64::max) / 1048576.0,
        calls,
        per_call
    );
    if verified > 0 {
        summary.push_str(&format!("; fast weights identical on every rank after each of {verified} updates"));
    }
    let json = serde_json::json!({ "ranks": ranks.size(), "allreduce_bytes_per_call": per_call, "per_rank": per_rank });
    Ok(RankReport { summary, json })
}
