//! Held-out views: render the reconstruction from their cameras and score it
//! against the ground truth (white background, as the model was trained); and
//! the refine on the input views that the model card and the workbench score.

use std::sync::atomic::AtomicBool;

use ttt_recon::metrics::{psnr, ssim};
use ttt_recon::prepare::{PreparedView, SceneTransform};
use ttt_recon::train::{refine, RefineOptions, RefineProgress, RefineResult, RefineView};
use ttt_recon::{Camera, GaussianSet};
use ttt_render::Image;

use crate::train_data::{hwc, WHITE};

/// Renders of the held-out views with their mean PSNR (dB) and SSIM; `None` scores without targets.
pub struct HeldOutScores {
    pub renders: Vec<Image>,
    pub psnr: Option<f64>,
    pub ssim: Option<f64>,
}

/// Renders `set` from each target camera (in the set's frame) and scores it against the target's image.
pub fn render_and_score(set: &GaussianSet, targets: &[(Camera, &PreparedView)]) -> HeldOutScores {
    let mut sums = (0.0, 0.0);
    let renders: Vec<Image> = targets
        .iter()
        .map(|(cam, view)| {
            let img = ttt_render::cpu::render(set, cam, &WHITE);
            let rgb: Vec<f32> = img.rgb.iter().flatten().map(|c| c.clamp(0.0, 1.0)).collect();
            sums.0 += psnr(&rgb, view.rgb.as_raw());
            sums.1 += ssim(&rgb, view.rgb.as_raw(), cam.width as usize, cam.height as usize);
            img
        })
        .collect();
    let n = targets.len() as f64;
    let mean = |s: f64| (n > 0.0).then_some(s / n);
    HeldOutScores { renders, psnr: mean(sums.0), ssim: mean(sums.1) }
}

/// Refines `set` (normalised frame of `t`) against `inputs` on white for `steps` steps, without pruning.
pub fn refine_on_inputs(set: &GaussianSet, inputs: &[PreparedView], t: &SceneTransform, steps: usize, progress: &mut dyn FnMut(RefineProgress), cancel: &AtomicBool) -> candle_core::Result<RefineResult> {
    let views = inputs.iter().map(|v| Ok(RefineView { camera: t.camera_to_normalized(&v.camera), image: hwc(&v.rgb)? })).collect::<candle_core::Result<Vec<_>>>()?;
    let renderer = ttt_render::diff::CpuDiffRenderer { settings: WHITE };
    // The normalised frame puts the cameras within unit distance: extent 2 sets the learning rates.
    let opts = RefineOptions { prune_every: 0, ..RefineOptions::new(steps, 2.0) };
    refine(set, &views, &renderer, &opts, progress, cancel)
}
