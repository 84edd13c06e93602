//! The aggregator: DINOv2 patch tokens of each frame behind a camera token and
//! register tokens (slot 0 for the sequence's first frame, slot 1 for the
//! others), then `depth` pairs of blocks: frame attention (within each frame)
//! and global attention (over the frames so far: block-causal in one pass, or
//! a frame at a time against the cache). Each pair's output is the frame and
//! global outputs side by side, `[S, P, 2E]`.

use candle_core::{Device, Result, Tensor};
use ttt_model::StateDict;

use crate::config::VggtConfig;
use crate::dino::DinoEmbed;
use crate::kv_cache::LayerCache;
use crate::layers::Block;
use crate::rope::{frame_positions, Rope};

/// The aggregator's weights.
#[derive(Clone, Debug)]
pub struct Aggregator {
    pub dino: DinoEmbed,
    camera_token: Tensor,
    register_token: Tensor,
    frame_blocks: Vec<Block>,
    global_blocks: Vec<Block>,
    config: VggtConfig,
}

/// The aggregator's per-layer outputs, `[S, P, 2E]` each.
pub struct AggregatorOutput {
    pub layers: Vec<Tensor>,
    /// Patch grid of the frames.
    pub grid: (usize, usize),
}

impl Aggregator {
    pub fn load(sd: &StateDict, c: &VggtConfig) -> crate::Result<Self> {
        let e = c.embed_dim;
        let block = |kind: &str, i: usize| {
            Block::load(sd, &format!("aggregator.{kind}_blocks.{i}"), e, c.num_heads, c.mlp_ratio, true, 1e-5)
        };
        Ok(Self {
            dino: DinoEmbed::load(sd, c)?,
            camera_token: sd.get("aggregator.camera_token", &[1, 2, 1, e])?,
            register_token: sd.get("aggregator.register_token", &[1, 2, c.num_register_tokens, e])?,
            frame_blocks: (0..c.depth).map(|i| block("frame", i)).collect::<crate::Result<_>>()?,
            global_blocks: (0..c.depth).map(|i| block("global", i)).collect::<crate::Result<_>>()?,
            config: c.clone(),
        })
    }

    /// The global blocks (their raw keys are what the official cache stores).
    pub fn global_block(&self, i: usize) -> &Block {
        &self.global_blocks[i]
    }

    /// RoPE tables of one frame for an `h x w` grid.
    pub fn rope(&self, h: usize, w: usize, device: &Device) -> Result<Rope> {
        let positions = frame_positions(self.config.patch_start(), h, w);
        Rope::new(&positions, self.config.head_dim(), self.config.rope_freq, device)
    }

    /// The aggregator's input tokens `[S, P, E]`: [camera, registers, patches];
    /// `first` says whether the first of these frames opens the sequence.
    pub fn tokens_in(&self, patches: &Tensor, first: bool) -> Result<Tensor> {
        let (s, _, e) = patches.dims3()?;
        let slot = |t: &Tensor, i: usize| t.narrow(1, i, 1)?.squeeze(1); // [1, n, E]
        let per_frame = |t: &Tensor| -> Result<Tensor> {
            let n = t.dim(2)?;
            let rest = slot(t, 1)?.broadcast_as((s, n, e))?;
            if first && s == 1 {
                slot(t, 0)
            } else if first {
                Tensor::cat(&[&slot(t, 0)?, &rest.narrow(0, 1, s - 1)?], 0)
            } else {
                Ok(rest)
            }
        };
        Tensor::cat(&[&per_frame(&self.camera_token)?, &per_frame(&self.register_token)?, patches], 1)
    }

    /// Every frame at once (the official `forward`): block-causal global attention.
    pub fn forward(&self, images: &Tensor) -> Result<AggregatorOutput> {
        let (s, _, hh, ww) = images.dims4()?;
        let p = self.config.patch_size;
        let (h, w) = (hh / p, ww / p);
        let mut x = self.tokens_in(&self.dino.forward(images)?, true)?;
        let tokens = x.dim(1)?;
        let e = self.config.embed_dim;
        let rope = self.rope(h, w, images.device())?;
        let global_rope = rope.repeat(s)?;
        let mask = block_causal_mask(s, tokens, images.device())?;
        let mut layers = Vec::with_capacity(self.config.depth);
        for (fb, gb) in self.frame_blocks.iter().zip(&self.global_blocks) {
            x = fb.forward(&x, Some(&rope), None)?;
            let frame_out = x.clone();
            x = gb
                .forward(&x.reshape((1, s * tokens, e))?, Some(&global_rope), Some(&mask))?
                .reshape((s, tokens, e))?;
            layers.push(Tensor::cat(&[&frame_out, &x], 2)?);
        }
        Ok(AggregatorOutput { layers, grid: (h, w) })
    }

    /// One new frame `[1, 3, H, W]` against the cache (the official `inference`), which it extends.
    pub fn step(&self, image: &Tensor, cache: &mut [LayerCache], frame: usize) -> Result<AggregatorOutput> {
        let (_, _, hh, ww) = image.dims4()?;
        let p = self.config.patch_size;
        let (h, w) = (hh / p, ww / p);
        let first = cache.first().is_none_or(|c| c.slots.is_empty());
        let mut x = self.tokens_in(&self.dino.forward(image)?, first)?;
        let rope = self.rope(h, w, image.device())?;
        let mut layers = Vec::with_capacity(self.config.depth);
        for ((fb, gb), layer_cache) in self.frame_blocks.iter().zip(&self.global_blocks).zip(cache.iter_mut()) {
            x = fb.forward(&x, Some(&rope), None)?;
            let frame_out = x.clone();
            let (out, new, relevance) = gb.forward_cached(&x, Some(&rope), &layer_cache.pairs())?;
            layer_cache.push_scored(new.k, new.v, frame, &relevance);
            x = out;
            layers.push(Tensor::cat(&[&frame_out, &x], 2)?);
        }
        Ok(AggregatorOutput { layers, grid: (h, w) })
    }
}

/// Additive mask `[S n, S n]`: 0 where the key's frame is at most the query's, -inf after.
pub fn block_causal_mask(frames: usize, per_frame: usize, device: &Device) -> Result<Tensor> {
    let n = frames * per_frame;
    let mut m = vec![0.0f32; n * n];
    for q in 0..n {
        for k in 0..n {
            if k / per_frame > q / per_frame {
                m[q * n + k] = f32::NEG_INFINITY;
            }
        }
    }
    Tensor::from_vec(m, (n, n), device)
}
