//! The streaming worker: one thread per opened image set owns the model and
//! the `StreamRun`, takes `StreamCommand`s over a channel and answers with
//! `StreamMsg`s, each tagged with the run it belongs to. It never touches a
//! UI, so the window keeps drawing while a chunk updates the fast weights,
//! and tests drive a whole stream over the same channels. The protocol's
//! types are in `messages`.

mod messages;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;

use anyhow::Result;
use ttt_datasets::prepare::{PrepareError, PrepareOptions, PreparedScene, PreparedView};
use ttt_datasets::Dataset;
use ttt_model::stream::StreamMode;
use ttt_model::TttLrm;
use ttt_pipeline::reconstruct::ReconstructOptions;
use ttt_pipeline::streaming::{ChunkStats, StreamRun, StreamSettings};
use ttt_raster::Image;
use ttt_scene::triplane::PlacedField;
use ttt_scene::{Camera, GaussianSet};
use ttt_train::held_out::render_and_score;

use crate::composite::{compose_scene, CompositeSummary};
use crate::refine::{run_field_refine, run_refine, RefineSnapshot};
use ttt_composite::CompositeOptions;

/// Frames are registered and composed at most this many pixels on their longer side in the
/// workbench (the model sees far fewer; this keeps the toggle a few seconds on large captures).
const COMPOSE_MAX_SIDE: u32 = 640;

use crate::geometry::GeometryChoice;
use crate::models::ModelChoice;

pub use messages::{FieldRefineMark, Refined, StreamCommand, StreamMsg, StreamOutcome, StreamScene, TriplaneOutcome};

/// A running worker: its command channel. Dropping it cancels a preparation
/// still in progress and ends the thread after its current command.
#[derive(Debug)]
pub struct StreamWorker {
    commands: Sender<StreamCommand>,
    cancel_open: Arc<AtomicBool>,
}

impl StreamWorker {
    /// Sends a command; false once the worker has ended.
    pub fn send(&self, cmd: StreamCommand) -> bool {
        self.commands.send(cmd).is_ok()
    }
}

impl Drop for StreamWorker {
    fn drop(&mut self) {
        self.cancel_open.store(true, Ordering::Relaxed);
    }
}

/// Opens `input` with `model` on a new thread, answering into `tx` (any
/// message type a `StreamMsg` converts into: the app wraps it in its own).
pub fn spawn_stream<M: From<StreamMsg> + Send + 'static>(
    input: PathBuf,
    model: ModelChoice,
    geometry: Option<GeometryChoice>,
    settings: StreamSettings,
    run: u64,
    tx: Sender<M>,
) -> StreamWorker {
    let (cmd_tx, cmd_rx) = channel();
    let cancel_open = Arc::new(AtomicBool::new(false));
    let cancel = cancel_open.clone();
    crate::spawn_worker("stream", move || {
        let _span = tracing::info_span!("stream_worker", input = %input.display()).entered();
        let send = |msg: StreamMsg| {
            let _ = tx.send(M::from(msg));
        };
        let progress = |stage, fraction| send(StreamMsg::Progress { run, stage, fraction });
        match open(&input, &model, geometry.as_ref(), &progress, &cancel) {
            Ok((opened, scene)) => {
                send(StreamMsg::Opened { run, scene: Box::new(scene.clone()) });
                serve(opened, scene, settings, run, &cmd_rx, &send);
            }
            Err(e) if cancel.load(Ordering::Relaxed) => tracing::info!("superseded while opening: {e:#}"),
            Err(e) => send(StreamMsg::OpenFailed { run, input, error: format!("{e:#}") }),
        }
    });
    StreamWorker { commands: cmd_tx, cancel_open }
}

/// An opened set: the dataset and the options it was prepared with (a refine
/// re-reads its views at another size), the model and the prepared views.
struct Opened {
    dataset: Dataset,
    options: PrepareOptions,
    model: Arc<TttLrm>,
    prepared: Arc<PreparedScene>,
}

