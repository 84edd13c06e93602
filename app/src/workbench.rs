//! The streaming workbench's state on the UI side: the opened image set, the
//! run's settings, Play/Pause pacing, the chunk history (and the previous run,
//! for the overlay), refine, and the model choice. Work runs on the stream
//! worker; this side only sends commands and folds in the replies (`replies`).

mod replies;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::sync::Arc;
use std::time::{Duration, Instant};

use ttt_pipeline::streaming::StreamSettings;
use ttt_scene::triplane::PlacedField;
use ttt_scene::{Camera, GaussianSet};
use ttt_ui::chunk_plots::{DecoderPoint, RefinePoint, RunSeries};
use ttt_ui::comparison::CompareMode;
use ttt_ui::stream_controls::{Decoder, StreamAction, StreamStatus};

use ttt_process::models::ModelChoice;
use ttt_process::GeometryChoice;
use ttt_process::{
    CompositeSummary, RefineRequest, RefineStart, StreamClient, StreamCommand, StreamMsg, StreamOutcome, StreamScene,
};

pub(crate) use replies::Textures;

use crate::novel_view::NovelViewState;
use crate::worker::WorkerMsg;

/// What the app should do after a worker message.
pub(crate) enum WorkbenchEvent {
    /// Opening progress of the image set: stage and fraction.
    Progress { input: PathBuf, stage: &'static str, fraction: f32 },
    /// The image set is prepared and ready to stream.
    Opened(PathBuf),
    /// The image set could not be opened.
    OpenFailed { input: PathBuf, error: String },
    /// New Gaussians to show (original world frame); `frame` when the viewport should frame them.
    Scene { scene: GaussianSet, frame: bool },
    /// The triplane field read from the fast weights (original world frame), with what it is.
    Field { field: PlacedField, label: String },
    /// An error to show.
    Error(String),
}

/// Refine's default steps and image size: what fits about two minutes on two
/// CPU cores at that size from the streamed Gaussians; from the sparse points
/// with their fill about seven (18.8 dB held out on the figurine; docs/benchmarks.md,
/// refine against wall time).
pub const DEFAULT_REFINE_STEPS: usize = 600;
/// See `DEFAULT_REFINE_STEPS`.
pub const DEFAULT_REFINE_MAX_SIZE: u32 = 512;

/// The workbench.
pub struct Workbench {
    /// The worker of the open set and the run ids that count.
    client: StreamClient<WorkerMsg>,
    /// The opened set, once prepared.
    pub(crate) scene: Option<Box<StreamScene>>,
    pub(crate) textures: Option<Textures>,
    pub settings: StreamSettings,
    pub(crate) lambda: f32,
    pub(crate) decoder: Decoder,
    pub(crate) chunks_per_second: f32,
    playing: bool,
    /// A chunk or refine is in flight.
    busy: bool,
    last_chunk: Option<Instant>,
    pub(crate) series: RunSeries,
    pub(crate) overlay: Option<RunSeries>,
    framed: bool,
    /// The selected thumbnail (inputs first, then held-out views).
    pub selected: Option<usize>,
    pub(crate) compare_mode: CompareMode,
    pub(crate) show_frusta: bool,
    pub refine_steps: usize,
    /// Longest image side a refine optimises at.
    pub refine_max_size: u32,
    pub(crate) refine_start: RefineStart,
    /// Refine progress (step, total) while one runs.
    pub refining: Option<(usize, usize)>,
    /// The novel-view decoder's requests and image.
    pub(crate) novel: NovelViewState,
    /// A triplane readout is on its way.
    triplane_pending: bool,
    cancel: Arc<AtomicBool>,
    pub(crate) model: ModelChoice,
    /// Press Play once the opened set is ready (`ttt-studio view DIR --play`).
    pub(crate) play_when_open: bool,
    /// The image set of the last open, kept when opening it failed (to retry with another model).
    last_input: Option<PathBuf>,
    /// An image set the app should reopen (the model changed).
    reopen: Option<PathBuf>,
    /// Stream composite views instead of the frames (the Inputs toggle).
    pub(crate) composite: bool,
    /// The geometry model that estimates cameras for folders without any.
    pub(crate) geometry: Option<GeometryChoice>,
    /// Which previews of the geometry model to show: depth (false) or points (true).
    pub(crate) show_point_maps: bool,
    /// Textures of the geometry model's depth and point previews.
    pub(crate) geometry_textures: Option<(Vec<egui::TextureHandle>, Vec<egui::TextureHandle>)>,
    /// What composing gave, with a texture per composite preview, while composites stream.
    pub(crate) composites: Option<(Box<CompositeSummary>, Vec<egui::TextureHandle>)>,
}

impl Workbench {
    /// An empty workbench; replies come through `tx`.
    pub fn new(tx: Sender<WorkerMsg>) -> Self {
        Self {
            client: StreamClient::new(tx),
            scene: None,
            textures: None,
            settings: StreamSettings::default(),
            lambda: 0.5,
            decoder: Decoder::Gaussian,
            chunks_per_second: 2.0,
            playing: false,
            busy: false,
            last_chunk: None,
            series: RunSeries::default(),
            overlay: None,
            framed: false,
            selected: None,
            compare_mode: CompareMode::SideBySide,
            show_frusta: true,
            refine_steps: DEFAULT_REFINE_STEPS,
            refine_max_size: DEFAULT_REFINE_MAX_SIZE,
            refine_start: RefineStart::Streamed,
            refining: None,
            novel: NovelViewState::default(),
            triplane_pending: false,
            cancel: Arc::new(AtomicBool::new(false)),
            model: ModelChoice::Bundled,
            play_when_open: false,
            last_input: None,
            reopen: None,
            composite: false,
            composites: None,
            geometry: None,
            show_point_maps: false,
            geometry_textures: None,
        }
    }

