//! The reconstruction pipeline sharded over a group of ranks (sequence
//! parallelism, `ttt_model::collective`): every rank prepares the dataset the
//! same way (so cameras and the normalisation agree), then takes its share of
//! the views, one forward pass or a stream whose every chunk is split over
//! the ranks; rank 0 gathers the Gaussians, prunes them and returns the scene.

use std::ops::Range;
use std::sync::Arc;
use std::time::Instant;

use candle_core::Device;
use ttt_datasets::prepare::{prepare, PreparedScene};
use ttt_datasets::Dataset;
use ttt_model::collective::{even_range, gather_gaussians, per_view, Collective};
use ttt_model::stream::StreamMode;
use ttt_model::{GaussianTensors, MergePolicy, SceneViews, Schedule, StreamSession, TttLrm, ViewCamera};

use crate::inputs::{images_tensor, ModelInputs};
use crate::reconstruct::{pruned, PipelineError, Progress, ReconstructOptions, Reconstruction, Timings};

/// [`crate::reconstruct::reconstruct`] over `comm`'s ranks: `Some` on rank 0, `None` on the
/// others. Composite inputs are not sharded (an error).
pub fn reconstruct_sharded(
    model: &Arc<TttLrm>,
    dataset: &Dataset,
    opts: &ReconstructOptions,
    comm: &Arc<dyn Collective>,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Option<Reconstruction>, PipelineError> {
    if opts.composite.is_some() {
        return Err(PipelineError::Options("composite inputs are not supported in a distributed run".into()));
    }
    let _span = tracing::info_span!("reconstruct_sharded", rank = comm.rank(), ranks = comm.size()).entered();
    let start = Instant::now();
    let prepared = prepare(dataset, &opts.prepare, &|done, total| progress(Progress::Loading { done, total }))?;
    let prepare_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let gathered = match opts.merge {
        None => forward(model, &prepared, opts.schedule, comm, progress)?,
        Some(policy) => stream(model, &prepared, opts.schedule, policy, comm, progress)?,
    };
    let Some(gaussians) = gathered else { return Ok(None) };
    let normalised = pruned(model, opts, gaussians.to_gaussian_set()?);
    let model_s = start.elapsed().as_secs_f64();
    let scene = prepared.transform.gaussians_to_original(&normalised);
    Ok(Some(Reconstruction { scene, prepared, timings: Timings { prepare_s, model_s } }))
}

/// One forward pass, views sharded evenly.
fn forward(
    model: &TttLrm,
    prepared: &PreparedScene,
    schedule: Schedule,
    comm: &Arc<dyn Collective>,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Option<GaussianTensors>, PipelineError> {
    let total = prepared.inputs.len();
    progress(Progress::Model { done: 0, total });
    let images = prepared.input_images(&Device::Cpu)?;
    let (cameras, virtual_cameras) = (prepared.input_cameras(), prepared.virtual_cameras());
    let scene = SceneViews {
        images: &images,
        cameras: &cameras,
        virtual_cameras: &virtual_cameras,
        virtual_indices: &prepared.virtual_of,
    };
    let out = model.forward_sharded(&scene, schedule, comm)?;
    progress(Progress::Model { done: total, total });
    Ok(out)
}

/// A stream in chunks of `miniupdate_views`, each chunk's views split evenly; a virtual
/// view goes with the rank that holds its image.
fn stream(
    model: &Arc<TttLrm>,
    prepared: &PreparedScene,
    schedule: Schedule,
    policy: MergePolicy,
    comm: &Arc<dyn Collective>,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Option<GaussianTensors>, PipelineError> {
    let mode = if schedule == Schedule::Ar { StreamMode::Replay } else { StreamMode::Causal };
    let first = prepared.inputs.first().ok_or_else(|| PipelineError::Options("the scene has no input views".into()))?;
    let (w, h) = first.rgb.dimensions();
    let (h, w) = (h as usize, w as usize);
    let mut session = StreamSession::new(model.clone(), h, w, policy, mode)?;
    session.set_collective(comm.clone());
    let total = prepared.inputs.len();
    let chunk = model.config.miniupdate_views.max(1);
    // Global index of each virtual view, in the one-process registration order.
    let mut next_virtual = 0;
    let mut own_virtuals = Vec::new();
    for begin in (0..total).step_by(chunk) {
        let range = begin..(begin + chunk).min(total);
        let own = shift(even_range(range.len(), comm.size(), comm.rank()), range.start);
        let chunk_virtuals: Vec<usize> = prepared.virtual_of.iter().copied().filter(|i| range.contains(i)).collect();
        let mut virtual_views: Vec<(ViewCamera, usize)> = Vec::new();
        for (k, &image) in chunk_virtuals.iter().enumerate() {
            if own.contains(&image) {
                virtual_views.push((prepared.view_camera(&prepared.inputs[image].camera), image - own.start));
                own_virtuals.push(next_virtual + k);
            }
        }
        next_virtual += chunk_virtuals.len();
        let views = &prepared.inputs[own.clone()];
        let images = if views.is_empty() {
            candle_core::Tensor::zeros((0, 3, h, w), candle_core::DType::F32, &Device::Cpu)?
        } else {
            images_tensor(views, &Device::Cpu)?
        };
        let cameras: Vec<ViewCamera> = views.iter().map(|v| prepared.view_camera(&v.camera)).collect();
        session.push(&images, &cameras, &virtual_views)?;
        progress(Progress::Model { done: range.end, total });
    }
    let local = match session.gaussians() {
        Some(g) => per_view(g, h * w, &own_virtuals)?,
        None => Vec::new(),
    };
    Ok(gather_gaussians(comm.as_ref(), &local, &Device::Cpu)?)
}

fn shift(r: Range<usize>, by: usize) -> Range<usize> {
    r.start + by..r.end + by
}
