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
use ttt_recon::train::trainer::{RunRecord, TrainOptions, Trainer};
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
    pub total_steps: Option<usize>,
    /// Weight of the point loss (procedural data only).
    pub point_loss: f32,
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
        let options = TrainOptions { total_steps: c.total_steps.unwrap_or(c.steps).max(1), peak_lr: c.lr, seed: c.seed, ..TrainOptions::default() };
        Trainer::new(config, &weights, options)?
    };
    if let (true, Some(total)) = (c.resume, c.total_steps) {
        trainer.state.options.total_steps = total.max(1);
    }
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
    if trainer.state.runs.is_empty() && start_step > 0 {
        // A checkpoint from before runs were recorded: one row from its history.
        let wall = trainer.state.history.iter().map(|e| e.seconds).sum();
        trainer.state.runs.push(RunRecord { from_step: 0, to_step: start_step, recipe: "earlier run (mixed, 8 in, 4 targets, procedural)".into(), wall_seconds: wall, hardware: hardware() });
    }
    let data_name = c.data.as_ref().map(|d| d.display().to_string()).unwrap_or_else(|| "procedural".into());
    trainer.state.runs.push(RunRecord {
        from_step: start_step,
        to_step: start_step,
        recipe: format!("{}, {} in, {} targets, {data_name}{}", c.schedule, c.input_views, c.target_views, if c.point_loss > 0.0 && c.data.is_none() { format!(", point loss {}", c.point_loss) } else { String::new() }),
        wall_seconds: 0.0,
        hardware: hardware(),
    });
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
    let loss = LossWeights { l1: 0.0, l2: 1.0, ssim: 0.0, points: c.point_loss };
    let pb = crate::pipeline_commands::bar(c.steps as u64, "training");
    let cancel = AtomicBool::new(false);
    let started = Instant::now();
    let mut done = 0;
    while done < c.steps {
        let n = c.save_every.max(1).min(c.steps - done);
        let chunk = trainer.model.config.miniupdate_views.max(1);
        let patch = trainer.model.config.patch;
        let (inputs, targets, schedule) = (c.input_views, c.target_views, c.schedule.clone());
        trainer.train(
            n,
            &mut |step| schedule_of(&schedule, step),
            // The ar recipe: a random number of input views, in whole chunks.
            &mut |step| {
                let k = if schedule_of(&schedule, step) == Schedule::Ar { (chunk * (1 + step % (inputs / chunk).max(1))).min(inputs) } else { inputs };
                data.sample(step, k, targets, resolution, patch)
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
        let step = trainer.state.step;
        if let Some(run) = trainer.state.runs.last_mut() {
            run.to_step = step;
            run.wall_seconds = started.elapsed().as_secs_f64();
        }
        trainer.save(&c.out)?;
        write_card(&c.out, &trainer)?;
    }
    pb.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    eprintln!("trained {} steps in {wall:.0} s; last 50 steps mean training PSNR {:.2} dB; saved {}", c.steps, recent_psnr(&trainer, trainer.state.step), c.out.display());
    Ok(())
}

fn hardware() -> String {
    format!("{} CPU threads", rayon::current_num_threads())
}

/// Mean training PSNR of the 50 steps before `step`.
fn recent_psnr(t: &Trainer, step: usize) -> f64 {
    let recent: Vec<_> = t.state.history.iter().filter(|e| e.step <= step).rev().take(50).collect();
    recent.iter().map(|e| e.psnr as f64).sum::<f64>() / recent.len().max(1) as f64
}

/// Rewrites MODEL_CARD.md: the model's description and the runs table from
/// the training state; metrics sections already in the card are kept.
fn write_card(dir: &Path, t: &Trainer) -> Result<()> {
    let card = dir.join("MODEL_CARD.md");
    let cfg = &t.model.config;
    let old = std::fs::read_to_string(&card).unwrap_or_default();
    let metrics = old.find("\n## Metrics").map(|i| old[i..].to_string()).unwrap_or_default();
    let (h, w) = cfg.image_size.unwrap_or((0, 0));
    let tokens = (h / cfg.patch) * (w / cfg.patch);
    // Multiply-adds per token of the dense layers (attention and LaCT projections, MLP,
    // fast-weight apply), times 2 for FLOPs; attention scores and the LaCT update are extra.
    let per_token = cfg.n_layer * (4 * cfg.d * cfg.d + 4 * cfg.d * cfg.d + 2 * cfg.mlp_inter_multi * cfg.d * cfg.d + 3 * cfg.d * cfg.lact_hidden());
    let mut text = format!(
        "# tttLRM small (ttt-studio bundled model)\n\n\
         - Architecture: tttLRM as the official code (`recon/src/model`), d {}, {} layers, attention head {}, \
         LaCT head {} (x{} hidden), patch {}, SH degree {}, {}x{} images ({tokens} tokens per view).\n\
         - Parameters: {} ({:.1} MB as float32).\n\
         - Compute: about {:.1} MFLOPs per view in the dense layers ({} tokens x 2 x {} multiply-adds).\n\
         - Data: procedural scenes (`recon/src/train/procedural.rs`: textured spheres, boxes and cylinders on a \
         ground disc with orbiting cameras, and textured rooms with forward-moving cameras; baked Lambert light), \
         rendered on white by the project's CPU rasterizer. Inputs are views spread along each trajectory, targets the others.\n\
         - Loss: L2 on the target renders; runs whose recipe says \"point loss W\" add W times the point loss (`recon/src/train/lrm.rs`: the L1 error of the log distance of each input pixel's Gaussian to the surface it sees, from the generator's exact geometry; an auxiliary signal that is not in the paper). Optimiser: AdamW (peak lr {}, {} warm-up steps, cosine to {}x over {} steps, \
         weight decay {}, global-norm clip {}). Schedules: `mixed` alternates `full` steps and `ar` steps with 4 or 8 input views in 4-view chunks.\n\
         - Continue training: `ttt-studio train --out assets/models/tttlrm-small --resume --steps N --point-loss 0.01` (appends a row below; `--total-steps` sets a new cosine length).\n\n\
         ## Runs\n\n| from step | to step | recipe | wall | hardware | train PSNR (last 50 steps) |\n| ---: | ---: | --- | ---: | --- | ---: |\n",
        cfg.d, cfg.n_layer, cfg.attn_head_dim, cfg.lact_head_dim, cfg.lact_inter_multi, cfg.patch, cfg.sh_degree, w, h,
        t.model.parameter_count(), t.model.parameter_count() as f64 * 4.0 / 1e6,
        2.0 * tokens as f64 * per_token as f64 / 1e6, tokens, per_token,
        t.state.options.peak_lr, t.state.options.warmup_steps, t.state.options.min_lr_ratio, t.state.options.total_steps,
        t.state.options.weight_decay, t.state.options.clip_norm,
    );
    for r in &t.state.runs {
        text.push_str(&format!(
            "| {} | {} | {} | {:.0} s | {} | {:.2} dB |\n",
            r.from_step, r.to_step, r.recipe, r.wall_seconds, r.hardware, recent_psnr(t, r.to_step)
        ));
    }
    text.push_str(&metrics);
    ttt_recon::atomic_write::write_atomic(&card, |w| std::io::Write::write_all(w, text.as_bytes()))?;
    Ok(())
}

/// `ttt-studio model-card`: scores a checkpoint folder's model on the
/// procedural test set and on a real dataset and appends the numbers to its MODEL_CARD.md.
pub fn model_card_command(dir: &Path, scenes: usize, refine_steps: usize, real: Option<&Path>) -> Result<()> {
    let config = ModelConfig::from_file(&dir.join("config.json"))?;
    let weights = ttt_recon::model::StateDict::load(&dir.join("model.safetensors"), &candle_core::Device::Cpu)?;
    let model = std::sync::Arc::new(ttt_recon::model::TttLrm::from_state_dict(config, &weights, &candle_core::Device::Cpu)?);
    let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("train_state.json"))?)?;
    let step = state["step"].as_u64().unwrap_or(0);
    // Refresh the description and the runs table first (this binary's wording).
    if let Ok(trainer) = Trainer::resume(dir) {
        write_card(dir, &trainer)?;
    }
    let start = Instant::now();
    let s = crate::model_eval::procedural_test_set(&model, scenes, refine_steps)?;
    let mut text = format!(
        "\n## Metrics at step {step}\n\nProcedural test set: {scenes} scenes (seed {}), 8 input views and 4 held-out views each, \
         {}x{}, PSNR / SSIM on the held-out views (white background):\n\n| reconstruction | PSNR | SSIM |\n| --- | ---: | ---: |\n\
         | feed-forward (full) | {:.2} dB | {:.4} |\n| streaming, 4-view chunks, regenerate | {:.2} dB | {:.4} |\n\
         | streaming, 4-view chunks, Predict&Merge | {:.2} dB | {:.4} |\n",
        crate::model_eval::TEST_SEED,
        model.config.image_size.map_or(0, |s| s.1),
        model.config.image_size.map_or(0, |s| s.0),
        s.feed_forward.0, s.feed_forward.1, s.regenerate.0, s.regenerate.1, s.predict_merge.0, s.predict_merge.1
    );
    if refine_steps > 0 {
        text.push_str(&format!("| feed-forward + {refine_steps} refine steps | {:.2} dB | {:.4} |\n", s.refined.0, s.refined.1));
    }
    if let Some(real) = real {
        let ds = crate::pipeline_commands::open(real)?;
        let (h, w) = model.config.image_size.unwrap_or((64, 96));
        let opts = ttt_recon::pipeline::ReconstructOptions::feed_forward(&model, false);
        let rec = ttt_recon::pipeline::reconstruct(&model, &ds, &opts, &|_| {})?;
        let scores = crate::pipeline_commands::score(&rec.scene, &rec.prepared.tests, None)?;
        let n = scores.len().max(1) as f64;
        text.push_str(&format!(
            "\n{}: {} inputs, held-out every 8th frame ({} views) at {w}x{h}: feed-forward PSNR {:.2} dB, SSIM {:.4}.\n",
            real.display(),
            rec.prepared.inputs.len(),
            scores.len(),
            scores.iter().map(|v| v.psnr).sum::<f64>() / n,
            scores.iter().map(|v| v.ssim).sum::<f64>() / n
        ));
    }
    text.push_str(&format!("\n(Scored by `ttt-studio model-card` in {:.0} s.)\n", start.elapsed().as_secs_f64()));
    eprint!("{text}");
    let card = dir.join("MODEL_CARD.md");
    let mut all = std::fs::read_to_string(&card).unwrap_or_default();
    all.push_str(&text);
    ttt_recon::atomic_write::write_atomic(&card, |w| std::io::Write::write_all(w, all.as_bytes()))?;
    Ok(())
}

/// `ttt-studio procedural`: one procedural scene as a posed image folder.
pub fn procedural_command(out: &Path, seed: u64, index: u64, views: usize, (h, w): (u32, u32)) -> Result<()> {
    if views < 2 {
        bail!("--views must be at least 2");
    }
    std::fs::create_dir_all(out.join("images")).with_context(|| format!("{}: cannot create", out.display()))?;
    let rendered = crate::train_data::procedural_views(seed, index, views, (w, h));
    let mut frames = Vec::with_capacity(rendered.len());
    for v in &rendered {
        let name = format!("images/{:03}.png", v.frame);
        let png = image::RgbImage::from_fn(w, h, |x, y| image::Rgb(v.rgb.get_pixel(x, y).0.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)));
        png.save(out.join(&name)).with_context(|| format!("{}: cannot write", out.join(&name).display()))?;
        frames.push((name, v.camera));
    }
    ttt_recon::cameras_json::write_cameras_json(&out.join("opencv_cameras.json"), &frames)?;
    eprintln!("wrote {} ({} views of procedural scene {index} of seed {seed}, {w}x{h})", out.display(), frames.len());
    Ok(())
}
