//! StreamVGGT end to end: the aggregator, the camera head and the DPT depth
//! and point heads, over a whole sequence at once (`StreamVggt::forward`) or
//! a frame at a time with the caches (`VggtStream::step`).

use std::path::Path;

use candle_core::{Device, Tensor};
use ttt_model::StateDict;

use crate::aggregator::Aggregator;
use crate::camera_head::CameraHead;
use crate::config::VggtConfig;
use crate::dpt::{DptHead, DptKind};
use crate::kv_cache::{CacheBudget, KvCache};
use crate::{GeometryError, Result};

/// The model.
#[derive(Clone, Debug)]
pub struct StreamVggt {
    pub config: VggtConfig,
    pub aggregator: Aggregator,
    pub camera_head: CameraHead,
    pub depth_head: DptHead,
    pub point_head: DptHead,
    device: Device,
}

/// What the model says about a run of frames.
#[derive(Debug)]
pub struct VggtOutput {
    /// The activated pose encoding after every camera-head pass, `[passes][S, 9]`; the last is the answer.
    pub pose_iterations: Vec<Tensor>,
    /// The aggregator's per-layer outputs `[S, P, 2E]` (what the DPT heads read).
    pub layers: Vec<Tensor>,
    /// Patch grid.
    pub grid: (usize, usize),
    /// Depth `[S, H, W, 1]` and its confidence `[S, H, W]`.
    pub depth: Tensor,
    pub depth_conf: Tensor,
    /// Points in the first camera's frame `[S, H, W, 3]` and their confidence `[S, H, W]`.
    pub world_points: Tensor,
    pub world_points_conf: Tensor,
}

impl VggtOutput {
    /// The final pose encodings `[S, 9]`.
    pub fn pose_enc(&self) -> &Tensor {
        self.pose_iterations.last().expect("at least one camera pass")
    }
}

impl StreamVggt {
    /// Builds the model from a state dict with the official key names.
    pub fn new(sd: &StateDict, config: VggtConfig, device: &Device) -> Result<Self> {
        config.check().map_err(|message| GeometryError::Config { path: sd.path().display().to_string(), message })?;
        Ok(Self {
            aggregator: Aggregator::load(sd, &config)?,
            camera_head: CameraHead::load(sd, &config, device)?,
            depth_head: DptHead::load(sd, &config, DptKind::Depth)?,
            point_head: DptHead::load(sd, &config, DptKind::Points)?,
            config,
            device: device.clone(),
        })
    }

    /// Loads a checkpoint (`.safetensors`, or the official `.pt`, never executing pickled code) and its config.
    pub fn load(weights: &Path, config: &Path, device: &Device) -> Result<Self> {
        let config = VggtConfig::from_file(config)?;
        Self::new(&StateDict::load(weights, device)?, config, device)
    }

    fn check_size(&self, images: &Tensor) -> Result<()> {
        let (_, _, h, w) = images.dims4()?;
        let p = self.config.patch_size;
        if h % p != 0 || w % p != 0 || h == 0 || w == 0 {
            return Err(GeometryError::ImageSize { height: h, width: w, patch: p });
        }
        Ok(())
    }

    /// Every frame `[S, 3, H, W]` (RGB in [0, 1]) at once, causally (the official `forward`).
    pub fn forward(&self, images: &Tensor) -> Result<VggtOutput> {
        self.check_size(images)?;
        let agg = self.aggregator.forward(images)?;
        let last = agg.layers.last().expect("depth >= 1");
        let camera_tokens = last.narrow(1, 0, 1)?.squeeze(1)?.unsqueeze(0)?; // [1, S, 2E]
        let passes = self.camera_head.forward(&camera_tokens)?;
        let pose_iterations = passes.into_iter().map(|p| p.squeeze(0)).collect::<candle_core::Result<_>>()?;
        self.with_maps(pose_iterations, agg.layers, agg.grid)
    }

    /// Adds the DPT heads' maps to the camera passes.
    fn with_maps(&self, pose_iterations: Vec<Tensor>, layers: Vec<Tensor>, grid: (usize, usize)) -> Result<VggtOutput> {
        let (depth, depth_conf) = self.depth_head.forward(&layers, grid)?;
        let (world_points, world_points_conf) = self.point_head.forward(&layers, grid)?;
        Ok(VggtOutput { pose_iterations, layers, grid, depth, depth_conf, world_points, world_points_conf })
    }

    /// A stream with empty caches that keeps every slot (StreamVGGT).
    pub fn stream(&self) -> VggtStream<'_> {
        self.stream_with(CacheBudget::FULL)
    }

    /// A stream whose caches `budget` bounds after every frame (IncVGGT's top-k, a window, or full).
    pub fn stream_with(&self, budget: CacheBudget) -> VggtStream<'_> {
        let cache = KvCache::new(self.config.depth, self.camera_head.trunk_depth());
        VggtStream { model: self, cache, frames: 0, budget }
    }

    /// The device the weights live on.
    pub fn device(&self) -> &Device {
        &self.device
    }
}

/// A frame-by-frame run (the official `inference`): every global layer and
/// camera-trunk block keeps its keys and values per frame.
pub struct VggtStream<'a> {
    model: &'a StreamVggt,
    pub cache: KvCache,
    frames: usize,
    budget: CacheBudget,
}

impl VggtStream<'_> {
    /// One frame `[1, 3, H, W]`; its outputs (`S` = 1).
    pub fn step(&mut self, image: &Tensor) -> Result<VggtOutput> {
        self.model.check_size(image)?;
        let frame = self.frames;
        let agg = self.model.aggregator.step(image, &mut self.cache.global, frame)?;
        let camera_token = agg.layers.last().expect("depth >= 1").narrow(1, 0, 1)?; // [1, 1, 2E]
        let passes = self.model.camera_head.step(&camera_token, &mut self.cache.camera, frame)?;
        self.frames += 1;
        // What the next frame may attend to, chosen by this step's attention.
        self.cache.prune(self.budget);
        let pose_iterations = passes.into_iter().map(|p| p.squeeze(0)).collect::<candle_core::Result<_>>()?;
        self.model.with_maps(pose_iterations, agg.layers, agg.grid)
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> usize {
        self.frames
    }
}
