//! `ttt-studio model-card`: scores a checkpoint folder's model on the
//! procedural test set (and a real dataset) and appends the numbers to its
//! MODEL_CARD.md; and the card's description and runs table, which `train`
//! rewrites after each save.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;
use ttt_model::ModelConfig;
use ttt_train::procedural::ProceduralSet;
use ttt_train::trainer::Trainer;

/// Score a checkpoint folder on the procedural test set (and a real dataset) and append it to its MODEL_CARD.md.
#[derive(clap::Args, Debug)]
pub struct ModelCardArgs {
    /// Checkpoint folder (default: a copy of the bundled model's, written to the user's cache).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    #[arg(long, default_value_t = 8)]
    pub scenes: usize,
    /// Also score feed-forward + this many refine steps.
    #[arg(long, default_value_t = 20)]
    pub refine: usize,
    /// A real posed dataset to score as well.
    #[arg(long)]
    pub real: Option<PathBuf>,
    /// Another checkpoint folder to score on the same test set, side by side with this one's
    /// decoders (the triplane model's card sets the bundled Gaussian model beside it).
    #[arg(long)]
    pub beside: Option<PathBuf>,
}

impl ModelCardArgs {
    /// Scores the model and appends the metrics to the card.
    pub fn run(self) -> Result<()> {
        let dir = match self.dir {
            Some(d) => d,
            None => {
                let d = ttt_process::bundled::checkpoint_dir()?;
                eprintln!("model card of the bundled model, in its copy at {} (pass --dir assets/models/tttlrm-small in the source tree to update the shipped card)", d.display());
                d
            }
        };
        score_and_append(&dir, self.scenes, self.refine, self.real.as_deref(), self.beside.as_deref())
    }
}

/// The machine, as the runs table records it.
pub(crate) fn hardware() -> String {
    format!("{} CPU threads", rayon::current_num_threads())
}

/// Mean training PSNR of the 50 steps before `step`.
pub(crate) fn recent_psnr(t: &Trainer, step: usize) -> f64 {
    let recent: Vec<_> = t.state.history.iter().filter(|e| e.step <= step).rev().take(50).collect();
    recent.iter().map(|e| e.psnr as f64).sum::<f64>() / recent.len().max(1) as f64
}

/// The card's paragraph on the triplane decoder, for a model that has one (its shape read
/// from the weights).
fn triplane_paragraph(t: &Trainer) -> String {
    // The shape as the model reads it (the tensors' sizes, checked against each other).
    let d = t.model.config.d;
    let Ok(Some(head)) = ttt_model::triplane::TriplaneHead::from_state_dict(&t.model.state_dict(), d) else {
        return String::new();
    };
    let ttt_model::triplane::TriplaneShape { resolution: r, patch, channels, hidden, shell, detail, .. } = head.shape;
    let per_plane = head.shape.tokens_per_plane();
    let decoded = match detail {
        0 => format!("decoded into {channels}-channel planes (a linear map of each token to its patch)"),
        d => format!(
            "decoded into {channels}-channel planes (a linear map of each token to its patch plus a {d}-unit GELU \
             MLP of it, the detail path)"
        ),
    };
    let (samples, shell_samples) =
        (ttt_train::lrm::TRIPLANE_TRAIN_SAMPLES, ttt_train::lrm::TRIPLANE_TRAIN_SHELL_SAMPLES);
    let space = if shell > 0.0 {
        let inner = (r as f32 / (1.0 + shell)).round();
        format!(
            "{r}x{r} cells in {patch}x{patch} patches: the box [-1, 1]^3 of the normalised frame on the middle \
             {inner}x{inner}, and all space beyond it contracted into a shell of {shell} box half-sides around it, \
             so a room's walls and a capture's background have cells too"
        )
    } else {
        format!("{r}x{r} cells in {patch}x{patch} patches over the box [-1, 1]^3 of the normalised frame")
    };
    let sampling = if shell > 0.0 {
        format!("{samples} stratified samples a ray in the box and {shell_samples} in the shell")
    } else {
        format!("{samples} stratified samples a ray")
    };
    format!(
        "- Triplane decoder (`recon/model/src/triplane.rs`, ours; the release has none): 3 x {per_plane} learnable plane \
         tokens (XY, XZ, YZ; {space}), apply-only through the backbone, {decoded}; summed \
         bilinear features through a {hidden}-unit ReLU MLP to density and colour, volume-rendered on white \
         (`render/volume`). Runs whose recipe starts with `triplane` train it and the backbone together: L2 on a \
         random quarter of every target's pixels, {sampling}; the backbone starts from the bundled Gaussian model \
         (`--init`; a model trained without the shell or the detail path grows them with `--grow-shell` and \
         `--grow-detail`), the virtual-view decoder is \
         carried along untrained.\n\
         - Continue training: `ttt-studio train --out assets/models/tttlrm-small-triplane --resume --decoder triplane \
         --steps N` from the source tree.\n\n"
    )
}

