//! The workbench's streaming worker: one thread per opened image set owns the
//! model and the `StreamRun`, takes commands (step, restart, new settings,
//! refine) over a channel and answers with `WorkerMsg`s. It never touches egui,
//! so the UI keeps drawing while a chunk updates the fast weights.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;

use anyhow::Result;
use ttt_recon::model::stream::StreamMode;
use ttt_recon::pipeline::ReconstructOptions;
use ttt_recon::prepare::{PreparedScene, PreparedView};
use ttt_recon::streaming::{ChunkStats, StreamRun, StreamSettings};
use ttt_recon::{Camera, GaussianSet};
use ttt_render::Image;

use crate::held_out::render_and_score;
use crate::models::ModelChoice;
use crate::worker::WorkerMsg;

/// What the UI asks of a streaming worker.
#[derive(Debug)]
pub enum StreamCommand {
    /// Push the next chunk.
    Step,
    /// Start over from the first view; later messages carry `run`.
    Restart { run: u64, settings: StreamSettings },
    /// New settings from the next chunk on (chunk size, merge policy, selective update).
    Apply(StreamSettings),
    /// Refine the current Gaussians on the views streamed so far.
    Refine { steps: usize, cancel: Arc<AtomicBool> },
}

/// The opened image set, for the thumbnail strip, frusta and comparisons.
#[derive(Debug)]
pub struct StreamScene {
    pub input: PathBuf,
    /// Inputs in streaming order, held-out views and virtual views (shared with the worker).
    pub prepared: Arc<PreparedScene>,
    /// The model config's selective-update lambda, if it has one.
    pub model_selective: Option<f32>,
    pub summary: String,
}

/// What a chunk (or a refine) produced.
#[derive(Debug)]
pub struct StreamOutcome {
    pub stats: ChunkStats,
    /// The Gaussians in the dataset's original world frame.
    pub scene: GaussianSet,
    /// Renders of the held-out views (white background, model resolution).
    pub renders: Vec<Image>,
    /// Set when this outcome is a refine: steps done and whether it was cancelled.
    pub refined: Option<(usize, bool)>,
}

/// Opens `input` with `model` on a new thread; the returned sender drives it.
/// Dropping the sender ends the thread after its current command.
pub fn spawn_stream(input: PathBuf, model: ModelChoice, settings: StreamSettings, run: u64, tx: Sender<WorkerMsg>) -> Sender<StreamCommand> {
    let (cmd_tx, cmd_rx) = channel();
    crate::worker::spawn_worker("stream", move || {
        let _span = tracing::info_span!("stream_worker", input = %input.display()).entered();
        let progress = |stage, fraction| {
            let _ = tx.send(WorkerMsg::ReconProgress { input: input.clone(), stage, fraction });
        };
        match open(&input, &model, &progress) {
            Ok((model, prepared, scene)) => {
                let _ = tx.send(WorkerMsg::StreamOpened { run, scene: Box::new(scene) });
                serve(model, prepared, settings, run, &cmd_rx, &tx);
            }
            Err(e) => {
                let _ = tx.send(WorkerMsg::ReconFailed { input, error: format!("{e:#}") });
            }
        }
    });
    cmd_tx
}

type Opened = (Arc<ttt_recon::model::TttLrm>, Arc<PreparedScene>, StreamScene);

