//! The streaming worker's protocol: the commands the UI sends and the
//! messages it answers with, each tagged with its run.

use std::path::PathBuf;
use std::sync::Arc;

use ttt_datasets::prepare::PreparedScene;
use ttt_pipeline::streaming::{ChunkStats, StreamSettings};
use ttt_raster::Image;
use ttt_scene::triplane::PlacedField;
use ttt_scene::{Camera, GaussianSet};

use crate::composite::CompositeSummary;
use crate::geometry::GeometrySummary;
use crate::refine::{RefineRequest, RefineSnapshot};

/// What the UI asks of a streaming worker.
#[derive(Debug)]
pub enum StreamCommand {
    /// Push the next chunk.
    Step,
    /// Start over from the first view; the worker answers `Restarted` and later messages carry `run`.
    Restart { run: u64, settings: StreamSettings },
    /// New settings from the next chunk on (chunk size, merge policy, selective update).
    Apply(StreamSettings),
    /// Refine on the views streamed so far (see `crate::refine`).
    Refine(RefineRequest),
    /// Render this camera (original frame) with the novel-view head; answered by `NovelView`.
    NovelView { camera: Camera },
    /// Read the triplane decoder's field from the current fast weights and score it on the
    /// held-out views; answered by `Triplane`.
    Triplane,
    /// Start a new run on the raw frames or on their composites (built on first use);
    /// answered by `InputsChanged`, later messages carry `run`.
    SetInputs { run: u64, settings: StreamSettings, composite: bool },
}

/// The opened image set, for the thumbnail strip, frusta and comparisons.
#[derive(Clone, Debug)]
pub struct StreamScene {
    pub input: PathBuf,
    /// Inputs in streaming order, held-out views and virtual views (shared with the worker).
    pub prepared: Arc<PreparedScene>,
    /// The model config's selective-update lambda, if it has one.
    pub model_selective: Option<f32>,
    /// One line: model, views, format, held-out views and the dataset's warnings.
    pub summary: String,
    /// The model has the direct novel-view head (the "Novel view" decoder).
    pub has_novel_view: bool,
    /// The model has the triplane decoder.
    pub has_triplane: bool,
    /// The dataset has sparse points to refine from.
    pub has_points: bool,
    /// Set when the folder had no cameras and the geometry model estimated them.
    pub geometry: Option<Arc<GeometrySummary>>,
}

/// What a chunk (or a refine) produced.
#[derive(Debug)]
pub struct StreamOutcome {
    pub stats: ChunkStats,
    /// The Gaussians in the dataset's original world frame.
    pub scene: GaussianSet,
    /// Renders of the held-out views (white background, model resolution).
    pub renders: Vec<Image>,
    /// Set when this outcome is a refine.
    pub refined: Option<Refined>,
}

/// What a finished (or cancelled) Gaussian refine did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Refined {
    pub steps: usize,
    pub cancelled: bool,
    /// The image size its held-out scores (`StreamOutcome::stats`) are taken at: the refine's
    /// own, not the model's (the renders stay at the model's, beside the thumbnails).
    pub scored_at: ttt_scene::Resolution,
}

/// What reading the triplane decoder gave.
#[derive(Debug)]
pub struct TriplaneOutcome {
    /// The field, placed in the dataset's world.
    pub field: PlacedField,
    /// Views pushed when it was read.
    pub views: usize,
    /// Volume renders of the held-out views (64 samples on white, model resolution).
    pub renders: Vec<Image>,
    /// Mean held-out PSNR (dB) and SSIM, when there are held-out views.
    pub psnr: Option<f64>,
    pub ssim: Option<f64>,
    /// Seconds the readout and the renders took (a refine's: its optimisation so far).
    pub seconds: f64,
    /// Set when this is a refine's field: the steps done and whether the refine has ended.
    pub refine: Option<FieldRefineMark>,
}

/// Where a triplane refine stands when it sends a field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FieldRefineMark {
    pub steps: usize,
    pub finished: bool,
}

/// Everything a streaming worker tells its client; every message carries its run id.
#[derive(Debug)]
pub enum StreamMsg {
    /// Opening progress: stage and fraction 0..=1.
    Progress { run: u64, stage: &'static str, fraction: f32 },
    /// The set is open (views prepared, no chunk pushed yet).
    Opened { run: u64, scene: Box<StreamScene> },
    /// The set could not be opened; the worker has ended.
    OpenFailed { run: u64, input: PathBuf, error: String },
    /// A `Restart` was done: the stream is back at its first view.
    Restarted { run: u64 },
    /// A chunk was pushed, or a refine finished.
    Chunk { run: u64, outcome: Box<StreamOutcome> },
    /// Refine progress; a snapshot of the scene (original frame) and its scores every few steps.
    RefineProgress { run: u64, progress: Box<RefineSnapshot> },
    /// A novel view rendered for `camera` (the model's image size).
    NovelView { run: u64, camera: Camera, image: Image },
    /// The triplane field of the views streamed so far, its held-out renders and scores.
    Triplane { run: u64, outcome: Box<TriplaneOutcome> },
    /// A command failed; the stream stays open.
    Failed { run: u64, error: String },
    /// A `SetInputs` was done: the run streams these inputs from the first view; `composites`
    /// says what composing gave (`None` for the raw frames).
    InputsChanged { run: u64, scene: Box<StreamScene>, composites: Option<Box<CompositeSummary>> },
}

impl StreamMsg {
    /// The run this message belongs to.
    pub fn run(&self) -> u64 {
        match self {
            StreamMsg::Progress { run, .. }
            | StreamMsg::Opened { run, .. }
            | StreamMsg::OpenFailed { run, .. }
            | StreamMsg::Restarted { run }
            | StreamMsg::Chunk { run, .. }
            | StreamMsg::RefineProgress { run, .. }
            | StreamMsg::NovelView { run, .. }
            | StreamMsg::Triplane { run, .. }
            | StreamMsg::Failed { run, .. }
            | StreamMsg::InputsChanged { run, .. } => *run,
        }
    }

    /// True for the messages about opening the set (they belong to the worker, not to one run).
    pub fn is_about_opening(&self) -> bool {
        matches!(self, StreamMsg::Progress { .. } | StreamMsg::Opened { .. } | StreamMsg::OpenFailed { .. })
    }
}