/// Rewrites MODEL_CARD.md: the model's description and the runs table from
/// the training state; metrics sections already in the card are kept.
pub(crate) fn write_card(dir: &Path, t: &Trainer) -> Result<()> {
    let card = dir.join("MODEL_CARD.md");
    let cfg = &t.model.config;
    let old = std::fs::read_to_string(&card).unwrap_or_default();
    let metrics = old.find("\n## Metrics").map(|i| old[i..].to_string()).unwrap_or_default();
    let (h, w) = cfg.image_size.unwrap_or((0, 0));
    let tokens = (h / cfg.patch) * (w / cfg.patch);
    // Multiply-adds per token of the dense layers (attention and LaCT projections, MLP,
    // fast-weight apply), times 2 for FLOPs; attention scores and the LaCT update are extra.
    let per_token = cfg.n_layer
        * (4 * cfg.d * cfg.d
            + 4 * cfg.d * cfg.d
            + 2 * cfg.mlp_inter_multi * cfg.d * cfg.d
            + 3 * cfg.d * cfg.lact_hidden());
    // The bundled model's folder keeps its name in the card wherever the tree is.
    let bundled = dir.ends_with("assets/models/tttlrm-small");
    let (title, out) = if bundled {
        ("tttLRM small (ttt-studio bundled model)".to_string(), "assets/models/tttlrm-small".to_string())
    } else {
        let name = dir.file_name().map_or(dir.display().to_string(), |n| n.to_string_lossy().into());
        (format!("tttLRM ({name})"), dir.display().to_string())
    };
    let mut text = format!(
        "# {title}\n\n\
         - Architecture: tttLRM as the official code (`recon/model`), d {}, {} layers, attention head {}, \
         LaCT head {} (x{} hidden), patch {}, SH degree {}, {}x{} images ({tokens} tokens per view).\n\
         - Parameters: {} ({:.1} MB as float32).\n\
         - Compute: about {:.1} MFLOPs per view in the dense layers ({} tokens x 2 x {} multiply-adds).\n\
         - Data: procedural scenes (`recon/train/src/procedural/`), rendered on white by the project's CPU rasterizer. \
         `classic` (every run whose recipe does not name a set): textured spheres, boxes and cylinders on a \
         ground disc with orbiting cameras, and textured rooms with forward-moving cameras; baked Lambert light. \
         `captures`: turntable objects, forward-facing table scenes before a backdrop, objects on a desk in a furnished \
         room orbited at one height (often on a sheet of paper) and furnished rooms walked through, \
         with superquadrics, unions, thin structures and terrain, noise and cell textures, shadows and a specular term, \
         and a random image size and lens per scene; `mixed`: three classic scenes in eight, the tabletop twice. Inputs are views spread along each trajectory, targets the others.\n\
         - Loss: L2 on the target renders; runs whose recipe says \"point loss W\" add W times the point loss (`recon/train/src/lrm.rs`: the L1 error of the log distance of each input pixel's Gaussian to the surface it sees, from the generator's exact geometry; an auxiliary signal that is not in the paper). Optimiser: AdamW (peak lr {}, {} warm-up steps, cosine to {}x over {} steps, \
         weight decay {}, global-norm clip {}). Schedules: `mixed` alternates `full` steps and `ar` steps, which cycle through 4 and 8 input views in 4-view chunks. Runs whose recipe reads plain `mixed` (every run to step 11200) used an earlier recipe in which every `ar` step took all 8 input views, so `ar` never trained with 4.\n\
         - Novel-view head (TTT-LVSM, the paper's pretraining; `recon/model/src/novel_view.rs`): target views enter as their rays alone, apply-only, and a linear head makes each token's patch of RGB. Runs whose recipe starts with `novel-view` trained only it (L2 against the target images, no rasterizer); `gaussians + novel-view` runs sum both losses.\n\
         - Continue training: `ttt-studio train --out {out} --resume --steps N` from the source tree (appends a row below and keeps the last run's data, views and point loss; `--total-steps` sets a new cosine length; after a run that trained one head, which a resume otherwise continues, add `--train-all --objective gaussians` and the Gaussian runs' `--point-loss`).\n\n\
         {}\
         ## Runs\n\n| from step | to step | recipe | wall | hardware | train PSNR (last 50 steps) |\n| ---: | ---: | --- | ---: | --- | ---: |\n",
        cfg.d, cfg.n_layer, cfg.attn_head_dim, cfg.lact_head_dim, cfg.lact_inter_multi, cfg.patch, cfg.sh_degree, w, h,
        t.model.parameter_count(), t.model.parameter_count() as f64 * 4.0 / 1e6,
        2.0 * tokens as f64 * per_token as f64 / 1e6, tokens, per_token,
        t.state.options.peak_lr, t.state.options.warmup_steps, t.state.options.min_lr_ratio, t.state.options.total_steps,
        t.state.options.weight_decay, t.state.options.clip_norm,
        triplane_paragraph(t),
    );
    for r in &t.state.runs {
        text.push_str(&format!(
            "| {} | {} | {} | {:.0} s | {} | {:.2} dB |\n",
            r.from_step,
            r.to_step,
            r.recipe,
            r.wall_seconds,
            r.hardware,
            recent_psnr(t, r.to_step)
        ));
    }
    text.push_str(&metrics);
    ttt_scene::atomic_write::write_atomic(&card, |w| std::io::Write::write_all(w, text.as_bytes()))?;
    Ok(())
}

