//! Streaming reconstruction: views arrive in chunks; the fast weights of every
//! layer carry the scene; Gaussians can be decoded at any time.
//!
//! Two ways to feed a chunk through the layers:
//! - `StreamMode::Causal` (bounded): each chunk passes once through all blocks;
//!   in each block its tokens update that block's fast weights and are then
//!   read out with the new weights. The state is the fast weights only, of a
//!   fixed size however many views were pushed. With one chunk of all views
//!   this is exactly the `full` schedule.
//! - `StreamMode::Replay` (exact `ar`): the official `ar` schedule applies
//!   every input token with the *final* weights of each block, so block i+1's
//!   updates depend on block i's state after the last chunk; no fixed-size
//!   state can reproduce that for more than one block. Replay keeps the
//!   embedded input tokens (d floats per token, reported separately) and runs
//!   the `ar` schedule over them at decode time.

use std::sync::Arc;
use std::time::Instant;

use candle_core::{Result, Tensor};

use super::collective::Collective;
use super::gaussian_head::GaussianTensors;
use super::lact::LactState;
use super::rays::ViewCamera;
use super::tttlrm::{TttLrm, TttOp};

/// What the Gaussian set becomes after each chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MergePolicy {
    /// Decode all virtual views so far from the new state (corrects old errors).
    Regenerate,
    /// Decode only the new chunk's virtual views and append them (cheaper, worse).
    PredictMerge,
}

/// How chunks drive the fast weights; see the module docs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StreamMode {
    Causal,
    Replay,
}

/// What one `push` did.
#[derive(Clone, Debug)]
pub struct ChunkReport {
    pub chunk: usize,
    pub views_pushed: usize,
    pub gaussians: usize,
    /// Bytes of the fast-weight state of all layers.
    pub state_bytes: usize,
    /// Bytes of cached input tokens (Replay mode only).
    pub token_cache_bytes: usize,
    pub seconds: f64,
}

/// What a stream keeps besides its fast weights: bounded, a long stream's cost stays flat.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamBudget {
    /// Keep at most this many virtual views: k-means over their poses (centre and forward axis),
    /// the view nearest each centroid, so the kept ones cover the cameras seen so far.
    pub max_virtual_views: Option<usize>,
    /// Keep at most this many Gaussians, the most opaque.
    pub max_gaussians: Option<usize>,
}

impl StreamBudget {
    /// Nothing bounded (the paper's stream: virtual views and Gaussians grow with every chunk).
    pub const UNBOUNDED: StreamBudget = StreamBudget { max_virtual_views: None, max_gaussians: None };
}

/// A streaming reconstruction session over one model.
pub struct StreamSession {
    model: Arc<TttLrm>,
    height: usize,
    width: usize,
    policy: MergePolicy,
    mode: StreamMode,
    states: Vec<LactState>,
    /// Replay: embedded input tokens per chunk.
    input_tokens: Vec<Tensor>,
    /// Embedded virtual-view tokens `[N, d]`, one entry per kept virtual view, with its camera.
    virtual_tokens: Vec<(Tensor, ViewCamera)>,
    views_pushed: usize,
    chunks: usize,
    gaussians: Option<GaussianTensors>,
    budget: StreamBudget,
    /// The ranks each chunk's views are sharded over, when the stream is distributed.
    collective: Option<Arc<dyn Collective>>,
}

impl StreamSession {
    /// A session for images of `height` x `width`.
    pub fn new(model: Arc<TttLrm>, height: usize, width: usize, policy: MergePolicy, mode: StreamMode) -> Result<Self> {
        let p = model.config.patch;
        if !height.is_multiple_of(p) || !width.is_multiple_of(p) || height == 0 || width == 0 {
            candle_core::bail!("image size {height}x{width} is not a positive multiple of the patch size {p}");
        }
        let states = model.initial_states()?;
        Ok(Self {
            model,
            height,
            width,
            policy,
            mode,
            states,
            input_tokens: Vec::new(),
            virtual_tokens: Vec::new(),
            views_pushed: 0,
            chunks: 0,
            gaussians: None,
            budget: StreamBudget::UNBOUNDED,
            collective: None,
        })
    }

