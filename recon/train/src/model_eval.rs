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
use crate::procedural::{ProceduralSet, SceneKind};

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
    /// The triplane decoder's field after the feed-forward pass and after the regenerate
    /// stream (volume-rendered, 64 fixed samples), for a model that has it.
    pub triplane_feed_forward: Option<(f64, f64)>,
    pub triplane_streaming: Option<(f64, f64)>,
}

/// PSNR / SSIM of the packed field `packed` rendered at the targets (their cameras in the field's frame).
fn score_field(
    model: &TttLrm,
    packed: &candle_core::Tensor,
    targets: &[(ttt_scene::Camera, &PreparedView)],
) -> Result<(f64, f64)> {
    let head = model.triplane.as_ref().ok_or_else(|| anyhow::anyhow!("the model has no triplane decoder"))?;
    let placed =
        ttt_scene::triplane::PlacedField { field: head.field(packed)?, frame: glam::DMat4::IDENTITY, scale: 1.0 };
    let scores: Vec<crate::held_out::ViewScore> =
        targets.iter().map(|(cam, view)| crate::held_out::score_field_view(&placed, cam, view)).collect();
    Ok((
        crate::held_out::mean(&scores, |s| s.psnr).unwrap_or(f64::NAN),
        crate::held_out::mean(&scores, |s| s.ssim).unwrap_or(f64::NAN),
    ))
}

/// The triplane decoder on one scene: feed-forward (the full schedule) and streamed in chunks.
fn triplane_scores(
    model: &Arc<TttLrm>,
    prepared: &PreparedScene,
    targets: &[(ttt_scene::Camera, &PreparedView)],
) -> Result<((f64, f64), (f64, f64))> {
    use ttt_pipeline::ModelInputs;
    let device = candle_core::Device::Cpu;
    let images = prepared.input_images(&device)?;
    let cameras = prepared.input_cameras();
    let ff = model.forward_triplane(&images, &cameras, ttt_model::Schedule::Full)?;
    let (w, h) = prepared.inputs[0].rgb.dimensions();
    let mut session = ttt_model::StreamSession::new(
        model.clone(),
        h as usize,
        w as usize,
        MergePolicy::Regenerate,
        StreamMode::Causal,
    )?;
    let chunk = model.config.miniupdate_views.max(1);
    for begin in (0..prepared.inputs.len()).step_by(chunk) {
        let end = (begin + chunk).min(prepared.inputs.len());
        let views = &prepared.inputs[begin..end];
        session.push(&ttt_pipeline::images_tensor(views, &device)?, &cameras[begin..end], &[])?;
    }
    Ok((score_field(model, &ff, targets)?, score_field(model, &session.triplane()?, targets)?))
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
    if model.triplane.is_some() {
        let (ff, streamed) = triplane_scores(model, &prepared, &tg)?;
        (s.triplane_feed_forward, s.triplane_streaming) = (Some(ff), Some(streamed));
    }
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

/// The procedural test set's scores: over every scene, and over each kind of scene.
#[derive(Clone, Debug, Default)]
pub struct TestSetScores {
    pub all: Scores,
    /// Per kind of scene (objects on a ring, rooms walked through): how many, and their means.
    pub by_kind: Vec<(SceneKind, usize, Scores)>,
}

/// The mean of each score over `list` (an optional score over the scenes that have it).
fn mean_scores(list: &[Scores]) -> Scores {
    let n = list.len().max(1) as f64;
    let mut total = Scores::default();
    for s in list {
        for (t, v) in [
            (&mut total.feed_forward, s.feed_forward),
            (&mut total.regenerate, s.regenerate),
            (&mut total.predict_merge, s.predict_merge),
            (&mut total.refined, s.refined),
        ] {
            t.0 += v.0 / n;
            t.1 += v.1 / n;
        }
        for (t, v) in [
            (&mut total.novel_feed_forward, s.novel_feed_forward),
            (&mut total.novel_streaming, s.novel_streaming),
            (&mut total.triplane_feed_forward, s.triplane_feed_forward),
            (&mut total.triplane_streaming, s.triplane_streaming),
        ] {
            if let Some(v) = v {
                let t = t.get_or_insert((0.0, 0.0));
                t.0 += v.0 / n;
                t.1 += v.1 / n;
            }
        }
    }
    total
}

/// Means over a procedural test set: the first `scenes` scenes of `set` (seed `TEST_SEED`),
/// 8 input views and 4 held-out views each, and the same per kind of scene.
pub fn procedural_test_set(
    model: &Arc<TttLrm>,
    set: ProceduralSet,
    scenes: usize,
    refine_steps: usize,
) -> Result<TestSetScores> {
    let resolution = model.config.resolution();
    let mut each = Vec::new();
    for i in 0..scenes {
        let views = procedural_views(TEST_SEED, i as u64, set, 12, resolution);
        let (inputs, targets) = split_even(views.len(), 8);
        each.push((set.kind(i as u64), score_scene(model, &views, &inputs, &targets, refine_steps)?));
    }
    let all: Vec<Scores> = each.iter().map(|(_, s)| *s).collect();
    let by_kind = set
        .kinds()
        .iter()
        .copied()
        .filter_map(|kind| {
            let of: Vec<Scores> = each.iter().filter(|(k, _)| *k == kind).map(|(_, s)| *s).collect();
            (!of.is_empty()).then(|| (kind, of.len(), mean_scores(&of)))
        })
        .collect();
    Ok(TestSetScores { all: mean_scores(&all), by_kind })
}
