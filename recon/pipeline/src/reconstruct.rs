//! The reconstruction pipeline: dataset -> prepared views -> tttLRM ->
//! Gaussians in the user's original world frame.
//!
//! Three ways through the model, as the CLI exposes them:
//! - one forward pass with the `full` or `ar` schedule (the official inference);
//! - streaming (`merge` set): views pushed in chunks of `miniupdate_views`
//!   through a `StreamSession`, regenerating or predict-and-merging the
//!   Gaussians after each chunk.

use std::sync::Arc;
use std::time::Instant;

use candle_core::Device;

use crate::composite::{composite_inputs, CompositeError};
use crate::inputs::ModelInputs;
use crate::streaming::{StreamRun, StreamSettings};
use ttt_composite::CompositeOptions;
use ttt_datasets::prepare::{prepare, PrepareError, PrepareOptions, PreparedScene};
use ttt_datasets::Dataset;
use ttt_model::stream::StreamMode;
use ttt_model::{prune, MergePolicy, SceneViews, Schedule, TttLrm};
use ttt_scene::gaussians::GaussianSet;

/// What `reconstruct` does.
#[derive(Clone, Debug, PartialEq)]
pub struct ReconstructOptions {
    pub prepare: PrepareOptions,
    pub schedule: Schedule,
    /// Stream the views in chunks with this policy; one forward pass when `None`.
    pub merge: Option<MergePolicy>,
    /// Apply the config's opacity pruning (the official code does before export).
    pub prune: bool,
    /// Feed composites of the input frames (IncVGGT's input side) instead of the frames,
    /// registered at most this many pixels on the longer side when set.
    pub composite: Option<(CompositeOptions, Option<u32>)>,
}

impl ReconstructOptions {
    /// One full-schedule forward pass at the model's own image size (the config's, else 96x64).
    pub fn feed_forward(model: &TttLrm, prune: bool) -> Self {
        Self {
            prepare: PrepareOptions { resolution: model.config.resolution(), ..Default::default() },
            schedule: Schedule::Full,
            merge: None,
            prune,
            composite: None,
        }
    }
}

/// Progress of a reconstruction, for bars and logs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Progress {
    /// Images loaded and cropped so far.
    Loading { done: usize, total: usize },
    /// Views through the model so far (one step for a single forward pass).
    Model { done: usize, total: usize },
}

/// Seconds spent in each stage.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timings {
    pub prepare_s: f64,
    pub model_s: f64,
}

/// A reconstructed scene with what it was made from.
#[derive(Clone, Debug)]
pub struct Reconstruction {
    /// Gaussians in the dataset's original world frame.
    pub scene: GaussianSet,
    pub prepared: PreparedScene,
    pub timings: Timings,
}

/// Why a reconstruction failed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Prepare(#[from] PrepareError),
    #[error("{0}")]
    Options(String),
    #[error("the model failed: {0}")]
    Model(#[from] candle_core::Error),
    #[error("composing the inputs failed: {0}")]
    Composite(#[from] CompositeError),
}

/// Runs the whole pipeline on `dataset`.
pub fn reconstruct(
    model: &Arc<TttLrm>,
    dataset: &Dataset,
    opts: &ReconstructOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Reconstruction, PipelineError> {
    let _span = tracing::info_span!("reconstruct", frames = dataset.frames.len()).entered();
    let p = model.config.patch as u32;
    let ttt_scene::Resolution { width: w, height: h } = opts.prepare.resolution;
    if w % p != 0 || h % p != 0 {
        return Err(PipelineError::Options(format!(
            "resolution {w}x{h} (width x height) is not a multiple of the model's patch size {p}"
        )));
    }
    let start = Instant::now();
    let mut prepared = prepare(dataset, &opts.prepare, &|done, total| progress(Progress::Loading { done, total }))?;
    if let Some((composite, max_side)) = &opts.composite {
        let c = composite_inputs(&mut prepared, dataset, composite, *max_side, &|done, total| {
            progress(Progress::Loading { done, total })
        })?;
        tracing::info!(
            frames = c.run.frames.len(),
            composites = c.run.composites.len(),
            tiles = prepared.inputs.len(),
            "composed"
        );
    }
    let prepared = Arc::new(prepared);
    let prepare_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let normalised = pruned(model, opts, run_model(model, &prepared, opts, progress)?);
    let model_s = start.elapsed().as_secs_f64();
    let scene = prepared.transform.gaussians_to_original(&normalised);
    // The streaming run has let go of its handle by now.
    let prepared = Arc::try_unwrap(prepared).unwrap_or_else(|shared| (*shared).clone());
    tracing::info!(gaussians = scene.len(), prepare_s, model_s, "reconstructed");
    Ok(Reconstruction { scene, prepared, timings: Timings { prepare_s, model_s } })
}

/// `set` with the config's opacity pruning applied when `opts` asks for it (the official code
/// prunes before export).
pub(crate) fn pruned(model: &TttLrm, opts: &ReconstructOptions, set: GaussianSet) -> GaussianSet {
    if opts.prune {
        prune::prune_by_opacity(&set, model.config.prune_keep, model.config.prune_random, opts.prepare.seed)
    } else {
        set
    }
}

/// The model on prepared views; Gaussians in the normalised frame.
fn run_model(
    model: &Arc<TttLrm>,
    prepared: &Arc<PreparedScene>,
    opts: &ReconstructOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<GaussianSet, PipelineError> {
    let device = Device::Cpu;
    let cameras = prepared.input_cameras();
    let total = cameras.len();
    let Some(policy) = opts.merge else {
        progress(Progress::Model { done: 0, total });
        let images = prepared.input_images(&device)?;
        let virtual_cameras = prepared.virtual_cameras();
        let scene = SceneViews {
            images: &images,
            cameras: &cameras,
            virtual_cameras: &virtual_cameras,
            virtual_indices: &prepared.virtual_of,
        };
        let out = model.forward(&scene, opts.schedule, &mut None)?.to_gaussian_set()?;
        progress(Progress::Model { done: total, total });
        return Ok(out);
    };
    // Streaming: the `ar` schedule replays exactly; `full` streams causally (bounded state).
    let mode = if opts.schedule == Schedule::Ar { StreamMode::Replay } else { StreamMode::Causal };
    let settings = StreamSettings {
        chunk: model.config.miniupdate_views.max(1),
        policy,
        streaming: true,
        selective: model.config.elastic.map(|e| e.lambda),
    };
    let mut run = StreamRun::new(model.clone(), prepared.clone(), settings, mode, None)?;
    let mut last = None;
    while let Some(step) = run.step()? {
        progress(Progress::Model { done: step.stats.views, total });
        last = Some(step.gaussians);
    }
    last.filter(|g| !g.is_empty()).ok_or_else(|| PipelineError::Options("no virtual views were decoded".into()))
}