    /// Shards the stream over `collective`'s ranks: from now on each rank pushes its own
    /// share of every chunk (possibly no view) and its virtual views, every update sums
    /// over the ranks, and each rank's Gaussians are its own virtual views' (gathered by the
    /// caller, `collective::gather_gaussians`). Budgets would select per rank: keep them off.
    pub fn set_collective(&mut self, collective: Arc<dyn Collective>) {
        self.states.iter_mut().for_each(|s| s.collective = Some(collective.clone()));
        self.collective = Some(collective);
    }

    /// Bounds the virtual views and Gaussians kept from the next chunk on.
    pub fn set_budget(&mut self, budget: StreamBudget) {
        self.budget = budget;
    }

    /// Virtual views kept.
    pub fn virtual_views(&self) -> usize {
        self.virtual_tokens.len()
    }

    /// Bytes of everything the stream keeps: fast weights (with any selective-update state),
    /// the kept virtual-view tokens and the current Gaussians (f32 each).
    pub fn memory_bytes(&self) -> usize {
        let tokens: usize = self.virtual_tokens.iter().map(|(t, _)| 4 * t.elem_count()).sum();
        let gaussians = self.gaussians.as_ref().map_or(0, |g| {
            4 * [&g.xyz, &g.features, &g.scaling, &g.rotation, &g.opacity].iter().map(|t| t.elem_count()).sum::<usize>()
        });
        self.state_bytes() + self.token_cache_bytes() + tokens + gaussians
    }

    fn tokens_per_view(&self) -> usize {
        let p = self.model.config.patch;
        (self.height / p) * (self.width / p)
    }

    /// Changes the merge policy from the next chunk on: Regenerate then decodes
    /// every virtual view so far; Predict&Merge appends to the current set.
    pub fn set_policy(&mut self, policy: MergePolicy) {
        self.policy = policy;
    }

    /// The merge policy of the next chunk.
    pub fn policy(&self) -> MergePolicy {
        self.policy
    }

    /// Turns the selective update on, off, or changes its constants, for every
    /// block from the next chunk on (Causal mode; Replay rebuilds its states from
    /// the model's config at decode time).
    pub fn set_selective(&mut self, elastic: Option<super::config::Elastic>) -> Result<()> {
        self.states.iter_mut().try_for_each(|s| s.set_elastic(elastic))
    }

    /// Bytes of the fast-weight state (fixed for a model).
    pub fn state_bytes(&self) -> usize {
        self.states.iter().map(LactState::bytes).sum()
    }

    /// Bytes of cached input tokens (grows with the views in Replay mode; 0 in Causal mode).
    pub fn token_cache_bytes(&self) -> usize {
        self.input_tokens.iter().map(|t| 4 * t.elem_count()).sum()
    }

    /// The Gaussians after the last chunk, by the merge policy.
    pub fn gaussians(&self) -> Option<&GaussianTensors> {
        self.gaussians.as_ref()
    }

    /// The fast weights of block `layer` (Causal mode: after the last chunk).
    pub fn fast_weights(&self, layer: usize) -> Option<&super::lact::FastWeights> {
        self.states.get(layer).map(|s| &s.weights)
    }

    /// Views pushed so far.
    pub fn views_pushed(&self) -> usize {
        self.views_pushed
    }