/// Reads the dataset, loads the model and prepares the views at the model's resolution.
fn open(input: &std::path::Path, choice: &ModelChoice, progress: &(dyn Fn(&'static str, f32) + Sync)) -> Result<Opened> {
    progress("reading the dataset", 0.0);
    let dataset = ttt_recon::dataset::open_dataset(input)?;
    progress("loading the model", 0.05);
    let model = crate::models::load(choice, |_| {})?;
    let opts = ReconstructOptions::feed_forward(&model, true);
    let prepared = ttt_recon::prepare::prepare(&dataset, &opts.prepare, &|done, total| progress("loading images", 0.1 + 0.9 * done as f32 / total.max(1) as f32))?;
    let mut summary = format!(
        "{}: {} input views of {} frames ({}), {} held out",
        choice.label(),
        prepared.inputs.len(),
        dataset.frames.len(),
        dataset.format,
        prepared.tests.len()
    );
    for w in dataset.warnings() {
        summary.push_str(&format!("; warning: {w}"));
    }
    let prepared = Arc::new(prepared);
    let scene = StreamScene { input: input.to_path_buf(), prepared: prepared.clone(), model_selective: model.config.elastic.map(|e| e.lambda), summary };
    Ok((model, prepared, scene))
}

/// The command loop: runs until the UI drops its sender.
fn serve(model: Arc<ttt_recon::model::TttLrm>, prepared: Arc<PreparedScene>, settings: StreamSettings, mut run: u64, rx: &Receiver<StreamCommand>, tx: &Sender<WorkerMsg>) {
    let seed = ReconstructOptions::feed_forward(&model, true).prepare.seed;
    let new_run = |settings| StreamRun::new(model.clone(), prepared.clone(), settings, StreamMode::Causal, Some(seed));
    let mut stream = new_run(settings);
    // The Gaussians on screen, in the normalised frame (refine starts from them).
    let mut current: Option<(GaussianSet, ChunkStats)> = None;
    let fail = |run, e: &dyn std::fmt::Display| {
        let _ = tx.send(WorkerMsg::StreamFailed { run, error: e.to_string() });
    };
    while let Ok(cmd) = rx.recv() {
        match cmd {
            StreamCommand::Restart { run: id, settings } => {
                run = id;
                current = None;
                stream = new_run(settings);
                if let Err(e) = &stream {
                    fail(run, e);
                }
            }
            StreamCommand::Apply(settings) => {
                if let Ok(s) = &mut stream {
                    if let Err(e) = s.apply(settings) {
                        fail(run, &e);
                    }
                }
            }
            StreamCommand::Step => {
                // Every Step gets an answer, or the UI would wait for it forever.
                let s = match &mut stream {
                    Ok(s) => s,
                    Err(e) => {
                        fail(run, e);
                        continue;
                    }
                };
                match s.step() {
                    Ok(Some(step)) => {
                        let outcome = outcome(&prepared, &step.gaussians, step.stats, None);
                        current = Some((step.gaussians, step.stats));
                        let _ = tx.send(WorkerMsg::Chunk { run, outcome: Box::new(outcome) });
                    }
                    Ok(None) => fail(run, &"every view is in already: Reset to stream again"),
                    Err(e) => fail(run, &e),
                }
            }
            StreamCommand::Refine { steps, cancel } => {
                let Some((set, stats)) = &current else {
                    fail(run, &"nothing to refine yet: push a chunk first");
                    continue;
                };
                match refine_current(&prepared, set, stats.views, steps, &cancel, &|step, total| {
                    let _ = tx.send(WorkerMsg::RefineProgress { run, step, total });
                }) {
                    Ok((refined, steps_done, cancelled)) => {
                        let out = outcome(&prepared, &refined, ChunkStats { gaussians: refined.len(), ..*stats }, Some((steps_done, cancelled)));
                        current = Some((refined, out.stats));
                        let _ = tx.send(WorkerMsg::Chunk { run, outcome: Box::new(out) });
                    }
                    Err(e) => fail(run, &format!("refine failed: {e:#}")),
                }
            }
        }
    }
}

/// Scores `set` (normalised frame) on the held-out views and maps it to the original frame.
fn outcome(prepared: &PreparedScene, set: &GaussianSet, mut stats: ChunkStats, refined: Option<(usize, bool)>) -> StreamOutcome {
    let targets: Vec<(Camera, &PreparedView)> = prepared.tests.iter().map(|v| (prepared.transform.camera_to_normalized(&v.camera), v)).collect();
    let scores = render_and_score(set, &targets);
    stats.psnr = scores.psnr;
    stats.ssim = scores.ssim;
    StreamOutcome { stats, scene: prepared.transform.gaussians_to_original(set), renders: scores.renders, refined }
}

/// Refines `set` on the first `views` inputs; returns the result, steps done and whether it was cancelled.
fn refine_current(prepared: &PreparedScene, set: &GaussianSet, views: usize, steps: usize, cancel: &AtomicBool, progress: &dyn Fn(usize, usize)) -> Result<(GaussianSet, usize, bool)> {
    let r = crate::held_out::refine_on_inputs(set, &prepared.inputs[..views], &prepared.transform, steps, &mut |p| progress(p.step, p.total), cancel)?;
    Ok((r.scene, r.steps_done, r.cancelled))
}
