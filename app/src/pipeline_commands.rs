//! `reconstruct`, `eval` and `cameras`: the dataset pipeline from the terminal,
//! with indicatif progress bars (drawn only on a terminal) and tracing logs.

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use ttt_recon::cameras_json::write_cameras_json;
use ttt_recon::dataset::{open_dataset, Dataset};
use ttt_recon::metrics::{psnr, ssim};
use ttt_recon::model::{MergePolicy, Schedule, TttLrm};
use ttt_recon::pipeline::{reconstruct, Progress, ReconstructOptions};
use ttt_recon::prepare::{prepare, Normalization, PrepareOptions, PreparedView};
use ttt_recon::scene_file::{read_scene, write_scene};
use ttt_recon::GaussianSet;
use ttt_render::RenderSettings;

use crate::cli::{MergeArg, ModelArgs, NormalizeArg, ScheduleArg};
use crate::models::ModelChoice;

/// The official renderer's background.
const WHITE: [f32; 3] = [1.0, 1.0, 1.0];

pub(crate) fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}").unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> "));
    pb.set_message(what.to_string());
    pb.enable_steady_tick(Duration::from_millis(200));
    pb
}

/// Opens the dataset and tells the user what was found (and any distortion).
pub(crate) fn open(input: &Path) -> Result<Dataset> {
    let dataset = open_dataset(input)?;
    eprintln!("{}: {} frames ({}), {} sparse points", dataset.source.display(), dataset.frames.len(), dataset.format, dataset.points.len());
    for w in dataset.warnings() {
        eprintln!("warning: {w}");
    }
    Ok(dataset)
}

/// Loads the model (the bundled one without a checkpoint) with the CLI's overrides applied.
fn load_model(args: &ModelArgs, checkpoint: Option<&Path>) -> Result<Arc<TttLrm>> {
    if args.chunk == Some(0) {
        bail!("--chunk must be at least 1");
    }
    let choice = match checkpoint {
        None => {
            eprintln!("model: the bundled tttlrm-small (give --checkpoint for another)");
            ModelChoice::Bundled
        }
        Some(c) => ModelChoice::Checkpoint { weights: c.to_path_buf(), config: args.config.clone() },
    };
    crate::models::load(&choice, |c| {
        if let Some(k) = args.chunk {
            c.miniupdate_views = k;
        }
    })
}

fn prepare_options(args: &ModelArgs, resolution: (u32, u32)) -> PrepareOptions {
    PrepareOptions {
        resolution,
        views: args.views,
        virtual_views: args.virtual_views,
        normalization: match args.normalize {
            NormalizeArg::Mean => Normalization::MeanCamera,
            NormalizeArg::First => Normalization::FirstCamera,
        },
        holdout: !args.no_holdout,
        seed: args.seed,
    }
}

/// The model resolution (width, height): `--resolution HxW` or the config's image size.
fn model_resolution(args: &ModelArgs, model: &TttLrm) -> Result<(u32, u32)> {
    match (args.resolution, model.config.image_size) {
        (Some((h, w)), _) => Ok((w, h)),
        (None, Some((h, w))) => Ok((w as u32, h as u32)),
        (None, None) => bail!("the model config gives no image size; choose one with --resolution HxW"),
    }
}

/// A reconstruction and its timings, for `reconstruct` and `eval`.
fn run_reconstruction(args: &ModelArgs, checkpoint: Option<&Path>, dataset: &Dataset) -> Result<ttt_recon::pipeline::Reconstruction> {
    let model = load_model(args, checkpoint)?;
    let resolution = model_resolution(args, &model)?;
    let schedule = match args.schedule {
        Some(ScheduleArg::Full) => Schedule::Full,
        Some(ScheduleArg::Ar) => Schedule::Ar,
        None => model.config.schedule,
    };
    let merge = args.merge.map(|m| match m {
        MergeArg::Regenerate => MergePolicy::Regenerate,
        MergeArg::PredictMerge => MergePolicy::PredictMerge,
    });
    let opts = ReconstructOptions { prepare: prepare_options(args, resolution), schedule, merge, prune: !args.no_prune };
    let loading = bar(0, "loading");
    let modelling = ProgressBar::hidden();
    let rec = reconstruct(&model, dataset, &opts, &|p| match p {
        Progress::Loading { done, total } => {
            loading.set_length(total as u64);
            loading.set_position(done as u64);
        }
        Progress::Model { done, total } => {
            if modelling.is_hidden() && done == 0 {
                loading.finish_and_clear();
            }
            modelling.set_length(total as u64);
            modelling.set_position(done as u64);
        }
    });
    loading.finish_and_clear();
    let mut rec = rec?;
    eprintln!(
        "reconstructed {} Gaussians from {} input views ({} virtual) at {}x{}: prepare {:.2} s, model {:.2} s",
        rec.scene.len(),
        rec.prepared.inputs.len(),
        rec.prepared.virtual_of.len(),
        resolution.0,
        resolution.1,
        rec.timings.prepare_s,
        rec.timings.model_s
    );
    if args.refine > 0 {
        let refine = crate::refine_commands::RefineSettings { steps: args.refine, prune_every: 100, lr_scale: 1.0, seed: args.seed };
        let result = crate::refine_commands::run_refine(&rec.scene, &rec.prepared.inputs, &refine)?;
        rec.scene = result.scene;
    }
    Ok(rec)
}

