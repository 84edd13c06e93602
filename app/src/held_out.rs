//! Held-out views: render the reconstruction from their cameras and score it
//! against the ground truth (white background, as the model was trained).

use ttt_recon::metrics::{psnr, ssim};
use ttt_recon::prepare::PreparedView;
use ttt_recon::{Camera, GaussianSet};
use ttt_render::Image;

use crate::train_data::WHITE;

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
