//! The workbench's Refine on the stream worker: the views streamed so far,
//! re-read at the dataset's own resolution (capped), optimised with 3DGS's
//! density control and a growing SH degree from the streamed Gaussians or
//! from the dataset's sparse points (and their fill); a copy of the scene and its held-out
//! scores every few steps, so the viewport and the plot follow the run. The Gaussian
//! refine scores the held-out views at the refine resolution, as `ttt-studio refine` does
//! (so its numbers are the CLI's), from step 0.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Result};
use ttt_datasets::prepare::{prepare, PrepareOptions, PreparedScene, PreparedView};
use ttt_datasets::Dataset;
use ttt_scene::triplane::PlacedField;
use ttt_scene::{Camera, GaussianSet, Resolution};
use ttt_train::field_refine::{refine_field, FieldRefineOptions, FieldTarget};
use ttt_train::fill::{filled_start, FillOptions, POINTS_SH_DEGREE};
use ttt_train::held_out::{
    camera_extent, mean, refine_on_white, refine_targets, render_and_score, score_field_view, ViewScore,
};
use ttt_train::{RefineOptions, RefineResult};

/// Steps between the snapshots a refine sends to the window.
pub const SNAPSHOT_EVERY: usize = 25;

/// The SH degree the workbench refines the streamed Gaussians with (grown from 0 during the run).
pub const REFINE_SH_DEGREE: u32 = 3;

/// What a refine starts from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RefineStart {
    /// The Gaussians on screen.
    #[default]
    Streamed,
    /// The dataset's sparse points (COLMAP), as 3DGS starts.
    SparsePoints,
}

/// One Refine press.
#[derive(Clone, Debug)]
pub struct RefineRequest {
    pub steps: usize,
    /// Longest image side to optimise at (the dataset's own size when smaller).
    pub max_size: u32,
    pub start: RefineStart,
    /// Refine the triplane field (planes and MLP) instead of the Gaussians.
    pub triplane: bool,
    /// Set to stop after the current step; the steps done are kept.
    pub cancel: Arc<AtomicBool>,
}

/// A snapshot during a refine: the scene (original world frame) and its held-out scores.
#[derive(Clone, Debug)]
pub struct RefineSnapshot {
    pub step: usize,
    pub total: usize,
    /// Seconds of optimisation so far (scoring left out).
    pub seconds: f64,
    pub gaussians: usize,
    pub scene: Option<GaussianSet>,
    pub psnr: Option<f64>,
    pub ssim: Option<f64>,
    /// The image size the held-out scores are taken at.
    pub scored_at: Resolution,
}

/// The image size of a refine: the first frame's, scaled down to `max_size` on its long side.
pub fn refine_resolution(first: &Camera, max_size: u32) -> Resolution {
    let (w, h) = (first.width.max(1), first.height.max(1));
    let s = (max_size.max(8) as f64 / w.max(h) as f64).min(1.0);
    Resolution::new(((w as f64 * s).round() as u32).max(1), ((h as f64 * s).round() as u32).max(1))
}

/// Input and held-out views prepared at a refine resolution, kept between presses.
pub(crate) struct RefineViews {
    resolution: Resolution,
    inputs: Vec<PreparedView>,
    tests: Vec<PreparedView>,
}

/// The views at the refine resolution of `max_size`, prepared once and kept in `cache`.
fn refine_views<'c>(
    dataset: &Dataset,
    base: &PrepareOptions,
    cache: &'c mut Option<RefineViews>,
    max_size: u32,
) -> Result<&'c RefineViews> {
    let first = dataset.frames.first().map(|f| f.camera).ok_or_else(|| anyhow::anyhow!("the dataset has no frames"))?;
    let resolution = refine_resolution(&first, max_size);
    if cache.as_ref().is_none_or(|c| c.resolution != resolution) {
        // The same selection as the stream's (same options but the size), so input i is the
        // same frame and the same frames are held out.
        let opts = PrepareOptions { resolution, ..base.clone() };
        let hi = prepare(dataset, &opts, &|_, _| {})?;
        *cache = Some(RefineViews { resolution, inputs: hi.inputs, tests: hi.tests });
    }
    Ok(cache.as_ref().expect("filled above"))
}

