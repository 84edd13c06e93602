//! A streaming reconstruction of a prepared scene, driven one chunk at a time:
//! what the workbench's Play / Step run and what `reconstruct --merge` loops.
//!
//! The input views are pushed in their prepared order, `chunk` views at a
//! time, through a `StreamSession`; after each chunk the Gaussians are decoded
//! by the merge policy. Chunk size, merge policy and the selective update can
//! change between chunks; feed-forward (`streaming: false`) pushes every view
//! in one chunk, which in Causal mode is exactly the `full` schedule.

use std::ops::Range;
use std::sync::Arc;
use std::time::Instant;

use candle_core::Device;

use crate::reconstruct::PipelineError;
use image::Rgb32FImage;
use ttt_datasets::prepare::PreparedScene;
use ttt_model::config::Elastic;
use ttt_model::stream::StreamMode;
use ttt_model::{prune, MergePolicy, StreamSession, TttLrm, ViewCamera};
use ttt_scene::camera::Camera;
use ttt_scene::gaussians::GaussianSet;

use crate::inputs::{images_tensor, ModelInputs};

/// How a streaming run feeds the model; every field may change between chunks
/// except `streaming`, which restarts the run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamSettings {
    /// Views per chunk (K).
    pub chunk: usize,
    pub policy: MergePolicy,
    /// False: all views in one chunk (feed-forward).
    pub streaming: bool,
    /// The selective update's lambda (paper appendix); off when `None`.
    pub selective: Option<f32>,
}

impl Default for StreamSettings {
    fn default() -> Self {
        Self { chunk: 4, policy: MergePolicy::Regenerate, streaming: true, selective: None }
    }
}

/// What one chunk did. Held-out scores are filled in by whoever renders them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkStats {
    /// 1-based chunk number.
    pub chunk: usize,
    /// Input views pushed so far, of `total_views`.
    pub views: usize,
    pub total_views: usize,
    pub gaussians: usize,
    /// Seconds to update the fast weights and decode the Gaussians.
    pub latency_s: f64,
    /// Bytes of the fast-weight state (Fisher estimate and anchor included).
    pub state_bytes: usize,
    pub policy: MergePolicy,
    /// Mean held-out PSNR (dB) and SSIM, when there are held-out views.
    pub psnr: Option<f64>,
    pub ssim: Option<f64>,
    /// The same for the novel-view decoder, when the model has it.
    pub novel_psnr: Option<f64>,
    pub novel_ssim: Option<f64>,
    /// Image tokens through the model so far (views x patches per view).
    pub tokens: usize,
    /// What the frames those views stand for would have cost as raw frames (equal to
    /// `tokens` unless the inputs are composites).
    pub frame_tokens: usize,
}

/// One chunk's result.
#[derive(Clone, Debug)]
pub struct ChunkStep {
    pub stats: ChunkStats,
    /// The Gaussians after this chunk, pruned as configured, in the normalised frame.
    pub gaussians: GaussianSet,
}

/// A streaming run over one prepared scene.
pub struct StreamRun {
    model: Arc<TttLrm>,
    prepared: Arc<PreparedScene>,
    session: StreamSession,
    settings: StreamSettings,
    /// Opacity pruning (the config's) applied to each chunk's set, with its seed.
    prune: Option<u64>,
    next: usize,
    chunks: usize,
    /// Raw frames each input view stands for (composite tiles: a share of their composite's).
    frames_per_view: Option<Arc<Vec<f64>>>,
}

impl StreamRun {
    /// A run at the prepared scene's resolution; `prune` seeds the config's opacity pruning.
    pub fn new(
        model: Arc<TttLrm>,
        prepared: Arc<PreparedScene>,
        settings: StreamSettings,
        mode: StreamMode,
        prune: Option<u64>,
    ) -> Result<Self, PipelineError> {
        let first =
            prepared.inputs.first().ok_or_else(|| PipelineError::Options("the scene has no input views".into()))?;
        let (w, h) = first.rgb.dimensions();
        let mut session = StreamSession::new(model.clone(), h as usize, w as usize, settings.policy, mode)?;
        session.set_selective(elastic(&model, settings.selective))?;
        Ok(Self { model, prepared, session, settings, prune, next: 0, chunks: 0, frames_per_view: None })
    }

