//! `ttt-studio refine` and the `--refine N` step of `reconstruct` / `eval`:
//! test-time optimisation of Gaussians against a dataset's input views.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ttt_recon::prepare::{prepare, Normalization, PrepareOptions, PreparedView};
use ttt_recon::scene_file::{read_scene, write_scene};
use ttt_recon::train::init::gaussians_from_points;
use ttt_recon::train::{refine, RefineOptions, RefineResult, RefineView};
use ttt_recon::GaussianSet;
use ttt_render::diff::CpuDiffRenderer;
use ttt_render::RenderSettings;

use crate::cli::RefineArgs;
use crate::pipeline_commands::{bar, name_of, open, score};

/// What `run_refine` needs from the command line.
pub struct RefineSettings {
    pub steps: usize,
    pub prune_every: usize,
    pub lr_scale: f64,
    pub seed: u64,
}

/// The prepared views as refinement targets (original world frame).
pub fn refine_views(views: &[PreparedView]) -> Result<Vec<RefineView>> {
    views
        .iter()
        .map(|v| {
            let (w, h) = v.rgb.dimensions();
            let image = candle_core::Tensor::from_vec(v.rgb.as_raw().clone(), (h as usize, w as usize, 3), &candle_core::Device::Cpu)?;
            Ok(RefineView { camera: v.camera, image })
        })
        .collect()
}

/// Radius of the camera centres around their mean (3DGS scales the centre learning rate by it).
fn camera_extent(views: &[PreparedView]) -> f64 {
    let centers: Vec<glam::Vec3> = views.iter().map(|v| v.camera.center()).collect();
    let mean = centers.iter().copied().sum::<glam::Vec3>() / centers.len().max(1) as f32;
    1.1 * centers.iter().map(|c| (*c - mean).length()).fold(0.0f32, f32::max) as f64
}

/// Refines `init` against `views` on white with a progress bar.
pub fn run_refine(init: &GaussianSet, views: &[PreparedView], s: &RefineSettings) -> Result<RefineResult> {
    if !(s.lr_scale > 0.0 && s.lr_scale.is_finite()) {
        bail!("--lr-scale must be a positive number");
    }
    let targets = refine_views(views)?;
    let mut opts = RefineOptions::new(s.steps, camera_extent(views));
    let lr = &mut opts.lr;
    for v in [&mut lr.means, &mut lr.log_scales, &mut lr.rotations, &mut lr.opacity, &mut lr.sh_dc, &mut lr.sh_rest] {
        *v *= s.lr_scale;
    }
    opts.prune_every = s.prune_every;
    opts.seed = s.seed;
    let renderer = CpuDiffRenderer { settings: RenderSettings { background: [1.0; 3], sh_degree_cap: 3 } };
    let pb = bar(s.steps as u64, "refining");
    let cancel = AtomicBool::new(false);
    let result = refine(init, &targets, &renderer, &opts, &mut |p| {
        pb.set_position(p.step as u64);
        pb.set_message(format!("loss {:.4}", p.loss));
    }, &cancel)?;
    pb.finish_and_clear();
    let (first, last) = (result.losses.first().copied().unwrap_or(0.0), result.losses.last().copied().unwrap_or(0.0));
    eprintln!(
        "refined {} steps in {:.1} s ({:.1} steps/s): loss {first:.4} -> {last:.4}, {} -> {} Gaussians",
        result.steps_done,
        result.seconds,
        result.steps_done as f64 / result.seconds.max(1e-9),
        init.len(),
        result.scene.len()
    );
    Ok(result)
}

/// The default image size: the first frame scaled to 384 pixels on its long side.
fn default_resolution(w: u32, h: u32) -> (u32, u32) {
    let s = 384.0 / w.max(h) as f64;
    if s >= 1.0 {
        (w, h)
    } else {
        (((w as f64 * s).round() as u32).max(1), ((h as f64 * s).round() as u32).max(1))
    }
}

