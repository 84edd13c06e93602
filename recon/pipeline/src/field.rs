//! The triplane decoder through the pipeline: a dataset's input views into
//! the fast weights (one pass with the config's schedule, or a stream in
//! chunks), then the triplane tokens read them out: a field placed in the
//! dataset's own world (its prepared scene's normalisation).

use std::sync::Arc;
use std::time::Instant;

use candle_core::Device;
use ttt_datasets::prepare::prepare;
use ttt_datasets::Dataset;
use ttt_model::stream::StreamMode;
use ttt_model::{MergePolicy, Schedule, StreamSession, TttLrm, ViewCamera};
use ttt_scene::triplane::PlacedField;

use crate::inputs::{images_tensor, ModelInputs};
use crate::reconstruct::{PipelineError, Progress, ReconstructOptions, Timings};

/// A reconstructed field with what it was made from.
pub struct FieldReconstruction {
    pub field: PlacedField,
    pub prepared: ttt_datasets::prepare::PreparedScene,
    pub timings: Timings,
}

/// `dataset` through the model into its triplane field. `opts.merge` streams the views in
/// chunks (the policy has no meaning for a field: each chunk's state is read afresh).
pub fn reconstruct_field(
    model: &Arc<TttLrm>,
    dataset: &Dataset,
    opts: &ReconstructOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<FieldReconstruction, PipelineError> {
    let head = model
        .triplane
        .as_ref()
        .ok_or_else(|| PipelineError::Options("this model has no triplane decoder (choose one that has)".into()))?;
    if opts.composite.is_some() {
        return Err(PipelineError::Options("composite inputs are not supported by the triplane decoder yet".into()));
    }
    let start = Instant::now();
    let prepared = prepare(dataset, &opts.prepare, &|done, total| progress(Progress::Loading { done, total }))?;
    let prepare_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let total = prepared.inputs.len();
    let packed = match opts.merge {
        None => {
            progress(Progress::Model { done: 0, total });
            model.forward_triplane(&prepared.input_images(&Device::Cpu)?, &prepared.input_cameras(), opts.schedule)?
        }
        Some(_) => {
            let mode = if opts.schedule == Schedule::Ar { StreamMode::Replay } else { StreamMode::Causal };
            let first = prepared.inputs.first().ok_or_else(|| PipelineError::Options("no input views".into()))?;
            let (w, h) = first.rgb.dimensions();
            let mut session = StreamSession::new(model.clone(), h as usize, w as usize, MergePolicy::Regenerate, mode)?;
            let chunk = model.config.miniupdate_views.max(1);
            for begin in (0..total).step_by(chunk) {
                let views = &prepared.inputs[begin..(begin + chunk).min(total)];
                let cameras: Vec<ViewCamera> = views.iter().map(|v| prepared.view_camera(&v.camera)).collect();
                session.push(&images_tensor(views, &Device::Cpu)?, &cameras, &[])?;
                progress(Progress::Model { done: begin + views.len(), total });
            }
            session.triplane()?
        }
    };
    progress(Progress::Model { done: total, total });
    let field = head.field(&packed)?;
    let model_s = start.elapsed().as_secs_f64();
    let t = &prepared.transform;
    let field = PlacedField { field, frame: t.frame, scale: t.scale };
    Ok(FieldReconstruction { field, prepared, timings: Timings { prepare_s, model_s } })
}