    /// Applies new settings from the next chunk on. Changing `streaming` needs a new run.
    pub fn apply(&mut self, settings: StreamSettings) -> Result<(), PipelineError> {
        if settings.streaming != self.settings.streaming {
            return Err(PipelineError::Options("switching between streaming and feed-forward restarts the run".into()));
        }
        if settings.chunk == 0 {
            return Err(PipelineError::Options("a chunk needs at least one view".into()));
        }
        self.session.set_policy(settings.policy);
        self.session.set_selective(elastic(&self.model, settings.selective))?;
        self.settings = settings;
        Ok(())
    }

    /// Says how many raw frames each input view stands for (composite inputs), for `frame_tokens`.
    pub fn set_frames_per_view(&mut self, frames: Option<Arc<Vec<f64>>>) {
        self.frames_per_view = frames;
    }

    /// Patches per input view at the model's patch size.
    fn tokens_per_view(&self) -> usize {
        let p = self.model.config.patch.max(1) as u32;
        let (w, h) = self.image_size();
        (w.div_ceil(p) * h.div_ceil(p)) as usize
    }

    /// The settings the next chunk uses.
    pub fn settings(&self) -> StreamSettings {
        self.settings
    }

    /// The scene being streamed.
    pub fn prepared(&self) -> &Arc<PreparedScene> {
        &self.prepared
    }

    /// Input views pushed so far.
    pub fn views_done(&self) -> usize {
        self.next
    }

    /// True once every input view is in.
    pub fn is_finished(&self) -> bool {
        self.next >= self.prepared.inputs.len()
    }

    /// The input views the next chunk pushes.
    fn next_range(&self) -> Range<usize> {
        let total = self.prepared.inputs.len();
        let k = if self.settings.streaming { self.settings.chunk.max(1) } else { total };
        self.next..(self.next + k).min(total)
    }

    /// The stats of this run with nothing new pushed (for results that are not chunks).
    pub fn empty_stats(&self) -> ChunkStats {
        ChunkStats {
            chunk: self.chunks,
            views: self.next,
            total_views: self.prepared.inputs.len(),
            gaussians: 0,
            latency_s: 0.0,
            state_bytes: self.session.state_bytes(),
            policy: self.settings.policy,
            psnr: None,
            ssim: None,
            novel_psnr: None,
            novel_ssim: None,
            tokens: self.next * self.tokens_per_view(),
            frame_tokens: match &self.frames_per_view {
                Some(f) => {
                    (f[..self.next.min(f.len())].iter().sum::<f64>() * self.tokens_per_view() as f64).round() as usize
                }
                None => self.next * self.tokens_per_view(),
            },
        }
    }

    /// Whether the model has the direct novel-view head (a third decoder).
    pub fn has_novel_view(&self) -> bool {
        self.model.novel_view.is_some()
    }

    /// The model's image size (width, height): novel views come out at it.
    /// The triplane decoder's field of the views streamed so far (the same fast weights,
    /// read by the triplane tokens), placed in the dataset's world; `None` for a model
    /// without the decoder.
    pub fn triplane(&self) -> Result<Option<ttt_scene::triplane::PlacedField>, PipelineError> {
        let Some(head) = self.model.triplane.as_ref() else { return Ok(None) };
        let field = head.field(&self.session.triplane()?)?;
        let t = &self.prepared.transform;
        Ok(Some(ttt_scene::triplane::PlacedField { field, frame: t.frame, scale: t.scale }))
    }

    pub fn image_size(&self) -> (u32, u32) {
        self.prepared.inputs.first().map_or((0, 0), |v| v.rgb.dimensions())
    }

    /// Renders `cameras` (original frame) straight from the fast weights with
    /// the novel-view head, each fitted to the model's image size first (see
    /// `fit_camera`); RGB images of that size in [0, 1].
    pub fn render_novel_views(&self, cameras: &[Camera]) -> Result<Vec<Rgb32FImage>, PipelineError> {
        if cameras.is_empty() {
            return Ok(Vec::new());
        }
        let (w, h) = self.image_size();
        let cams: Vec<ViewCamera> = cameras.iter().map(|c| self.prepared.view_camera(&fit_camera(c, w, h))).collect();
        let images = self.session.render_novel_views(&cams)?;
        (0..cams.len())
            .map(|i| {
                let data: Vec<f32> = images.get(i)?.flatten_all()?.to_vec1()?;
                Ok(Rgb32FImage::from_raw(w, h, data).expect("the head returns H x W x 3"))
            })
            .collect()
    }

