//! `ttt-studio train`: trains tttLRM (from scratch or resuming a checkpoint
//! folder) on procedural scenes or a real dataset, saves checkpoints and
//! appends each run to the folder's MODEL_CARD.md.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ttt_recon::model::random_init::random_state_dict;
use ttt_recon::model::{ModelConfig, Schedule};
use ttt_recon::train::losses::LossWeights;
use ttt_recon::train::trainer::{TrainOptions, Trainer};
use ttt_render::diff::CpuDiffRenderer;

use crate::train_data::{TrainData, WHITE};

/// The bundled model's shape: small enough to train and run on a laptop CPU.
pub fn small_config() -> ModelConfig {
    let mut c = ModelConfig::new(64, 4, 32, 64, 2);
    c.image_size = Some((64, 96));
    c.miniupdate_views = 4;
    c
}

/// Options of `ttt-studio train`.
pub struct TrainCommand {
    pub out: PathBuf,
    pub resume: bool,
    pub steps: usize,
    pub config: Option<PathBuf>,
    pub data: Option<PathBuf>,
    pub input_views: usize,
    pub target_views: usize,
    pub schedule: String,
    pub save_every: usize,
    pub seed: u64,
    pub lr: f64,
}

fn schedule_of(name: &str, step: usize) -> Schedule {
    match name {
        "ar" => Schedule::Ar,
        "mixed" if step % 2 == 1 => Schedule::Ar,
        _ => Schedule::Full,
    }
}

/// `ttt-studio train`.
pub fn train_command(c: &TrainCommand) -> Result<()> {
    if !["full", "ar", "mixed"].contains(&c.schedule.as_str()) {
        bail!("--schedule must be full, ar or mixed");
    }
    let mut trainer = if c.resume {
        Trainer::resume(&c.out).with_context(|| format!("{}: cannot resume", c.out.display()))?
    } else {
        if c.out.join("model.safetensors").exists() {
            bail!("{}: already holds a model; pass --resume to continue it, or choose another --out", c.out.display());
        }
        let config = match &c.config {
            Some(p) => ModelConfig::from_file(p)?,
            None => small_config(),
        };
        if config.image_size.is_none() {
            bail!("the config must give an image size (image_size, image_size_x)");
        }
        let weights = random_state_dict(&config, c.seed, &candle_core::Device::Cpu)?;
        let options = TrainOptions { total_steps: c.steps.max(1), peak_lr: c.lr, seed: c.seed, ..TrainOptions::default() };
        Trainer::new(config, &weights, options)?
    };
    let (h, w) = trainer.model.config.image_size.context("the config gives no image size")?;
    let resolution = (w as u32, h as u32);
    let data = match &c.data {
        None => TrainData::Procedural { seed: trainer.state.options.seed },
        Some(dir) => {
            let ds = crate::pipeline_commands::open(dir)?;
            let opts = ttt_recon::prepare::PrepareOptions { resolution, holdout: false, ..Default::default() };
            TrainData::Views(ttt_recon::prepare::prepare(&ds, &opts, &|_, _| {})?.inputs)
        }
    };
    let start_step = trainer.state.step;
    eprintln!(
        "training {} parameters ({}x{}, {} views in, {} targets) from step {start_step} for {} steps",
        trainer.model.parameter_count(),
        w,
        h,
        c.input_views,
        c.target_views,
        c.steps
    );
    let renderer = CpuDiffRenderer { settings: WHITE };
    let loss = LossWeights { l1: 0.0, l2: 1.0, ssim: 0.0 };
    let pb = crate::pipeline_commands::bar(c.steps as u64, "training");
    let cancel = AtomicBool::new(false);
    let started = Instant::now();
    let mut done = 0;
    while done < c.steps {
        let n = c.save_every.max(1).min(c.steps - done);
        let chunk = trainer.model.config.miniupdate_views.max(1);
        let (inputs, targets, schedule) = (c.input_views, c.target_views, c.schedule.clone());
        trainer.train(
            n,
            &mut |step| schedule_of(&schedule, step),
            // The ar recipe: a random number of input views, in whole chunks.
            &mut |step| {
                let k = if schedule_of(&schedule, step) == Schedule::Ar { (chunk * (1 + step % (inputs / chunk).max(1))).min(inputs) } else { inputs };
                data.sample(step, k, targets, resolution)
            },
            &renderer,
            &loss,
            &mut |e| {
                pb.inc(1);
                pb.set_message(format!("loss {:.4} psnr {:.2}", e.loss, e.psnr));
                if e.step % 25 == 0 {
                    tracing::info!(step = e.step, loss = e.loss, psnr = e.psnr, lr = e.lr, grad_norm = e.grad_norm, "train");
                }
            },
            &cancel,
        )?;
        done += n;
        trainer.save(&c.out)?;
    }
    pb.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let recent: Vec<_> = trainer.state.history.iter().rev().take(50).collect();
    let mean_psnr = recent.iter().map(|e| e.psnr as f64).sum::<f64>() / recent.len().max(1) as f64;
    eprintln!("trained {} steps in {wall:.0} s; last 50 steps mean training PSNR {mean_psnr:.2} dB; saved {}", c.steps, c.out.display());
    append_card(&c.out, &trainer, c, start_step, wall, mean_psnr)?;
    Ok(())
}