/// `ttt-studio reconstruct`.
pub fn reconstruct_command(args: &ModelArgs, out: &Path) -> Result<()> {
    ttt_recon::scene_file::SceneFormat::from_path(out)?;
    let dataset = open(&args.input)?;
    let rec = run_reconstruction(args, args.checkpoint.as_deref(), &dataset)?;
    write_scene(out, &rec.scene)?;
    eprintln!("wrote {} ({} Gaussians, SH degree {})", out.display(), rec.scene.len(), rec.scene.sh_degree);
    Ok(())
}

/// One held-out view's score.
pub(crate) struct ViewScore {
    pub view: PreparedView,
    pub psnr: f64,
    pub ssim: f64,
    pub render_s: f64,
}

/// Renders every view on white with the CPU rasterizer and scores it.
pub(crate) fn score(scene: &GaussianSet, views: &[PreparedView], renders: Option<&Path>) -> Result<Vec<ViewScore>> {
    let settings = RenderSettings { background: WHITE, sh_degree_cap: 3 };
    let pb = bar(views.len() as u64, "rendering");
    let mut out = Vec::with_capacity(views.len());
    for v in views {
        let start = Instant::now();
        let image = ttt_render::cpu::render(scene, &v.camera, &settings);
        let render_s = start.elapsed().as_secs_f64();
        let rendered: Vec<f32> = image.rgb.iter().flat_map(|c| c.map(|x| x.clamp(0.0, 1.0))).collect();
        let truth = v.rgb.as_raw();
        let (w, h) = v.rgb.dimensions();
        if let Some(dir) = renders {
            std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create the folder", dir.display()))?;
            let stem = v.image_path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| format!("frame{}", v.frame));
            ttt_render::save_png(&image, &dir.join(format!("{stem}_render.png")))?;
            let gt = image::RgbImage::from_fn(w, h, |x, y| {
                let p = v.rgb.get_pixel(x, y);
                image::Rgb(p.0.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8))
            });
            gt.save(dir.join(format!("{stem}_truth.png")))?;
        }
        out.push(ViewScore { psnr: psnr(&rendered, truth), ssim: ssim(&rendered, truth, w as usize, h as usize), render_s, view: v.clone() });
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(out)
}