    /// Opens an image set for streaming with the chosen model (nothing is pushed until Play or Step).
    pub fn open(&mut self, input: PathBuf) {
        self.close();
        self.last_input = Some(input.clone());
        self.client.open(input, self.model.clone(), self.geometry.clone(), self.settings);
    }

    /// Closes the stream (a scene file was opened instead).
    pub fn close(&mut self) {
        self.last_input = None;
        self.cancel.store(true, Ordering::Relaxed);
        self.cancel = Arc::new(AtomicBool::new(false));
        self.client.close();
        self.scene = None;
        self.textures = None;
        self.series = RunSeries::default();
        self.overlay = None;
        self.playing = false;
        self.busy = false;
        self.refining = None;
        self.framed = false;
        self.selected = None;
        self.novel.clear();
        self.composites = None;
        self.geometry_textures = None;
        self.triplane_pending = false;
    }

    /// Chooses the geometry model for folders without cameras; the last set reopens with it.
    pub fn set_geometry(&mut self, geometry: Option<GeometryChoice>) {
        if geometry == self.geometry {
            return;
        }
        self.geometry = geometry;
        self.reopen = self.last_input.clone();
    }

    /// The geometry model for folders without cameras.
    pub fn geometry(&self) -> Option<&GeometryChoice> {
        self.geometry.as_ref()
    }

    /// The image set being streamed, if one is open.
    pub fn input(&self) -> Option<&std::path::Path> {
        self.scene.as_ref().map(|s| s.input.as_path())
    }

    /// The input views of the open set, in streaming order.
    pub fn scene_views(&self) -> &[ttt_datasets::prepare::PreparedView] {
        self.scene.as_ref().map_or(&[], |s| &s.prepared.inputs)
    }

    /// Where the run stands.
    pub fn status(&self) -> StreamStatus {
        StreamStatus {
            open: self.scene.is_some() && self.client.has_worker(),
            views_done: self.series.points.last().map_or(0, |c| c.views),
            total_views: self.scene.as_ref().map_or(0, |s| s.prepared.inputs.len()),
            busy: self.busy,
            playing: self.playing,
        }
    }

    /// True while a chunk or refine runs, or Play waits for the next chunk.
    pub fn is_active(&self) -> bool {
        self.busy || self.playing || self.refining.is_some() || self.triplane_pending
    }

    /// The chunks of the current run.
    pub fn series(&self) -> &RunSeries {
        &self.series
    }

    /// What composing the frames gave, while composite views stream.
    pub fn composite_summary(&self) -> Option<&CompositeSummary> {
        self.composites.as_ref().map(|(s, _)| s.as_ref())
    }

    /// The overlaid previous run, if any.
    pub fn overlay(&self) -> Option<&RunSeries> {
        self.overlay.as_ref()
    }

    /// Acts on the streaming panel's buttons and toggles.
    pub fn act(&mut self, action: StreamAction) {
        match action {
            StreamAction::Play => self.playing = true,
            StreamAction::Pause => self.playing = false,
            StreamAction::Step => self.step(),
            StreamAction::Reset | StreamAction::Restart => self.restart(),
            StreamAction::Inputs => self.set_inputs(),
            StreamAction::Apply => self.send(StreamCommand::Apply(self.settings)),
        }
    }

    /// Pushes the next chunk (when nothing is in flight).
    pub fn step(&mut self) {
        let s = self.status();
        if s.open && !s.busy && !s.finished() && self.refining.is_none() {
            self.busy = true;
            self.send(StreamCommand::Step);
        }
    }

    /// Starts the run over with the current settings; the old run becomes the overlay.
    pub fn restart(&mut self) {
        self.restart_state();
        self.client.restart(self.settings);
    }

    /// Starts the run over on the raw frames or on their composites (the Inputs toggle);
    /// the old run becomes the overlay. Composing runs on the worker (a few seconds the first time).
    pub fn set_inputs(&mut self) {
        self.restart_state();
        self.busy = true;
        self.client.set_inputs(self.settings, self.composite);
    }