/// Options of `ttt-studio refine`.
pub struct RefineCommand<'a> {
    pub input: &'a Path,
    pub scene: Option<&'a Path>,
    pub from_points: bool,
    pub sh_degree: u32,
    pub refine: &'a RefineArgs,
    pub resolution: Option<(u32, u32)>,
    pub json: Option<&'a Path>,
    pub out: &'a Path,
}

/// `ttt-studio refine`: start scene -> refined scene, scored on the held-out views before and after.
pub fn refine_command(c: &RefineCommand<'_>) -> Result<()> {
    ttt_recon::scene_file::SceneFormat::from_path(c.out)?;
    let total = Instant::now();
    let dataset = open(c.input)?;
    let init = match (c.scene, c.from_points) {
        (Some(p), _) => read_scene(p)?,
        (None, true) => {
            if dataset.points.is_empty() {
                bail!("{}: the dataset has no sparse points (only COLMAP models carry points3D); start from --scene", dataset.source.display());
            }
            if c.sh_degree > 3 {
                bail!("--sh-degree must be 0..=3");
            }
            gaussians_from_points(&dataset.points, c.sh_degree)
        }
        (None, false) => bail!("refine needs --scene or --from-points"),
    };
    let first = &dataset.frames[0].camera;
    let resolution = match c.resolution {
        Some((h, w)) => (w, h),
        None => default_resolution(first.width, first.height),
    };
    let pb = bar(0, "loading");
    let opts = PrepareOptions { resolution, views: None, virtual_views: None, normalization: Normalization::MeanCamera, holdout: true, seed: 0 };
    let prepared = prepare(&dataset, &opts, &|done, n| {
        pb.set_length(n as u64);
        pb.set_position(done as u64);
    })?;
    pb.finish_and_clear();
    let mean = |s: &[crate::pipeline_commands::ViewScore], f: fn(&crate::pipeline_commands::ViewScore) -> f64| s.iter().map(f).sum::<f64>() / s.len().max(1) as f64;
    let before = score(&init, &prepared.tests, None)?;
    let settings = RefineSettings { steps: c.refine.steps, prune_every: c.refine.prune_every, lr_scale: c.refine.lr_scale, seed: 0 };
    let result = run_refine(&init, &prepared.inputs, &settings)?;
    let after = score(&result.scene, &prepared.tests, None)?;
    write_scene(c.out, &result.scene)?;
    let (p0, p1) = (mean(&before, |s| s.psnr), mean(&after, |s| s.psnr));
    let (s0, s1) = (mean(&before, |s| s.ssim), mean(&after, |s| s.ssim));
    eprintln!("held-out views ({}): PSNR {p0:.2} -> {p1:.2} dB, SSIM {s0:.4} -> {s1:.4}", after.len());
    eprintln!("wrote {} ({} Gaussians)", c.out.display(), result.scene.len());
    if let Some(json) = c.json {
        let report = serde_json::json!({
            "dataset": dataset.source.display().to_string(),
            "start": c.scene.map(|p| p.display().to_string()).unwrap_or_else(|| "sparse points".into()),
            "resolution": {"width": resolution.0, "height": resolution.1},
            "steps": result.steps_done,
            "input_views": prepared.inputs.len(),
            "gaussians": {"before": init.len(), "after": result.scene.len()},
            "views": before.iter().zip(&after).map(|(b, a)| serde_json::json!({
                "image": name_of(&a.view), "psnr_before": b.psnr, "psnr_after": a.psnr, "ssim_before": b.ssim, "ssim_after": a.ssim,
            })).collect::<Vec<_>>(),
            "mean": {"psnr_before": p0, "psnr_after": p1, "ssim_before": s0, "ssim_after": s1},
            "losses": result.losses,
            "timings": {"refine_s": result.seconds, "steps_per_s": result.steps_done as f64 / result.seconds.max(1e-9), "total_s": total.elapsed().as_secs_f64()},
        });
        let text = serde_json::to_string_pretty(&report)?;
        ttt_recon::atomic_write::write_atomic(json, |w| std::io::Write::write_all(w, text.as_bytes())).with_context(|| format!("{}: could not write", json.display()))?;
    }
    Ok(())
}
