//! Scores a model on the fixed procedural test set (scenes the training never
//! draws: seed 77) and on a real dataset, for the model card: feed-forward,
//! streaming with regenerate and with Predict&Merge, and feed-forward + refine.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Result;
use candle_core::Device;
use ttt_recon::model::stream::StreamMode;
use ttt_recon::model::{MergePolicy, SceneViews, StreamSession, TttLrm, ViewCamera};
use ttt_recon::prepare::{images_tensor, Normalization, PreparedView, SceneTransform};
use ttt_recon::GaussianSet;

use crate::train_data::{procedural_views, split_even};

/// Seed of the procedural test scenes (training uses `seed * 1_000_003 + step`).
pub const TEST_SEED: u64 = 77;

/// Mean PSNR / SSIM of the ways to reconstruct.
#[derive(Clone, Copy, Debug, Default)]
pub struct Scores {
    pub feed_forward: (f64, f64),
    pub regenerate: (f64, f64),
    pub predict_merge: (f64, f64),
    pub refined: (f64, f64),
}

fn score(set: &GaussianSet, targets: &[(ttt_recon::Camera, &PreparedView)]) -> (f64, f64) {
    let s = crate::held_out::render_and_score(set, targets);
    (s.psnr.unwrap_or(f64::NAN), s.ssim.unwrap_or(f64::NAN))
}

/// Scores one scene's views: `inputs` reconstruct, `targets` are held out.
pub fn score_scene(model: &Arc<TttLrm>, views: &[PreparedView], inputs: &[usize], targets: &[usize], refine_steps: usize) -> Result<Scores> {
    let device = Device::Cpu;
    let in_views: Vec<PreparedView> = inputs.iter().map(|&i| views[i].clone()).collect();
    let t = SceneTransform::fit(&in_views.iter().map(|v| v.camera).collect::<Vec<_>>(), Normalization::MeanCamera);
    let cams: Vec<ViewCamera> = in_views.iter().map(|v| ViewCamera::from_camera(&t.camera_to_normalized(&v.camera))).collect();
    let tg: Vec<(ttt_recon::Camera, &PreparedView)> = targets.iter().map(|&i| (t.camera_to_normalized(&views[i].camera), &views[i])).collect();
    let images = images_tensor(&in_views, &device)?;
    let idx: Vec<usize> = (0..cams.len()).collect();
    let scene = SceneViews { images: &images, cameras: &cams, virtual_cameras: &cams, virtual_indices: &idx };
    let ff = model.forward(&scene, ttt_recon::model::Schedule::Full, &mut None)?.to_gaussian_set()?;
    let mut s = Scores { feed_forward: score(&ff, &tg), ..Default::default() };
    let (h, w) = (views[0].rgb.height() as usize, views[0].rgb.width() as usize);
    for policy in [MergePolicy::Regenerate, MergePolicy::PredictMerge] {
        let mut session = StreamSession::new(model.clone(), h, w, policy, StreamMode::Causal)?;
        let chunk = model.config.miniupdate_views.max(1);
        for start in (0..cams.len()).step_by(chunk) {
            let end = (start + chunk).min(cams.len());
            let vv: Vec<(ViewCamera, usize)> = (start..end).map(|i| (cams[i], i - start)).collect();
            session.push(&images_tensor(&in_views[start..end], &device)?, &cams[start..end], &vv)?;
        }
        let set = session.gaussians().map(|g| g.to_gaussian_set()).transpose()?.unwrap_or_default();
        let sc = score(&set, &tg);
        match policy {
            MergePolicy::Regenerate => s.regenerate = sc,
            MergePolicy::PredictMerge => s.predict_merge = sc,
        }
    }
    if refine_steps > 0 {
        let r = crate::held_out::refine_on_inputs(&ff, &in_views, &t, refine_steps, &mut |_| {}, &AtomicBool::new(false))?;
        s.refined = score(&r.scene, &tg);
    }
    Ok(s)
}

/// Means over the procedural test set: `scenes` scenes, 8 input views and 4 held-out views each.
pub fn procedural_test_set(model: &Arc<TttLrm>, scenes: usize, refine_steps: usize) -> Result<Scores> {
    let (h, w) = model.config.image_size.unwrap_or((64, 96));
    let mut total = Scores::default();
    for i in 0..scenes {
        let views = procedural_views(TEST_SEED, i as u64, 12, (w as u32, h as u32));
        let (inputs, targets) = split_even(views.len(), 8);
        let s = score_scene(model, &views, &inputs, &targets, refine_steps)?;
        for (t, v) in [(&mut total.feed_forward, s.feed_forward), (&mut total.regenerate, s.regenerate), (&mut total.predict_merge, s.predict_merge), (&mut total.refined, s.refined)] {
            t.0 += v.0 / scenes as f64;
            t.1 += v.1 / scenes as f64;
        }
    }
    Ok(total)
}