/// Reads the dataset, loads the model and prepares the views at the model's resolution.
fn open(
    input: &Path,
    choice: &ModelChoice,
    geometry: Option<&GeometryChoice>,
    progress: &(dyn Fn(&'static str, f32) + Sync),
    cancel: &AtomicBool,
) -> Result<(Opened, StreamScene)> {
    progress("reading the dataset", 0.0);
    // A folder of images without cameras: the geometry model estimates them first.
    let (dataset, estimated) = match (ttt_datasets::detect_format(input), geometry) {
        (Err(_), Some(g)) if ttt_pipeline::poses::list_images(input).is_ok() => {
            let mut on_frame = |done: usize, total: usize| {
                progress("estimating cameras (StreamVGGT)", 0.05 * done as f32 / total.max(1) as f32)
            };
            let summary = crate::geometry::estimate(input, g, &mut on_frame)?;
            (ttt_datasets::open_dataset(&summary.folder)?, Some(Arc::new(summary)))
        }
        (Err(e), None) if ttt_pipeline::poses::list_images(input).is_ok() => {
            anyhow::bail!(
                "{e}\nThese images have no cameras: choose a geometry checkpoint (Model > Geometry) to estimate them."
            )
        }
        _ => (ttt_datasets::open_dataset(input)?, None),
    };
    progress("loading the model", 0.05);
    let model = crate::models::load(choice, |_| {})?;
    let opts = ReconstructOptions::feed_forward(&model, true);
    let loading = |done, total: usize| progress("loading images", 0.1 + 0.9 * done as f32 / total.max(1) as f32);
    let prepared = match ttt_datasets::prepare::prepare_until(&dataset, &opts.prepare, &loading, cancel) {
        Err(PrepareError::Cancelled) => anyhow::bail!("{}: opening was cancelled", input.display()),
        other => other?,
    };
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
    let scene = StreamScene {
        input: input.to_path_buf(),
        prepared: prepared.clone(),
        model_selective: model.config.elastic.map(|e| e.lambda),
        summary,
        has_novel_view: model.novel_view.is_some(),
        has_triplane: model.triplane.is_some(),
        has_points: !dataset.points.is_empty(),
        geometry: estimated,
    };
    Ok((Opened { dataset, options: opts.prepare, model, prepared }, scene))
}

/// The command loop: runs until the client drops its sender.
fn serve(
    opened: Opened,
    template: StreamScene,
    settings: StreamSettings,
    mut run: u64,
    rx: &Receiver<StreamCommand>,
    send: &dyn Fn(StreamMsg),
) {
    let Opened { dataset, options, model, prepared } = opened;
    let raw = prepared.clone();
    let mut prepared = prepared;
    // The composite inputs, built on first use: scene, frames per view, summary.
    let mut composed: Option<(Arc<PreparedScene>, Arc<Vec<f64>>, CompositeSummary)> = None;
    let mut frames_per_view: Option<Arc<Vec<f64>>> = None;
    let seed = options.seed;
    let mut refine_views = None;
    let new_run = |settings, prepared: &Arc<PreparedScene>, frames: &Option<Arc<Vec<f64>>>| {
        let mut r = StreamRun::new(model.clone(), prepared.clone(), settings, StreamMode::Causal, Some(seed))?;
        r.set_frames_per_view(frames.clone());
        Ok::<_, ttt_pipeline::reconstruct::PipelineError>(r)
    };
    let mut stream = new_run(settings, &prepared, &frames_per_view);
    // The Gaussians on screen, in the normalised frame (refine starts from them).
    let mut current: Option<(GaussianSet, ChunkStats)> = None;
    // The last triplane refine's field, until the fast weights change (a refine goes on from it).
    let mut refined_field: Option<PlacedField> = None;
    let fail = |run, e: &dyn std::fmt::Display| send(StreamMsg::Failed { run, error: e.to_string() });
    while let Ok(cmd) = rx.recv() {
        match cmd {
            StreamCommand::Restart { run: id, settings } => {
                refined_field = None;
                run = id;
                current = None;
                stream = new_run(settings, &prepared, &frames_per_view);
                match &stream {
                    Ok(_) => send(StreamMsg::Restarted { run }),
                    Err(e) => fail(run, e),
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
                refined_field = None;
                // Every Step gets an answer, or the client would wait for it forever.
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
                        send(StreamMsg::Chunk { run, outcome: Box::new(outcome) });
                    }
                    Ok(None) => fail(run, &"every view is in already: Reset to stream again"),
                    Err(e) => fail(run, &e),
                }
            }
            StreamCommand::Refine(req) if req.triplane => {
                let Ok(s) = &stream else { continue };
                let views = s.views_done();
                let field = match refined_field.take().map_or_else(|| s.triplane(), |f| Ok(Some(f))) {
                    Ok(Some(f)) => f,
                    Ok(None) => {
                        fail(run, &"this model has no triplane decoder");
                        continue;
                    }
                    Err(e) => {
                        fail(run, &format!("triplane: {e}"));
                        continue;
                    }
                };
                let mut last_seconds = 0.0;
                let mut on_step = |p: crate::refine::FieldRefineStep| {
                    last_seconds = p.progress.seconds;
                    if let Some((field, renders)) = p.field {
                        let outcome = TriplaneOutcome {
                            field,
                            views,
                            renders,
                            psnr: p.progress.psnr,
                            ssim: p.progress.ssim,
                            seconds: p.progress.seconds,
                            refine: Some(FieldRefineMark { steps: p.progress.step, finished: false }),
                        };
                        send(StreamMsg::Triplane { run, outcome: Box::new(outcome) });
                    }
                    send(StreamMsg::RefineProgress { run, progress: Box::new(p.progress) });
                };
                let result = run_field_refine(
                    &dataset,
                    &options,
                    &prepared,
                    &mut refine_views,
                    &field,
                    views,
                    &req,
                    &mut on_step,
                );
                match result {
                    Ok((refined, steps)) => {
                        let mark = FieldRefineMark { steps, finished: true };
                        let outcome = field_outcome(&prepared, refined.clone(), views, last_seconds, Some(mark));
                        refined_field = Some(refined);
                        send(StreamMsg::Triplane { run, outcome: Box::new(outcome) });
                    }
                    Err(e) => fail(run, &format!("refine failed: {e:#}")),
                }
            }
            StreamCommand::Refine(req) => {
                let views_done = current.as_ref().map_or(0, |c| c.1.views);
                let mut on_step = |p: RefineSnapshot| send(StreamMsg::RefineProgress { run, progress: Box::new(p) });
                let set = current.as_ref().map(|c| &c.0);
                match run_refine(&dataset, &options, &prepared, &mut refine_views, set, views_done, &req, &mut on_step)
                {
                    Ok(w) => {
                        let base =
                            current.as_ref().map(|c| c.1).or_else(|| stream.as_ref().ok().map(|s| s.empty_stats()));
                        let Some(stats) = base else {
                            fail(run, &"the stream could not start");
                            continue;
                        };
                        let r = w.result;
                        let refined = Refined { steps: r.steps_done, cancelled: r.cancelled, scored_at: w.scored_at };
                        let mut out = outcome(
                            &prepared,
                            &r.scene,
                            ChunkStats { gaussians: r.scene.len(), ..stats },
                            Some(refined),
                        );
                        // The refine's own scores, as its curve's: at the refine resolution.
                        (out.stats.psnr, out.stats.ssim) = (w.psnr, w.ssim);
                        current = Some((r.scene, out.stats));
                        send(StreamMsg::Chunk { run, outcome: Box::new(out) });
                    }
                    Err(e) => fail(run, &format!("refine failed: {e:#}")),
                }
            }
            StreamCommand::SetInputs { run: id, settings, composite } => {
                run = id;
                current = None;
                refined_field = None;
                refine_views = None;
                let summary = if composite {
                    if composed.is_none() {
                        match compose_scene(&raw, &dataset, &CompositeOptions::default(), Some(COMPOSE_MAX_SIDE)) {
                            Ok(c) => {
                                composed = Some((Arc::new(c.prepared), Arc::new(c.frames_per_view), c.summary));
                            }
                            Err(e) => {
                                fail(run, &format!("composing the frames failed: {e}"));
                                continue;
                            }
                        }
                    }
                    let (p, f, summary) = composed.as_ref().expect("just built");
                    prepared = p.clone();
                    frames_per_view = Some(f.clone());
                    Some(Box::new(summary.clone()))
                } else {
                    prepared = raw.clone();
                    frames_per_view = None;
                    None
                };
                stream = new_run(settings, &prepared, &frames_per_view);
                if let Err(e) = &stream {
                    fail(run, e);
                    continue;
                }
                let mut scene = StreamScene { prepared: prepared.clone(), ..template.clone() };
                if let Some(c) = &summary {
                    scene.summary = format!(
                        "{}; composite views: {} composites as {} views",
                        scene.summary,
                        c.cards.len(),
                        c.views_out
                    );
                }
                send(StreamMsg::InputsChanged { run, scene: Box::new(scene), composites: summary });
            }
            StreamCommand::Triplane => {
                let Ok(s) = &stream else { continue };
                let start = std::time::Instant::now();
                // A refined field of these very fast weights stays what the triplane shows.
                let read = refined_field.clone().map_or_else(|| s.triplane(), |f| Ok(Some(f)));
                match read {
                    Ok(Some(field)) => {
                        let outcome =
                            field_outcome(&prepared, field, s.views_done(), start.elapsed().as_secs_f64(), None);
                        send(StreamMsg::Triplane { run, outcome: Box::new(outcome) });
                    }
                    Ok(None) => fail(run, &"this model has no triplane decoder"),
                    Err(e) => fail(run, &format!("triplane: {e}")),
                }
            }
            StreamCommand::NovelView { camera } => {
                let Ok(s) = &stream else { continue };
                match s.render_novel_views(&[camera]) {
                    Ok(mut images) => {
                        let img = images.pop().expect("one camera, one image");
                        let (w, h) = img.dimensions();
                        let rgb: Vec<[f32; 3]> = img.pixels().map(|p| p.0).collect();
                        let image = Image { width: w, height: h, alpha: vec![1.0; rgb.len()], rgb, depth: Vec::new() };
                        send(StreamMsg::NovelView { run, camera, image });
                    }
                    Err(e) => fail(run, &format!("novel view: {e}")),
                }
            }
        }
    }
}

/// A triplane field (original frame) of `views` views scored on the held-out views; its
/// seconds are `before` plus the scoring's.
fn field_outcome(
    prepared: &PreparedScene,
    field: PlacedField,
    views: usize,
    before: f64,
    refine: Option<FieldRefineMark>,
) -> TriplaneOutcome {
    let start = std::time::Instant::now();
    let scores: Vec<ttt_train::held_out::ViewScore> =
        prepared.tests.iter().map(|v| ttt_train::held_out::score_field_view(&field, &v.camera, v)).collect();
    TriplaneOutcome {
        views,
        psnr: ttt_train::held_out::mean(&scores, |v| v.psnr),
        ssim: ttt_train::held_out::mean(&scores, |v| v.ssim),
        renders: scores.into_iter().map(|v| v.render).collect(),
        seconds: before + start.elapsed().as_secs_f64(),
        field,
        refine,
    }
}

/// Scores `set` (normalised frame) on the held-out views and maps it to the original frame.
fn outcome(
    prepared: &PreparedScene,
    set: &GaussianSet,
    mut stats: ChunkStats,
    refined: Option<Refined>,
) -> StreamOutcome {
    let targets: Vec<(Camera, &PreparedView)> =
        prepared.tests.iter().map(|v| (prepared.transform.camera_to_normalized(&v.camera), v)).collect();
    let scores = render_and_score(set, &targets);
    stats.psnr = scores.psnr;
    stats.ssim = scores.ssim;
    StreamOutcome { stats, scene: prepared.transform.gaussians_to_original(set), renders: scores.renders, refined }
}