/// A Gaussian refine's result, with its held-out scores at the refine resolution.
pub(crate) struct WorkbenchRefine {
    /// The refine's result, its scene in the normalised frame.
    pub result: RefineResult,
    pub psnr: Option<f64>,
    pub ssim: Option<f64>,
    pub scored_at: Resolution,
}

/// A step of a triplane refine: its progress, and every `SNAPSHOT_EVERY` steps (and at the
/// end) the field with its held-out renders and scores.
pub(crate) struct FieldRefineStep {
    pub progress: RefineSnapshot,
    pub field: Option<(PlacedField, Vec<ttt_raster::Image>)>,
}

/// Refines the triplane `field` (original frame) against the views streamed so far at the
/// refine resolution; returns the refined field and the steps done.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_field_refine(
    dataset: &Dataset,
    base: &PrepareOptions,
    prepared: &PreparedScene,
    cache: &mut Option<RefineViews>,
    field: &PlacedField,
    views_done: usize,
    req: &RefineRequest,
    on_step: &mut dyn FnMut(FieldRefineStep),
) -> Result<(PlacedField, usize)> {
    if views_done == 0 {
        bail!("nothing to refine yet: push a chunk first");
    }
    let inputs = &refine_views(dataset, base, cache, req.max_size)?.inputs;
    let views = &inputs[..views_done.min(inputs.len())];
    let rgb: Vec<Vec<f32>> = views.iter().map(|v| v.rgb.as_raw().clone()).collect();
    let targets: Vec<FieldTarget> =
        views.iter().zip(&rgb).map(|(v, rgb)| FieldTarget { camera: field.camera_in_field(&v.camera), rgb }).collect();
    let opts = FieldRefineOptions { snapshot_every: SNAPSHOT_EVERY, ..FieldRefineOptions::new(req.steps) };
    let mut scoring = 0.0f64;
    let scored_at =
        prepared.tests.first().map_or(Resolution::new(0, 0), |v| Resolution::new(v.rgb.width(), v.rgb.height()));
    let (refined, steps) = refine_field(
        &field.field,
        &targets,
        &opts,
        &mut |p| {
            let t = std::time::Instant::now();
            let scored = p.field.map(|f| {
                let placed = PlacedField { field: f, ..field.clone() };
                let scores: Vec<ViewScore> =
                    prepared.tests.iter().map(|v| score_field_view(&placed, &v.camera, v)).collect();
                (placed, scores)
            });
            scoring += t.elapsed().as_secs_f64();
            let progress = RefineSnapshot {
                step: p.step,
                total: p.total,
                seconds: p.seconds - scoring,
                gaussians: 0,
                scene: None,
                psnr: scored.as_ref().and_then(|(_, s)| mean(s, |v| v.psnr)),
                ssim: scored.as_ref().and_then(|(_, s)| mean(s, |v| v.ssim)),
                scored_at,
            };
            let field = scored.map(|(f, s)| (f, s.into_iter().map(|v| v.render).collect()));
            on_step(FieldRefineStep { progress, field });
        },
        &req.cancel,
    )?;
    Ok((PlacedField { field: refined, ..field.clone() }, steps))
}