    /// Mean held-out PSNR and SSIM of the novel-view decoder; `None` without the head or held-out views.
    pub fn score_novel_views(&self) -> Result<Option<(f64, f64)>, PipelineError> {
        let tests = &self.prepared.tests;
        if !self.has_novel_view() || tests.is_empty() {
            return Ok(None);
        }
        let cams: Vec<Camera> = tests.iter().map(|v| v.camera).collect();
        let renders = self.render_novel_views(&cams)?;
        let (mut psnr, mut ssim) = (0.0, 0.0);
        for (img, truth) in renders.iter().zip(tests) {
            let (w, h) = truth.rgb.dimensions();
            if img.dimensions() != (w, h) {
                return Err(PipelineError::Options("held-out views are not at the model's image size".into()));
            }
            psnr += ttt_scene::metrics::psnr(img.as_raw(), truth.rgb.as_raw());
            ssim += ttt_scene::metrics::ssim(img.as_raw(), truth.rgb.as_raw(), w as usize, h as usize);
        }
        let n = tests.len() as f64;
        Ok(Some((psnr / n, ssim / n)))
    }

    /// Pushes the next chunk and decodes; `None` when every view is in.
    pub fn step(&mut self) -> Result<Option<ChunkStep>, PipelineError> {
        if self.is_finished() {
            return Ok(None);
        }
        let range = self.next_range();
        let _span = tracing::info_span!("stream_chunk", start = range.start, end = range.end).entered();
        let start = Instant::now();
        let p = &self.prepared;
        let images = images_tensor(&p.inputs[range.clone()], &Device::Cpu)?;
        let cameras: Vec<ViewCamera> = p.inputs[range.clone()].iter().map(|v| p.view_camera(&v.camera)).collect();
        let report = self.session.push(&images, &cameras, &chunk_virtual_views(p, range.clone()))?;
        let decoded = match self.session.gaussians() {
            Some(g) => g.to_gaussian_set()?,
            None => GaussianSet::default(),
        };
        let gaussians = match self.prune {
            Some(seed) => {
                prune::prune_by_opacity(&decoded, self.model.config.prune_keep, self.model.config.prune_random, seed)
            }
            None => decoded,
        };
        self.next = range.end;
        self.chunks += 1;
        let mut stats = ChunkStats {
            gaussians: gaussians.len(),
            latency_s: start.elapsed().as_secs_f64(),
            state_bytes: report.state_bytes,
            ..self.empty_stats()
        };
        if let Some((psnr, ssim)) = self.score_novel_views()? {
            (stats.novel_psnr, stats.novel_ssim) = (Some(psnr), Some(ssim));
        }
        tracing::info!(
            chunk = stats.chunk,
            views = stats.views,
            gaussians = stats.gaussians,
            seconds = stats.latency_s,
            "chunk"
        );
        Ok(Some(ChunkStep { stats, gaussians }))
    }
}

/// `cam` at `width` x `height`: the same pose and vertical field of view, the
/// horizontal one following the new aspect, the principal point centred
/// (for held-out views prepared at that size it is the camera itself).
pub fn fit_camera(cam: &Camera, width: u32, height: u32) -> Camera {
    if (cam.width, cam.height) == (width, height) {
        return *cam;
    }
    let k = cam.intrinsics;
    let fy = k.fy * height as f32 / cam.height.max(1) as f32;
    let fx = fy * k.fx / k.fy;
    Camera {
        width,
        height,
        intrinsics: ttt_scene::camera::Intrinsics { fx, fy, cx: width as f32 / 2.0, cy: height as f32 / 2.0 },
        ..*cam
    }
}

/// The selective update's constants for `lambda`: the model config's Fisher and
/// anchor rates when it has them, else the paper's defaults (0.5, 0.8).
fn elastic(model: &TttLrm, lambda: Option<f32>) -> Option<Elastic> {
    let base = model.config.elastic.unwrap_or(Elastic { lambda: 0.0, fisher_alpha: 0.5, anchor_beta: 0.8 });
    lambda.filter(|l| *l > 0.0).map(|lambda| Elastic { lambda, ..base })
}

/// The virtual views carried by the inputs in `range`: camera and index within the chunk.
pub fn chunk_virtual_views(prepared: &PreparedScene, range: Range<usize>) -> Vec<(ViewCamera, usize)> {
    prepared
        .virtual_of
        .iter()
        .filter(|&&i| range.contains(&i))
        .map(|&i| (prepared.view_camera(&prepared.inputs[i].camera), i - range.start))
        .collect()
}