/// Appends this run to MODEL_CARD.md (creating it with the model's description first).
fn append_card(dir: &Path, t: &Trainer, c: &TrainCommand, from: usize, wall: f64, mean_psnr: f64) -> Result<()> {
    let card = dir.join("MODEL_CARD.md");
    let cfg = &t.model.config;
    let mut text = std::fs::read_to_string(&card).unwrap_or_else(|_| {
        let (h, w) = cfg.image_size.unwrap_or((0, 0));
        let tokens = (h / cfg.patch) * (w / cfg.patch);
        // Multiply-adds per token of the dense layers (attention and LaCT projections, MLP,
        // fast-weight apply), times 2 for FLOPs; attention scores are extra.
        let per_token = cfg.n_layer * (4 * cfg.d * cfg.d + 4 * cfg.d * cfg.d + 2 * cfg.mlp_inter_multi * cfg.d * cfg.d + 3 * cfg.d * cfg.lact_hidden());
        format!(
            "# tttLRM small (ttt-studio bundled model)\n\n\
             - Architecture: tttLRM as the official code (`recon/src/model`), d {}, {} layers, attention head {}, \
             LaCT head {} (x{} hidden), patch {}, SH degree {}, {}x{} images ({tokens} tokens per view).\n\
             - Parameters: {} ({:.1} MB as float32).\n\
             - Compute: about {:.1} MFLOPs per view in the dense layers ({} tokens x 2 x {} multiply-adds).\n\
             - Data: procedural scenes (`recon/src/train/procedural.rs`: textured spheres, boxes and cylinders on a \
             ground disc with orbiting cameras, and textured rooms with forward-moving cameras; baked Lambert light), \
             rendered on white by the project's CPU rasterizer. Inputs are views spread along each trajectory, targets the others.\n\
             - Loss: L2 on the target renders. Optimiser: AdamW (warm-up, cosine decay, weight decay 0.05, global-norm clip 1).\n\n\
             ## Runs\n\n| from step | to step | schedule | inputs | targets | wall | hardware | last-50 train PSNR |\n| ---: | ---: | --- | ---: | ---: | ---: | --- | ---: |\n",
            cfg.d, cfg.n_layer, cfg.attn_head_dim, cfg.lact_head_dim, cfg.lact_inter_multi, cfg.patch, cfg.sh_degree, w, h,
            t.model.parameter_count(), t.model.parameter_count() as f64 * 4.0 / 1e6,
            2.0 * tokens as f64 * per_token as f64 / 1e6, tokens, per_token
        )
    });
    let hw = format!("{} CPU threads", rayon::current_num_threads());
    let data = c.data.as_ref().map(|d| d.display().to_string()).unwrap_or_else(|| "procedural".into());
    text.push_str(&format!(
        "| {from} | {} | {} | {} | {} | {wall:.0} s | {hw}, {data} | {mean_psnr:.2} dB |\n",
        t.state.step, c.schedule, c.input_views, c.target_views
    ));
    ttt_recon::atomic_write::write_atomic(&card, |w| std::io::Write::write_all(w, text.as_bytes()))?;
    Ok(())
}