/// Runs one refine; `snapshot` gets the start's scores (step 0), then the progress every
/// step (with a scene and scores every `SNAPSHOT_EVERY` steps). Returns the result in the
/// normalised frame, scored on the held-out views at the refine resolution.
pub(crate) fn run_refine(
    dataset: &Dataset,
    base: &PrepareOptions,
    prepared: &PreparedScene,
    cache: &mut Option<RefineViews>,
    current: Option<&GaussianSet>,
    views_done: usize,
    req: &RefineRequest,
    snapshot: &mut dyn FnMut(RefineSnapshot),
) -> Result<WorkbenchRefine> {
    let views = refine_views(dataset, base, cache, req.max_size)?;
    let (inputs, scored_at) = (&views.inputs, views.resolution);
    let n = if views_done == 0 { inputs.len() } else { views_done.min(inputs.len()) };
    let init = match req.start {
        RefineStart::Streamed => match current {
            Some(set) => prepared.transform.gaussians_to_original(set).with_sh_degree(REFINE_SH_DEGREE),
            None => bail!("nothing to refine yet: push a chunk first, or start from the sparse points"),
        },
        RefineStart::SparsePoints => {
            if dataset.points.is_empty() {
                bail!(
                    "this dataset has no sparse points (only COLMAP models carry them): refine the streamed Gaussians"
                );
            }
            // With fill points where the views agree: the floor and walls the sparse points miss.
            let fill = FillOptions::for_images(&inputs[..n]);
            filled_start(&inputs[..n], &dataset.points, POINTS_SH_DEGREE, &fill).0
        }
    };
    // The original frame, as `ttt-studio refine`: the learning rates follow the cameras' own extent.
    let targets = refine_targets(&inputs[..n], None)?;
    let opts = RefineOptions {
        snapshot_every: SNAPSHOT_EVERY,
        ..RefineOptions::densifying(req.steps, camera_extent(&targets))
    };
    // Scored in the original frame too (the snapshots go to the window as they are), at the
    // refine resolution.
    let tests: Vec<(Camera, &PreparedView)> = views.tests.iter().map(|v| (v.camera, v)).collect();
    let start = render_and_score(&init, &tests);
    snapshot(RefineSnapshot {
        step: 0,
        total: req.steps,
        seconds: 0.0,
        gaussians: init.len(),
        scene: None,
        psnr: start.psnr,
        ssim: start.ssim,
        scored_at,
    });
    // The last snapshot's step and scores: a refine that ran to its end was scored there.
    let (mut scoring, mut last_seconds) = (0.0f64, 0.0);
    let mut last_scored: Option<(usize, Option<f64>, Option<f64>)> = None;
    let result = refine_on_white(
        &init,
        &targets,
        &opts,
        &mut |p| {
            let t = std::time::Instant::now();
            let scene = p.scene;
            let scores = scene.as_ref().map(|s| render_and_score(s, &tests));
            scoring += t.elapsed().as_secs_f64();
            if let Some(s) = &scores {
                last_scored = Some((p.step, s.psnr, s.ssim));
            }
            last_seconds = p.seconds - scoring;
            snapshot(RefineSnapshot {
                step: p.step,
                total: p.total,
                seconds: p.seconds - scoring,
                gaussians: p.gaussians,
                psnr: scores.as_ref().and_then(|s| s.psnr),
                ssim: scores.as_ref().and_then(|s| s.ssim),
                scene,
                scored_at,
            })
        },
        &req.cancel,
    )?;
    let (psnr, ssim) = match last_scored {
        Some((step, psnr, ssim)) if step == result.steps_done => (psnr, ssim),
        _ => {
            // Cancelled between snapshots: score the end, so the curve still ends where the refine did.
            let end = render_and_score(&result.scene, &tests);
            snapshot(RefineSnapshot {
                step: result.steps_done,
                total: req.steps,
                seconds: last_seconds,
                gaussians: result.scene.len(),
                scene: None,
                psnr: end.psnr,
                ssim: end.ssim,
                scored_at,
            });
            (end.psnr, end.ssim)
        }
    };
    Ok(WorkbenchRefine {
        result: RefineResult { scene: prepared.transform.gaussians_to_normalized(&result.scene), ..result },
        psnr,
        ssim,
        scored_at,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refine_resolution_caps_the_long_side_only() {
        let k = ttt_scene::camera::Intrinsics { fx: 100.0, fy: 100.0, cx: 50.0, cy: 50.0 };
        let cam = |w, h| Camera::new(w, h, k, Default::default());
        assert_eq!(refine_resolution(&cam(1000, 658), 512), Resolution::new(512, 337));
        assert_eq!(refine_resolution(&cam(300, 200), 512), Resolution::new(300, 200));
        assert_eq!(refine_resolution(&cam(400, 800), 200), Resolution::new(100, 200));
    }
}