    /// Pushes a chunk: images `[c, 3, H, W]` with their cameras, and the chunk's
    /// virtual views (camera, index of the chunk image it carries).
    pub fn push(
        &mut self,
        images: &Tensor,
        cameras: &[ViewCamera],
        virtual_views: &[(ViewCamera, usize)],
    ) -> Result<ChunkReport> {
        let start = Instant::now();
        let _span = tracing::info_span!("stream_push", views = cameras.len()).entered();
        let c = cameras.len();
        let sharded = self.collective.is_some();
        if (c == 0 && !sharded) || (c > 0 && images.dims4()?.0 != c) {
            candle_core::bail!("a chunk needs at least one view and one image per camera");
        }
        let m = &self.model;
        let idx: Vec<usize> = (0..c).collect();
        let x = if c == 0 {
            // This rank's share of the chunk is empty: it still joins the chunk's update.
            Tensor::zeros((0, m.config.d), candle_core::DType::F32, &m.device)?
        } else {
            m.embed(&m.posed(images, cameras, &idx)?, &mut None)?
        };
        match self.mode {
            StreamMode::Causal => {
                let n = x.dims2()?.0;
                let ops = [TttOp { start: 0, end: n, update: true, apply: true }];
                m.run_blocks(x, c, &mut self.states, &ops, &mut None)?;
            }
            StreamMode::Replay => self.input_tokens.push(x),
        }
        self.views_pushed += c;
        self.chunks += 1;
        let mut new_views = None;
        if !virtual_views.is_empty() {
            let vcams: Vec<ViewCamera> = virtual_views.iter().map(|v| v.0).collect();
            let vidx: Vec<usize> = virtual_views.iter().map(|v| v.1).collect();
            if let Some(bad) = vidx.iter().find(|&&i| i >= c) {
                candle_core::bail!("virtual view refers to image {bad} of a chunk of {c}");
            }
            let vt = m.embed(&m.posed(images, &vcams, &vidx)?, &mut None)?;
            let n = self.tokens_per_view();
            for (i, cam) in vcams.iter().enumerate() {
                self.virtual_tokens.push((vt.narrow(0, i * n, n)?, *cam));
            }
            new_views = Some((vt, vcams));
            self.keep_covering_views();
        }
        let decoded = match (self.policy, &self.gaussians, &new_views) {
            (MergePolicy::PredictMerge, Some(prev), Some((vt, cams))) => {
                Some(prev.concat(&self.decode_tokens(vt, cams)?)?)
            }
            (MergePolicy::PredictMerge, Some(prev), None) => {
                self.join_replay()?;
                Some(prev.clone())
            }
            (MergePolicy::PredictMerge, None, Some((vt, cams))) => Some(self.decode_tokens(vt, cams)?),
            (MergePolicy::PredictMerge, None, None) => {
                self.join_replay()?;
                None
            }
            (MergePolicy::Regenerate, _, _) => self.decode_all()?,
        };
        self.gaussians = match (decoded, self.budget.max_gaussians) {
            (Some(g), Some(max)) if g.len() > max => Some(crate::prune::most_opaque(&g, max)?),
            (g, _) => g,
        };
        Ok(ChunkReport {
            chunk: self.chunks,
            views_pushed: self.views_pushed,
            gaussians: self.gaussians.as_ref().map_or(0, GaussianTensors::len),
            state_bytes: self.state_bytes(),
            token_cache_bytes: self.token_cache_bytes(),
            seconds: start.elapsed().as_secs_f64(),
        })
    }

    /// Decodes every virtual view registered so far from the current state.
    pub fn decode_all(&self) -> Result<Option<GaussianTensors>> {
        if self.virtual_tokens.is_empty() {
            self.join_replay()?;
            return Ok(None);
        }
        let tokens: Vec<&Tensor> = self.virtual_tokens.iter().map(|v| &v.0).collect();
        let cams: Vec<ViewCamera> = self.virtual_tokens.iter().map(|v| v.1).collect();
        Ok(Some(self.decode_tokens(&Tensor::cat(&tokens, 0)?, &cams)?))
    }

    /// Drops virtual views past the budget, keeping the k-means representatives of their poses.
    fn keep_covering_views(&mut self) {
        let Some(max) = self.budget.max_virtual_views else { return };
        if self.virtual_tokens.len() <= max {
            return;
        }
        let poses: Vec<(glam::DVec3, glam::DVec3)> = self
            .virtual_tokens
            .iter()
            .map(|(_, c)| {
                let r = &c.c2w;
                let centre = glam::DVec3::new(r[0][3] as f64, r[1][3] as f64, r[2][3] as f64);
                let forward = glam::DVec3::new(r[0][2] as f64, r[1][2] as f64, r[2][2] as f64);
                (centre, forward)
            })
            .collect();
        let keep =
            ttt_scene::pose_selection::kmeans_select(&ttt_scene::pose_selection::pose_features_of(&poses), max, 0);
        let mut i = 0;
        self.virtual_tokens.retain(|_| {
            i += 1;
            keep.binary_search(&(i - 1)).is_ok()
        });
    }

