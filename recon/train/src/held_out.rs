//! Held-out views: render the reconstruction from their cameras and score it
//! against the ground truth (white background, as the model was trained); and
//! refinement on a scene's input views. The CLI, the model card and the
//! workbench all score and refine through these.

use std::sync::atomic::AtomicBool;
use std::time::Instant;

use candle_core::Device;
use ttt_datasets::prepare::{PreparedView, SceneTransform};
use ttt_raster::diff::CpuDiffRenderer;
use ttt_raster::{Image, RenderSettings};
use ttt_scene::metrics::{psnr, ssim};
use ttt_scene::{Camera, GaussianSet};

use crate::refine::{refine, RefineOptions, RefineProgress, RefineResult, RefineView};

/// One held-out view's render and scores.
pub struct ViewScore {
    pub render: Image,
    pub psnr: f64,
    pub ssim: f64,
    /// Seconds the render took.
    pub render_s: f64,
}

/// Renders `set` from `camera` on white and scores it against `truth`'s image.
pub fn score_view(set: &GaussianSet, camera: &Camera, truth: &PreparedView) -> ViewScore {
    let start = Instant::now();
    let render = ttt_raster::cpu::render(set, camera, &RenderSettings::WHITE);
    let render_s = start.elapsed().as_secs_f64();
    let rgb: Vec<f32> = render.rgb.iter().flatten().map(|c| c.clamp(0.0, 1.0)).collect();
    let (w, h) = truth.rgb.dimensions();
    ViewScore {
        psnr: psnr(&rgb, truth.rgb.as_raw()),
        ssim: ssim(&rgb, truth.rgb.as_raw(), w as usize, h as usize),
        render_s,
        render,
    }
}

/// Volume-renders `field` (64 fixed samples on white) from `camera` (original world) and
/// scores it against `truth`'s image.
pub fn score_field_view(field: &ttt_scene::triplane::PlacedField, camera: &Camera, truth: &PreparedView) -> ViewScore {
    let start = Instant::now();
    let cam = field.camera_in_field(camera);
    let rgb = ttt_volume::render(&field.field, &cam, &ttt_volume::VolumeSettings::WHITE);
    let render_s = start.elapsed().as_secs_f64();
    let flat: Vec<f32> = rgb.iter().flatten().map(|c| c.clamp(0.0, 1.0)).collect();
    let (w, h) = truth.rgb.dimensions();
    let n = rgb.len();
    ViewScore {
        psnr: psnr(&flat, truth.rgb.as_raw()),
        ssim: ssim(&flat, truth.rgb.as_raw(), w as usize, h as usize),
        render_s,
        render: Image { width: camera.width, height: camera.height, rgb, alpha: vec![1.0; n], depth: Vec::new() },
    }
}

/// Renders of the held-out views with their mean PSNR (dB) and SSIM; `None` scores without targets.
pub struct HeldOutScores {
    pub renders: Vec<Image>,
    pub psnr: Option<f64>,
    pub ssim: Option<f64>,
}

/// Renders `set` from each target camera (in the set's frame) and scores it against the target's image.
pub fn render_and_score(set: &GaussianSet, targets: &[(Camera, &PreparedView)]) -> HeldOutScores {
    let scores: Vec<ViewScore> = targets.iter().map(|(cam, view)| score_view(set, cam, view)).collect();
    let psnr = mean(&scores, |s| s.psnr);
    let ssim = mean(&scores, |s| s.ssim);
    HeldOutScores { renders: scores.into_iter().map(|s| s.render).collect(), psnr, ssim }
}

/// The mean of one score over the views (anything that holds a `ViewScore`), `None` without views.
pub fn mean<T: AsRef<ViewScore>>(scores: &[T], f: impl Fn(&ViewScore) -> f64) -> Option<f64> {
    (!scores.is_empty()).then(|| scores.iter().map(|s| f(s.as_ref())).sum::<f64>() / scores.len() as f64)
}

impl AsRef<ViewScore> for ViewScore {
    fn as_ref(&self) -> &ViewScore {
        self
    }
}

/// The views as refinement targets, their cameras mapped into `frame`'s normalised frame when given.
pub fn refine_targets(views: &[PreparedView], frame: Option<&SceneTransform>) -> candle_core::Result<Vec<RefineView>> {
    views
        .iter()
        .map(|v| {
            let camera = frame.map_or(v.camera, |t| t.camera_to_normalized(&v.camera));
            Ok(RefineView { camera, image: ttt_pipeline::hwc_tensor(&v.rgb, &Device::Cpu)? })
        })
        .collect()
}

/// Radius of the camera centres around their mean, times 1.1 (3DGS scales the centre learning rate by it).
pub fn camera_extent(views: &[RefineView]) -> f64 {
    let centers: Vec<glam::Vec3> = views.iter().map(|v| v.camera.center()).collect();
    let mean = centers.iter().copied().sum::<glam::Vec3>() / centers.len().max(1) as f32;
    1.1 * centers.iter().map(|c| (*c - mean).length()).fold(0.0f32, f32::max) as f64
}

/// Refines `set` against `targets` on white with `opts`.
pub fn refine_on_white(
    set: &GaussianSet,
    targets: &[RefineView],
    opts: &RefineOptions,
    progress: &mut dyn FnMut(RefineProgress),
    cancel: &AtomicBool,
) -> candle_core::Result<RefineResult> {
    let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
    refine(set, targets, &renderer, opts, progress, cancel)
}

/// Refines `set` (normalised frame of `t`) against `inputs` for `steps` steps, without pruning:
/// what the model card and the workbench do after the model.
pub fn refine_on_inputs(
    set: &GaussianSet,
    inputs: &[PreparedView],
    t: &SceneTransform,
    steps: usize,
    progress: &mut dyn FnMut(RefineProgress),
    cancel: &AtomicBool,
) -> candle_core::Result<RefineResult> {
    let targets = refine_targets(inputs, Some(t))?;
    // The normalised frame puts the cameras within unit distance: extent 2 sets the learning rates.
    let opts = RefineOptions { prune_every: 0, ..RefineOptions::new(steps, 2.0) };
    refine_on_white(set, &targets, &opts, progress, cancel)
}
