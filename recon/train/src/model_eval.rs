//! Scores a model on the fixed procedural test set (scenes the training never
//! draws: seed 77) and on a real dataset, for the model card: feed-forward,
//! streaming with regenerate and with Predict&Merge, and feed-forward + refine;
//! and, for a model with the novel-view head, that decoder feed-forward and streamed.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Result;
use ttt_datasets::prepare::{Normalization, PreparedScene, PreparedView, SceneTransform};
use ttt_model::stream::StreamMode;
use ttt_model::{MergePolicy, TttLrm};
use ttt_pipeline::streaming::{StreamRun, StreamSettings};
use ttt_scene::GaussianSet;

use crate::data::{procedural_views, split_even};

/// Seed of the procedural test scenes (training uses `seed * 1_000_003 + step`).
pub const TEST_SEED: u64 = 77;

/// Mean PSNR / SSIM of the ways to reconstruct.
#[derive(Clone, Copy, Debug, Default)]
pub struct Scores {
    pub feed_forward: (f64, f64),
    pub regenerate: (f64, f64),
    pub predict_merge: (f64, f64),
    pub refined: (f64, f64),
    /// The novel-view head's renders after the feed-forward pass and after the regenerate stream.
    pub novel_feed_forward: Option<(f64, f64)>,
    pub novel_streaming: Option<(f64, f64)>,
}

fn score(set: &GaussianSet, targets: &[(ttt_scene::Camera, &PreparedView)]) -> (f64, f64) {
    let s = crate::held_out::render_and_score(set, targets);
    (s.psnr.unwrap_or(f64::NAN), s.ssim.unwrap_or(f64::NAN))
}

/// Scores one scene's views: `inputs` reconstruct, `targets` are held out.
pub fn score_scene(
    model: &Arc<TttLrm>,
    views: &[PreparedView],
    inputs: &[usize],
    targets: &[usize],
    refine_steps: usize,
) -> Result<Scores> {
    let in_views: Vec<PreparedView> = inputs.iter().map(|&i| views[i].clone()).collect();
    let transform =
        SceneTransform::fit(&in_views.iter().map(|v| v.camera).collect::<Vec<_>>(), Normalization::MeanCamera);
    let tests: Vec<PreparedView> = targets.iter().map(|&i| views[i].clone()).collect();
    // One virtual view per input, as the workbench and `reconstruct` decode them.
    let prepared =
        Arc::new(PreparedScene { virtual_of: (0..in_views.len()).collect(), inputs: in_views, tests, transform });
    let tg: Vec<(ttt_scene::Camera, &PreparedView)> =
        prepared.tests.iter().map(|v| (prepared.transform.camera_to_normalized(&v.camera), v)).collect();
    let chunk = model.config.miniupdate_views.max(1);
    let run = |streaming: bool, policy: MergePolicy| -> Result<(GaussianSet, Option<(f64, f64)>)> {
        // No pruning: the model card scores every Gaussian the model makes.
        let settings = StreamSettings { chunk, policy, streaming, selective: None };
        let mut stream = StreamRun::new(model.clone(), prepared.clone(), settings, StreamMode::Causal, None)?;
        let mut last = None;
        while let Some(step) = stream.step()? {
            last = Some(step.gaussians);
        }
        Ok((last.unwrap_or_default(), stream.score_novel_views()?))
    };
    // Feed-forward: every view in one chunk of a Causal session, exactly the `full` schedule.
    let (ff, novel_ff) = run(false, MergePolicy::Regenerate)?;
    let mut s = Scores { feed_forward: score(&ff, &tg), novel_feed_forward: novel_ff, ..Default::default() };
    let (regen, novel_stream) = run(true, MergePolicy::Regenerate)?;
    s.regenerate = score(&regen, &tg);
    s.novel_streaming = novel_stream;
    s.predict_merge = score(&run(true, MergePolicy::PredictMerge)?.0, &tg);
    if refine_steps > 0 {
        let r = crate::held_out::refine_on_inputs(
            &ff,
            &prepared.inputs,
            &prepared.transform,
            refine_steps,
            &mut |_| {},
            &AtomicBool::new(false),
        )?;
        s.refined = score(&r.scene, &tg);
    }
    Ok(s)
}

/// Means over the procedural test set: `scenes` scenes, 8 input views and 4 held-out views each.
pub fn procedural_test_set(model: &Arc<TttLrm>, scenes: usize, refine_steps: usize) -> Result<Scores> {
    let resolution = model.config.resolution();
    let mut total = Scores::default();
    for i in 0..scenes {
        let views = procedural_views(TEST_SEED, i as u64, 12, resolution);
        let (inputs, targets) = split_even(views.len(), 8);
        let s = score_scene(model, &views, &inputs, &targets, refine_steps)?;
        for (t, v) in [
            (&mut total.feed_forward, s.feed_forward),
            (&mut total.regenerate, s.regenerate),
            (&mut total.predict_merge, s.predict_merge),
            (&mut total.refined, s.refined),
        ] {
            t.0 += v.0 / scenes as f64;
            t.1 += v.1 / scenes as f64;
        }
        for (t, v) in
            [(&mut total.novel_feed_forward, s.novel_feed_forward), (&mut total.novel_streaming, s.novel_streaming)]
        {
            if let Some(v) = v {
                let t = t.get_or_insert((0.0, 0.0));
                t.0 += v.0 / scenes as f64;
                t.1 += v.1 / scenes as f64;
            }
        }
    }
    Ok(total)
}
