//! What several subcommands share: the progress bar, opening a dataset,
//! scoring held-out views (with PNGs), and refining with a progress bar.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use ttt_datasets::prepare::PreparedView;
use ttt_datasets::{open_dataset, Dataset};
use ttt_scene::GaussianSet;
use ttt_train::held_out::{camera_extent, refine_on_white, refine_targets, score_view, ViewScore};
use ttt_train::{RefineOptions, RefineProgress, RefineResult};

/// A progress bar (drawn only on a terminal).
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb.enable_steady_tick(Duration::from_millis(200));
    pb
}

/// Opens the dataset and tells the user what was found (and every warning).
pub fn open(input: &Path) -> Result<Dataset> {
    let dataset = open_dataset(input)?;
    eprintln!(
        "{}: {} frames ({}), {} sparse points",
        dataset.source.display(),
        dataset.frames.len(),
        dataset.format,
        dataset.points.len()
    );
    for w in dataset.warnings() {
        eprintln!("warning: {w}");
    }
    Ok(dataset)
}

/// The dataset of `args.input`; for a folder without cameras and a geometry checkpoint, the cameras
/// are estimated first (StreamVGGT, streaming with IncVGGT's top-k cache) into `cameras_dir`.
pub fn open_or_estimate(args: &super::args::ModelArgs, cameras_dir: &Path) -> Result<Dataset> {
    if ttt_datasets::detect_format(&args.input).is_ok() {
        return open(&args.input);
    }
    let (Some(weights), Some(config)) = (&args.geometry_checkpoint, &args.geometry_config) else {
        // The dataset error names what was looked for; say how to go on without cameras.
        let e = open(&args.input).err().map(|e| format!("{e:#}")).unwrap_or_default();
        bail!("{e}\n(for images without cameras give --geometry-checkpoint W --geometry-config C to estimate them)");
    };
    let model = ttt_geometry::StreamVggt::load(weights, config, &candle_core::Device::Cpu)?;
    let pb = bar(0, "poses");
    let summary = ttt_pipeline::poses::estimate_poses(
        &model,
        &args.input,
        cameras_dir,
        Some(ttt_geometry::CacheBudget::incvggt(5)),
        &mut |done, total| {
            pb.set_length(total as u64);
            pb.set_position(done as u64);
        },
    )
    .with_context(|| format!("estimating the cameras of {}", args.input.display()))?;
    pb.finish_and_clear();
    eprintln!(
        "estimated {} cameras into {} ({:.1} s)",
        summary.frames,
        summary.cameras_file.display(),
        summary.seconds
    );
    open(cameras_dir)
}

/// `OUT_STEM.cameras` beside `out`: where estimated cameras go.
pub fn cameras_dir_for(out: &Path) -> std::path::PathBuf {
    let stem = out.file_stem().map_or_else(|| "scene".into(), |s| s.to_string_lossy().into_owned());
    out.with_file_name(format!("{stem}.cameras"))
}

/// The file name of a view's image, for reports.
pub fn name_of(v: &PreparedView) -> String {
    v.image_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// One scored view with the view it scores.
pub struct Scored {
    pub view: PreparedView,
    pub score: ViewScore,
}

/// Scores `scene` on every view (original world frame, white background) with
/// a progress bar; writes each render and its ground truth as PNGs to `renders`.
pub fn score(scene: &GaussianSet, views: &[PreparedView], renders: Option<&Path>) -> Result<Vec<Scored>> {
    score_with(views, renders, |v| score_view(scene, &v.camera, v))
}

/// [`score`] with each view's render and score made by `render`.
pub fn score_with(
    views: &[PreparedView],
    renders: Option<&Path>,
    render: impl Fn(&PreparedView) -> ViewScore,
) -> Result<Vec<Scored>> {
    let pb = bar(views.len() as u64, "rendering");
    let mut out = Vec::with_capacity(views.len());
    for v in views {
        let score = render(v);
        if let Some(dir) = renders {
            std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create the folder", dir.display()))?;
            let stem = v
                .image_path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| format!("frame{}", v.frame));
            ttt_raster::save_png(&score.render, &dir.join(format!("{stem}_render.png")))?;
            let truth = dir.join(format!("{stem}_truth.png"));
            ttt_datasets::image_file::save_png(&ttt_datasets::image_file::to_rgb8(&v.rgb), &truth)
                .with_context(|| format!("{}: cannot write", truth.display()))?;
        }
        out.push(Scored { view: v.clone(), score });
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(out)
}

impl AsRef<ViewScore> for Scored {
    fn as_ref(&self) -> &ViewScore {
        &self.score
    }
}

/// The mean of one score over the scored views (0 without views, as the reports always wrote).
pub fn mean(scores: &[Scored], f: impl Fn(&ViewScore) -> f64) -> f64 {
    ttt_train::held_out::mean(scores, f).unwrap_or(0.0)
}

/// What `refine` needs from the command line.
pub struct RefineSettings {
    pub steps: usize,
    pub prune_every: usize,
    pub lr_scale: f64,
    pub seed: u64,
    /// 3DGS density control (and a growing SH degree); `None` keeps the count.
    pub densify: Option<ttt_train::densify::DensifyOptions>,
    /// Weight of the opacity regulariser (`RefineOptions::opacity_reg`; 0: off).
    pub opacity_reg: f64,
    /// Learning rate of the per-view exposures (`RefineOptions::exposure_lr`; 0: off).
    pub exposure_lr: f64,
}

/// Refines `init` against `views` (original world frame) on white with a progress bar.
pub fn refine(init: &GaussianSet, views: &[PreparedView], s: &RefineSettings) -> Result<RefineResult> {
    refine_watched(init, views, s, 0, &mut |_| {})
}

/// `refine`, handing `watch` a copy of the scene every `snapshot_every` steps (0: never) with its step and seconds.
pub fn refine_watched(
    init: &GaussianSet,
    views: &[PreparedView],
    s: &RefineSettings,
    snapshot_every: usize,
    watch: &mut dyn FnMut(&RefineProgress),
) -> Result<RefineResult> {
    if !(s.lr_scale > 0.0 && s.lr_scale.is_finite()) {
        bail!("--lr-scale must be a positive number");
    }
    let targets = refine_targets(views, None)?;
    let extent = camera_extent(&targets);
    let mut opts = match s.densify {
        Some(d) => RefineOptions { densify: Some(d), ..RefineOptions::densifying(s.steps, extent) },
        None => RefineOptions::new(s.steps, extent),
    };
    opts.snapshot_every = snapshot_every;
    let lr = &mut opts.lr;
    for v in [&mut lr.means, &mut lr.log_scales, &mut lr.rotations, &mut lr.opacity, &mut lr.sh_dc, &mut lr.sh_rest] {
        *v *= s.lr_scale;
    }
    if s.densify.is_none() {
        opts.prune_every = s.prune_every;
    }
    opts.seed = s.seed;
    opts.opacity_reg = s.opacity_reg;
    opts.exposure_lr = s.exposure_lr;
    let pb = bar(s.steps as u64, "refining");
    let result = refine_on_white(
        init,
        &targets,
        &opts,
        &mut |p| {
            pb.set_position(p.step as u64);
            pb.set_message(format!("loss {:.4}, {} Gaussians", p.loss, p.gaussians));
            watch(&p);
        },
        &AtomicBool::new(false),
    )?;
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

/// Writes `value` as pretty JSON to `path`, atomically.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    ttt_scene::atomic_write::write_atomic(path, |w| std::io::Write::write_all(w, text.as_bytes()))
        .with_context(|| format!("{}: could not write", path.display()))
}