    fn restart_state(&mut self) {
        self.cancel.store(true, Ordering::Relaxed);
        self.cancel = Arc::new(AtomicBool::new(false));
        let old = std::mem::take(&mut self.series);
        if !old.points.is_empty() {
            self.overlay = Some(old);
        }
        self.playing = false;
        self.busy = false;
        self.refining = None;
        self.novel.clear();
        self.triplane_pending = false;
    }

    /// Chooses the decoder the viewport, the held-out view and the plots show; the triplane
    /// is read from the fast weights as they are now (nothing is pushed again).
    pub fn set_decoder(&mut self, decoder: Decoder) {
        self.decoder = decoder;
        if decoder == Decoder::Triplane {
            self.read_triplane();
        }
    }

    /// The decoder shown.
    pub fn decoder(&self) -> Decoder {
        self.decoder
    }

    /// Views pushed when the triplane field on hand was read, if one was this run.
    pub fn triplane_views(&self) -> Option<usize> {
        self.series.triplane.last().map(|p| p.views)
    }

    /// Asks the worker for the triplane field of the views streamed so far, unless the one on
    /// hand is of them or the model has no triplane decoder.
    fn read_triplane(&mut self) {
        let has = self.scene.as_ref().is_some_and(|s| s.has_triplane);
        let views = self.status().views_done;
        if !has || views == 0 || self.triplane_pending || self.triplane_views() == Some(views) {
            return;
        }
        self.triplane_pending = true;
        self.send(StreamCommand::Triplane);
    }

    /// Refines for `refine_steps` steps from the chosen start (the Gaussians on screen by default).
    pub fn refine(&mut self) {
        let triplane = self.decoder == Decoder::Triplane;
        let nothing = (triplane || self.refine_start == RefineStart::Streamed) && self.series.points.is_empty();
        if nothing || self.scene.is_none() || self.busy || self.refining.is_some() {
            return;
        }
        self.playing = false;
        self.busy = true;
        self.refining = Some((0, self.refine_steps));
        self.series.refine_curve.clear();
        // A fresh flag: the last refine's Cancel must not stop this one at its first step.
        self.cancel = Arc::new(AtomicBool::new(false));
        self.send(StreamCommand::Refine(RefineRequest {
            steps: self.refine_steps,
            max_size: self.refine_max_size,
            start: self.refine_start,
            triplane,
            cancel: self.cancel.clone(),
        }));
    }

    /// Asks the worker for the novel view of `camera` when it is due (the decoder is on).
    pub(crate) fn request_novel_view(&mut self, camera: Camera) {
        if self.decoder != Decoder::NovelView || self.series.points.is_empty() || self.busy {
            return;
        }
        if let Some(camera) = self.novel.wanted(camera) {
            self.send(StreamCommand::NovelView { camera });
        }
    }

    /// Stops a running refine after its current step (the result so far is kept).
    pub fn cancel_refine(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    /// Play: pushes the next chunk when the last one is done and the speed allows.
    pub fn tick(&mut self) {
        if !self.playing || self.busy {
            return;
        }
        if self.status().finished() {
            self.playing = false;
            return;
        }
        let wait = Duration::from_secs_f32(1.0 / self.chunks_per_second.max(0.01));
        if self.last_chunk.is_none_or(|t| t.elapsed() >= wait) {
            self.step();
        }
    }

    /// How long the window may wait before polling the worker again: a tenth of a second
    /// during a refine (it only has a step count to show between snapshots, and every
    /// repaint redraws the viewport, which on a software adapter takes CPU from the
    /// refine), else the next chunk's tick, at least 15 ms.
    pub fn poll_interval(&self) -> Duration {
        if self.refining.is_some() {
            Duration::from_millis(100)
        } else {
            self.next_tick().max(Duration::from_millis(15))
        }
    }

    /// How long until Play wants the next chunk (for the repaint timer).
    pub fn next_tick(&self) -> Duration {
        let wait = Duration::from_secs_f32(1.0 / self.chunks_per_second.max(0.01));
        self.last_chunk.map_or(Duration::ZERO, |t| wait.saturating_sub(t.elapsed())).min(Duration::from_millis(30))
    }

    fn send(&mut self, cmd: StreamCommand) {
        if !self.client.send(cmd) {
            self.busy = false;
            self.playing = false;
        }
    }

    /// Chooses the model; the app then reopens the last image set with it
    /// (also after that set failed to open with the previous model).
    pub fn set_model(&mut self, model: ModelChoice) {
        if model == self.model {
            return;
        }
        self.model = model;
        self.reopen = self.last_input.clone();
    }

    /// The image set to reopen after a model change, once.
    pub(crate) fn take_reopen(&mut self) -> Option<PathBuf> {
        self.reopen.take()
    }

    /// Every view's camera (inputs, then held-out) in the original world frame.
    pub(crate) fn view_camera(&self, index: usize) -> Option<Camera> {
        let s = self.scene.as_ref()?;
        s.prepared.inputs.iter().chain(&s.prepared.tests).nth(index).map(|v| v.camera)
    }
}