/// `ttt-studio model-card`: scores a checkpoint folder's model on the
/// procedural test set and on a real dataset and appends the numbers to its MODEL_CARD.md.
fn load_folder(dir: &Path) -> Result<(std::sync::Arc<ttt_model::TttLrm>, u64)> {
    let config = ModelConfig::from_file(&dir.join("config.json"))?;
    let weights = ttt_model::StateDict::load(&dir.join("model.safetensors"), &candle_core::Device::Cpu)?;
    let model = std::sync::Arc::new(ttt_model::TttLrm::from_state_dict(config, &weights, &candle_core::Device::Cpu)?);
    let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("train_state.json"))?)?;
    Ok((model, state["step"].as_u64().unwrap_or(0)))
}

fn score_and_append(
    dir: &Path,
    scenes: usize,
    refine_steps: usize,
    real: Option<&Path>,
    beside: Option<&Path>,
) -> Result<()> {
    let (model, step) = load_folder(dir)?;
    // Refresh the description and the runs table first (this binary's wording).
    if let Ok(trainer) = Trainer::resume(dir) {
        write_card(dir, &trainer)?;
    }
    let start = Instant::now();
    let set = ttt_train::model_eval::procedural_test_set(&model, ProceduralSet::Classic, scenes, refine_steps)?;
    let s = set.all;
    let mut text = format!(
        "\n## Metrics at step {step}\n\nProcedural test set: {scenes} scenes (seed {}), 8 input views and 4 held-out views each, \
         {}, PSNR / SSIM on the held-out views (white background):\n\n| reconstruction | PSNR | SSIM |\n| --- | ---: | ---: |\n\
         | feed-forward (full) | {:.2} dB | {:.4} |\n| streaming, 4-view chunks, regenerate | {:.2} dB | {:.4} |\n\
         | streaming, 4-view chunks, Predict&Merge | {:.2} dB | {:.4} |\n",
        ttt_train::model_eval::TEST_SEED,
        model.config.resolution(),
        s.feed_forward.0, s.feed_forward.1, s.regenerate.0, s.regenerate.1, s.predict_merge.0, s.predict_merge.1
    );
    if refine_steps > 0 {
        text.push_str(&format!(
            "| feed-forward + {refine_steps} refine steps | {:.2} dB | {:.4} |\n",
            s.refined.0, s.refined.1
        ));
    }
    if let Some((p, q)) = s.novel_feed_forward {
        text.push_str(&format!("| novel-view head, feed-forward (full) | {p:.2} dB | {q:.4} |\n"));
    }
    if let Some((p, q)) = s.novel_streaming {
        text.push_str(&format!("| novel-view head, streaming, 4-view chunks | {p:.2} dB | {q:.4} |\n"));
    }
    if let Some((p, q)) = s.triplane_feed_forward {
        text.push_str(&format!("| triplane decoder, feed-forward (full) | {p:.2} dB | {q:.4} |\n"));
    }
    if let Some((p, q)) = s.triplane_streaming {
        text.push_str(&format!("| triplane decoder, streaming, 4-view chunks | {p:.2} dB | {q:.4} |\n"));
    }
    // The capture-like scenes (turntable, forward-facing, tabletop, walkthrough), feed-forward and streamed.
    let captures = ttt_train::model_eval::procedural_test_set(&model, ProceduralSet::Captures, scenes, 0)?;
    text.push_str(&format!(
        "\nCapture-like procedural test set (`--procedural captures`): {scenes} scenes (seed {}), 8 input views and \
         4 held-out views each, rendered at their own size and lens and resized to {}; PSNR / SSIM of the Gaussian decoder:\n\n\
         | scenes | feed-forward | streaming, regenerate | streaming, Predict&Merge |\n| --- | ---: | ---: | ---: |\n",
        ttt_train::model_eval::TEST_SEED,
        model.config.resolution(),
    ));
    let cell = |v: (f64, f64)| format!("{:.2} dB / {:.4}", v.0, v.1);
    for (name, sc) in std::iter::once((format!("all ({scenes})"), &captures.all))
        .chain(captures.by_kind.iter().map(|(k, n, sc)| (format!("{} ({n})", k.name()), sc)))
    {
        text.push_str(&format!(
            "| {name} | {} | {} | {} |\n",
            cell(sc.feed_forward),
            cell(sc.regenerate),
            cell(sc.predict_merge)
        ));
    }
    if let Some(other) = beside {
        let (b, b_step) = load_folder(other)?;
        let o = ttt_train::model_eval::procedural_test_set(&b, ProceduralSet::Classic, scenes, 0)?;
        // Feed-forward PSNR per kind of scene, in the kinds' order.
        let kinds: Vec<String> = set.by_kind.iter().map(|(k, n, _)| format!("{} ({n})", k.name())).collect();
        let per_kind = |t: &ttt_train::model_eval::TestSetScores, triplane: bool| -> String {
            t.by_kind
                .iter()
                .map(|(_, _, s)| {
                    let ff = if triplane { s.triplane_feed_forward } else { Some(s.feed_forward) };
                    ff.map_or("-".into(), |v| format!("{:.2} dB", v.0))
                })
                .collect::<Vec<_>>()
                .join(" | ")
        };
        let row = |name: String, ff: (f64, f64), st: (f64, f64), kinds: String| {
            format!("| {name} | {:.2} dB / {:.4} | {:.2} dB / {:.4} | {kinds} |\n", ff.0, ff.1, st.0, st.1)
        };
        text.push_str(&format!(
            "\nSide by side on the same test set (feed-forward and streaming-regenerate, PSNR / SSIM; then feed-forward \
             PSNR per kind of scene):\n\n\
             | decoder (checkpoint) | feed-forward | streaming, 4-view chunks, regenerate | {} |\n| --- | ---: | ---: |{}\n",
            kinds.iter().map(|k| format!("feed-forward, {k}")).collect::<Vec<_>>().join(" | "),
            " ---: |".repeat(kinds.len())
        ));
        let name =
            |d: &Path| d.file_name().map_or_else(|| d.display().to_string(), |n| n.to_string_lossy().into_owned());
        let oa = &o.all;
        text.push_str(&row(
            format!("Gaussians ({} at step {b_step})", name(other)),
            oa.feed_forward,
            oa.regenerate,
            per_kind(&o, false),
        ));
        if let (Some(ff), Some(st)) = (oa.triplane_feed_forward, oa.triplane_streaming) {
            text.push_str(&row(format!("triplane ({} at step {b_step})", name(other)), ff, st, per_kind(&o, true)));
        }
        text.push_str(&row(
            format!("Gaussians ({} at step {step})", name(dir)),
            s.feed_forward,
            s.regenerate,
            per_kind(&set, false),
        ));
        if let (Some(ff), Some(st)) = (s.triplane_feed_forward, s.triplane_streaming) {
            text.push_str(&row(format!("triplane ({} at step {step})", name(dir)), ff, st, per_kind(&set, true)));
        }
    }
    if let Some(real) = real {
        let ds = super::support::open(real)?;
        let resolution = model.config.resolution();
        let opts = ttt_pipeline::reconstruct::ReconstructOptions::feed_forward(&model, false);
        let rec = ttt_pipeline::reconstruct::reconstruct(&model, &ds, &opts, &|_| {})?;
        let scores = super::support::score(&rec.scene, &rec.prepared.tests, None)?;
        text.push_str(&format!(
            "\n{}: {} inputs, held-out every 8th frame ({} views) at {resolution}: feed-forward PSNR {:.2} dB, SSIM {:.4}",
            real.display(),
            rec.prepared.inputs.len(),
            scores.len(),
            super::support::mean(&scores, |v| v.psnr),
            super::support::mean(&scores, |v| v.ssim)
        ));
        if model.novel_view.is_some() {
            let settings = ttt_pipeline::streaming::StreamSettings { streaming: false, ..Default::default() };
            let prepared = std::sync::Arc::new(rec.prepared.clone());
            let mut run = ttt_pipeline::streaming::StreamRun::new(
                model.clone(),
                prepared,
                settings,
                ttt_model::stream::StreamMode::Causal,
                None,
            )?;
            while run.step()?.is_some() {}
            if let Some((p, q)) = run.score_novel_views()? {
                text.push_str(&format!("; novel-view head feed-forward PSNR {p:.2} dB, SSIM {q:.4}"));
            }
        }
        text.push_str(".\n");
    }
    text.push_str(&format!("\n(Scored by `ttt-studio model-card` in {:.0} s.)\n", start.elapsed().as_secs_f64()));
    eprint!("{text}");
    let card = dir.join("MODEL_CARD.md");
    let mut all = std::fs::read_to_string(&card).unwrap_or_default();
    all.push_str(&text);
    ttt_scene::atomic_write::write_atomic(&card, |w| std::io::Write::write_all(w, all.as_bytes()))?;
    Ok(())
}