    /// Decodes Gaussians for any virtual views (images `[n, 3, H, W]`, camera, image index).
    pub fn decode_views(&self, images: &Tensor, virtual_views: &[(ViewCamera, usize)]) -> Result<GaussianTensors> {
        let m = &self.model;
        let cams: Vec<ViewCamera> = virtual_views.iter().map(|v| v.0).collect();
        let idx: Vec<usize> = virtual_views.iter().map(|v| v.1).collect();
        let vt = m.embed(&m.posed(images, &cams, &idx)?, &mut None)?;
        self.decode_tokens(&vt, &cams)
    }

    /// Renders `cameras` straight from the fast weights with the novel-view head,
    /// at the session's image size: `[n, H, W, 3]` in [0, 1].
    pub fn render_novel_views(&self, cameras: &[ViewCamera]) -> Result<Tensor> {
        let m = &self.model;
        let tokens = m.embed_rays(cameras, self.height, self.width)?;
        let out = self.read_out(&tokens, cameras.len())?;
        m.decode_novel_views(&out, cameras.len(), self.height, self.width)
    }

    /// The triplane decoder's field from the current state: the packed field (the same fast
    /// weights the Gaussians are read from, queried by the triplane tokens instead).
    pub fn triplane(&self) -> Result<Tensor> {
        match self.mode {
            StreamMode::Causal => self.model.read_triplane(&self.states),
            StreamMode::Replay => {
                // The ar schedule over the cached chunks gives the final states.
                let m = &self.model;
                let (ops, start) = self.replay_ops(0)?;
                let mut states = m.initial_states()?;
                if !self.input_tokens.is_empty() {
                    let all: Vec<&Tensor> = self.input_tokens.iter().collect();
                    let n = self.tokens_per_view();
                    m.run_blocks(Tensor::cat(&all, 0)?, start / n, &mut states, &ops, &mut None)?;
                }
                m.read_triplane(&states)
            }
        }
    }

    /// Replay's op list: one update per cached chunk, then one apply over the cached tokens
    /// and `extra` more; with the number of cached tokens.
    fn replay_ops(&self, extra: usize) -> Result<(Vec<TttOp>, usize)> {
        let mut ops = Vec::new();
        let mut start = 0;
        for t in &self.input_tokens {
            let len = t.dims2()?.0;
            ops.push(TttOp { start, end: start + len, update: true, apply: false });
            start += len;
        }
        ops.push(TttOp { start: 0, end: start + extra, update: false, apply: true });
        Ok((ops, start))
    }

    /// A sharded replay stream with nothing to decode on this rank: the replayed updates are
    /// collectives, so the rank runs them with no virtual tokens.
    fn join_replay(&self) -> Result<()> {
        if self.collective.is_some() && self.mode == StreamMode::Replay {
            let none = Tensor::zeros((0, self.model.config.d), candle_core::DType::F32, &self.model.device)?;
            self.read_out(&none, 0)?;
        }
        Ok(())
    }

    fn decode_tokens(&self, vt: &Tensor, cams: &[ViewCamera]) -> Result<GaussianTensors> {
        let query = self.read_out(vt, cams.len())?;
        self.model.decode(&query, cams, self.height, self.width, &mut None)
    }

    /// Apply-only tokens of `u` views `[u*N, d]` through every block with the
    /// current state: the last block's output for them.
    fn read_out(&self, vt: &Tensor, u: usize) -> Result<Tensor> {
        let m = &self.model;
        let n = self.tokens_per_view();
        match self.mode {
            StreamMode::Causal => {
                let ops = [TttOp { start: 0, end: u * n, update: false, apply: true }];
                let mut states = self.states.clone();
                m.run_blocks(vt.clone(), u, &mut states, &ops, &mut None)
            }
            StreamMode::Replay => {
                // The ar schedule over the cached chunks, then one apply over everything.
                let (ops, start) = self.replay_ops(u * n)?;
                let total = start + u * n;
                let mut all: Vec<&Tensor> = self.input_tokens.iter().collect();
                all.push(vt);
                let mut states = m.initial_states()?;
                if let Some(c) = &self.collective {
                    states.iter_mut().for_each(|s| s.collective = Some(c.clone()));
                }
                let x = m.run_blocks(Tensor::cat(&all, 0)?, total / n, &mut states, &ops, &mut None)?;
                x.narrow(0, start, u * n)
            }
        }
    }
}