pub(crate) fn name_of(v: &PreparedView) -> String {
    v.image_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// `ttt-studio eval`.
pub fn eval_command(args: &ModelArgs, scene_path: Option<&Path>, json_out: &Path, renders: Option<&Path>) -> Result<()> {
    let total = Instant::now();
    if args.no_holdout {
        bail!("eval scores the held-out views; --no-holdout leaves none");
    }
    let dataset = open(&args.input)?;
    let (scene, prepared, timings, resolution) = match (scene_path, args.checkpoint.as_deref()) {
        (Some(path), _) => {
            let scene = read_scene(path)?;
            // Default: the first frame's own size (others are covered and cropped to it).
            let resolution = match args.resolution {
                Some((h, w)) => (w, h),
                None => (dataset.frames[0].camera.width, dataset.frames[0].camera.height),
            };
            let start = Instant::now();
            let pb = bar(0, "loading");
            let prepared = prepare(&dataset, &prepare_options(args, resolution), &|done, total| {
                pb.set_length(total as u64);
                pb.set_position(done as u64);
            })?;
            pb.finish_and_clear();
            let prepare_s = start.elapsed().as_secs_f64();
            let scene = if args.refine > 0 {
                let refine = crate::refine_commands::RefineSettings { steps: args.refine, prune_every: 100, lr_scale: 1.0, seed: args.seed };
                crate::refine_commands::run_refine(&scene, &prepared.inputs, &refine)?.scene
            } else {
                scene
            };
            (scene, prepared, ttt_recon::pipeline::Timings { prepare_s, model_s: 0.0 }, resolution)
        }
        (None, checkpoint) => {
            let rec = run_reconstruction(args, checkpoint, &dataset)?;
            let resolution = (rec.prepared.inputs[0].camera.width, rec.prepared.inputs[0].camera.height);
            (rec.scene, rec.prepared, rec.timings, resolution)
        }
    };
    if prepared.tests.is_empty() {
        bail!("{}: no held-out views to score", dataset.source.display());
    }
    let scores = score(&scene, &prepared.tests, renders)?;
    let n = scores.len() as f64;
    let mean_psnr = scores.iter().map(|s| s.psnr).sum::<f64>() / n;
    let mean_ssim = scores.iter().map(|s| s.ssim).sum::<f64>() / n;
    let render_s: f64 = scores.iter().map(|s| s.render_s).sum();
    let report = serde_json::json!({
        "dataset": dataset.source.display().to_string(),
        "format": dataset.format.to_string(),
        "checkpoint": scene_path.is_none().then(|| args.checkpoint.as_ref().map_or_else(|| "bundled:tttlrm-small".to_string(), |p| p.display().to_string())),
        "scene": scene_path.map(|p| p.display().to_string()),
        "resolution": {"width": resolution.0, "height": resolution.1},
        "background": WHITE,
        "gaussians": scene.len(),
        "input_views": prepared.inputs.iter().map(name_of).collect::<Vec<_>>(),
        "views": scores.iter().map(|s| serde_json::json!({
            "image": name_of(&s.view), "frame": s.view.frame, "psnr": s.psnr, "ssim": s.ssim, "render_s": s.render_s,
        })).collect::<Vec<_>>(),
        "mean": {"psnr": mean_psnr, "ssim": mean_ssim},
        "lpips": serde_json::Value::Null,
        "timings": {"prepare_s": timings.prepare_s, "model_s": timings.model_s, "render_s": render_s, "total_s": total.elapsed().as_secs_f64()},
    });
    let text = serde_json::to_string_pretty(&report)?;
    ttt_recon::atomic_write::write_atomic(json_out, |w| std::io::Write::write_all(w, text.as_bytes()))
        .with_context(|| format!("{}: could not write the metrics", json_out.display()))?;
    for s in &scores {
        eprintln!("  {:<24} PSNR {:6.2} dB  SSIM {:.4}", name_of(&s.view), s.psnr, s.ssim);
    }
    eprintln!("mean over {} held-out views: PSNR {mean_psnr:.2} dB, SSIM {mean_ssim:.4}; wrote {}", scores.len(), json_out.display());
    Ok(())
}

/// `ttt-studio cameras`: any dataset's cameras as opencv_cameras.json.
pub fn cameras_command(input: &Path, out: &Path) -> Result<()> {
    let dataset = open(input)?;
    let out_dir = out.parent().map(|p| if p.as_os_str().is_empty() { Path::new(".") } else { p }).unwrap_or(Path::new("."));
    let out_dir = std::fs::canonicalize(out_dir).with_context(|| format!("{}: the output folder does not exist", out_dir.display()))?;
    let frames: Vec<(String, ttt_recon::Camera)> = dataset
        .frames
        .iter()
        .map(|f| {
            // Relative to the written file where the image lies below it; absolute otherwise.
            let abs = std::fs::canonicalize(&f.image_path).unwrap_or_else(|_| f.image_path.clone());
            let rel = abs.strip_prefix(&out_dir).map(Path::to_path_buf).unwrap_or(abs);
            (rel.to_string_lossy().into_owned(), f.camera)
        })
        .collect();
    write_cameras_json(out, &frames).with_context(|| format!("{}: could not write the cameras", out.display()))?;
    eprintln!("wrote {} ({} frames from {})", out.display(), frames.len(), dataset.format);
    Ok(())
}
