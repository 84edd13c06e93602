//! The tttLRM network: tokenizer, blocks of [window attention | LaCT | MLP],
//! and the Gaussian decoder, following the official release's layout.

use candle_core::{Device, Result, Tensor};
use rayon::prelude::*;

use super::attention::SelfAttention;
use super::config::{ModelConfig, Schedule};
use super::gaussian_head::{decode_gaussians, GaussianTensors};
use super::lact::{apply, FastWeights, LactLayer, LactState};
use super::layers::{gelu_erf, layer_norm, linear};
use super::novel_view::{ray_input, NovelViewHead};
use super::rays::{posed_input, ViewCamera};
use super::triplane::TriplaneHead;
use super::weights::{StateDict, WeightsError};

const LN_EPS: f64 = 1e-5;

/// One step of the fast-weight schedule over tokens `[start, end)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TttOp {
    pub start: usize,
    pub end: usize,
    pub update: bool,
    pub apply: bool,
}

/// The op list of a schedule, as the official `full_ttt_op` / `ar_ttt_op` build it.
pub fn schedule_ops(
    schedule: Schedule,
    input_tokens: usize,
    total_tokens: usize,
    tokens_per_view: usize,
    chunk_views: usize,
) -> Vec<TttOp> {
    match schedule {
        Schedule::Full => vec![
            TttOp { start: 0, end: input_tokens, update: true, apply: false },
            TttOp { start: 0, end: input_tokens, update: false, apply: true },
            TttOp { start: input_tokens, end: total_tokens, update: false, apply: true },
        ],
        Schedule::Ar => {
            let step = tokens_per_view * chunk_views.max(1);
            let mut ops: Vec<TttOp> = (0..input_tokens)
                .step_by(step)
                .map(|s| TttOp { start: s, end: (s + step).min(input_tokens), update: true, apply: false })
                .collect();
            ops.push(TttOp { start: 0, end: total_tokens, update: false, apply: true });
            ops
        }
    }
}

/// Receives named intermediate tensors (the fixtures' names) during a forward pass.
pub type Trace<'a> = Option<&'a mut dyn FnMut(&str, &Tensor)>;

pub(crate) fn record(trace: &mut Trace<'_>, name: &str, t: &Tensor) {
    if let Some(f) = trace.as_mut() {
        f(name, t);
    }
}

/// One transformer block.
pub struct Block {
    /// Pre-norm weights of the three sub-layers.
    pub ln: [Tensor; 3],
    pub attn: SelfAttention,
    pub lact: LactLayer,
    pub mlp_fc: Tensor,
    pub mlp_proj: Tensor,
}

impl Block {
    /// Runs the block on `x` `[T, d]` made of `views` windows, driving the
    /// fast weights in `state` through `ops` (token ranges relative to `x`).
    pub fn forward(
        &self,
        x: &Tensor,
        views: usize,
        state: &mut LactState,
        ops: &[TttOp],
        cfg: &ModelConfig,
        index: usize,
        trace: &mut Trace<'_>,
    ) -> Result<Tensor> {
        if x.dim(0)? == 0 {
            // A rank whose shard of this pass is empty: it still joins every update's sum,
            // through the same update code as the ranks with tokens (so the weights stay
            // bit-identical).
            return self.join_updates(x, state, ops, cfg);
        }
        if crate::fused::block::supported(self, state, x) {
            return crate::fused::block::forward(self, x, views, state, ops, cfg, index, trace);
        }
        let h = layer_norm(x, &self.ln[0], LN_EPS)?;
        let attn = self.attn.forward(&h, views)?;
        record(trace, &format!("block.{index}.attn_out"), &attn);
        let x = (x + attn)?;

        let h = layer_norm(&x, &self.ln[1], LN_EPS)?;
        let outs = self.fast_weight_ops(&h, state, ops, cfg, index, trace)?;
        if index == 0 {
            record(trace, "block.0.lact_w0_final", &state.weights.w0);
            record(trace, "block.0.lact_w1_final", &state.weights.w1);
            record(trace, "block.0.lact_w2_final", &state.weights.w2);
        }
        let lact = self.lact.output(&Tensor::cat(&outs, 1)?)?;
        record(trace, &format!("block.{index}.lact_out"), &lact);
        let x = (x + lact)?;

        let h = layer_norm(&x, &self.ln[2], LN_EPS)?;
        let mlp = linear(&gelu_erf(&linear(&h, &self.mlp_fc)?)?, &self.mlp_proj)?;
        record(trace, &format!("block.{index}.mlp_out"), &mlp);
        let x = (x + mlp)?;
        record(trace, &format!("block.{index}.out"), &x);
        Ok(x)
    }

    /// The LaCT sub-layer's updates and applies of `ops` on `h` (layer-normed): the outputs of
    /// the applies, in order. With gradients, on the packed projection (`grad_ops::lact`).
    fn fast_weight_ops(
        &self,
        h: &Tensor,
        state: &mut LactState,
        ops: &[TttOp],
        cfg: &ModelConfig,
        index: usize,
        trace: &mut Trace<'_>,
    ) -> Result<Vec<Tensor>> {
        let mut outs = Vec::new();
        if let Some(p) = self.lact.packed_inputs(h)? {
            record(trace, &format!("block.{index}.lact_lr_fc_out"), &p.lr_fc_out);
            for op in ops {
                let len = op.end - op.start;
                if op.update {
                    state.update_packed(&p.tokens, op.start, len, cfg.muon_steps, cfg.ns_precision)?;
                }
                if op.apply {
                    outs.push(crate::grad_ops::lact::apply_packed(&state.weights, &p.tokens, op.start, len)?);
                }
            }
            return Ok(outs);
        }
        let inp = self.lact.inputs(h)?;
        record(trace, &format!("block.{index}.lact_lr_fc_out"), &inp.lr_fc_out);
        for op in ops {
            let len = op.end - op.start;
            if op.update {
                let lr = [0, 1, 2].map(|j| inp.lr[j].narrow(1, op.start, len));
                let [l0, l1, l2] = lr;
                state.update(
                    &inp.k.narrow(1, op.start, len)?,
                    &inp.v.narrow(1, op.start, len)?,
                    [&l0?, &l1?, &l2?],
                    cfg.muon_steps,
                    cfg.ns_precision,
                )?;
            }
            if op.apply {
                outs.push(apply(&state.weights, &inp.q.narrow(1, op.start, len)?)?);
            }
        }
        Ok(outs)
    }

    /// The updates of `ops` with no tokens of this rank's (`x` is `[0, d]`).
    fn join_updates(&self, x: &Tensor, state: &mut LactState, ops: &[TttOp], cfg: &ModelConfig) -> Result<Tensor> {
        let fused = crate::fused::block::supported(self, state, x);
        let (nh, hd) = (self.lact.heads(), self.lact.head_dim);
        let d = x.dim(1)?;
        for _ in ops.iter().filter(|op| op.update) {
            if fused {
                let dims = crate::fused::lact::LactDims { t: 0, d, nh, hd, dh: self.lact.initial.w0.dim(2)? };
                let (steps, ns, fw) = (cfg.muon_steps, cfg.ns_precision, cfg.fast_weight_precision);
                crate::fused::lact::update(state, &[], &[], dims, 0, 0, steps, ns, fw)?;
            } else {
                let empty = Tensor::zeros((nh, 0, hd), x.dtype(), x.device())?;
                let lr = Tensor::zeros((nh, 0, 1), x.dtype(), x.device())?;
                state.update(&empty, &empty, [&lr, &lr, &lr], cfg.muon_steps, cfg.ns_precision)?;
            }
        }
        Ok(x.clone())
    }
}

/// Views to reconstruct from: images and cameras, plus the virtual (query) views.
pub struct SceneViews<'a> {
    /// Input images `[v, 3, H, W]` in [0, 1].
    pub images: &'a Tensor,
    pub cameras: &'a [ViewCamera],
    pub virtual_cameras: &'a [ViewCamera],
    /// Which input image each virtual view carries.
    pub virtual_indices: &'a [usize],
}

/// The tttLRM model with its weights.
pub struct TttLrm {
    pub config: ModelConfig,
    pub tokenizer: Tensor,
    pub input_ln: Tensor,
    pub blocks: Vec<Block>,
    pub decoder_ln: Tensor,
    pub decoder: Tensor,
    /// The direct novel-view head (TTT-LVSM pretraining), when the weights have one.
    pub novel_view: Option<NovelViewHead>,
    /// The triplane decoder, when the weights have one.
    pub triplane: Option<TriplaneHead>,
    pub device: Device,
}

/// What one pass returns: the virtual views' Gaussians and the novel views' images.
pub struct ViewOutputs {
    /// `None` when the pass had novel views and no virtual views.
    pub gaussians: Option<GaussianTensors>,
    /// `[n, H, W, 3]` in [0, 1], one per novel camera; `None` when none were asked for.
    pub novel_views: Option<Tensor>,
}

impl TttLrm {
    /// Builds the model from a state dict with the official key names, checking every shape.
    pub fn from_state_dict(
        config: ModelConfig,
        sd: &StateDict,
        device: &Device,
    ) -> std::result::Result<Self, WeightsError> {
        let c = &config;
        let (d, p) = (c.d, c.patch);
        let (nh, hd, dh) = (c.lact_heads(), c.lact_head_dim, c.lact_hidden());
        let blocks = (0..c.n_layer)
            .map(|i| {
                let k = |s: &str| format!("blocks.{i}.module_list.{s}");
                Ok(Block {
                    ln: [
                        sd.get(&k("0.ln.weight"), &[d])?,
                        sd.get(&k("1.ln.weight"), &[d])?,
                        sd.get(&k("2.ln.weight"), &[d])?,
                    ],
                    attn: SelfAttention {
                        to_qkv: sd.get(&k("0.f.to_qkv.weight"), &[3 * d, d])?,
                        c_proj: sd.get(&k("0.f.c_proj.weight"), &[d, d])?,
                        q_norm: sd.get(&k("0.f.q_norm.weight"), &[c.attn_head_dim])?,
                        k_norm: sd.get(&k("0.f.k_norm.weight"), &[c.attn_head_dim])?,
                        head_dim: c.attn_head_dim,
                    },
                    lact: LactLayer {
                        initial: FastWeights {
                            w0: sd.get(&k("1.f.w0"), &[nh, hd, dh])?,
                            w1: sd.get(&k("1.f.w1"), &[nh, dh, hd])?,
                            w2: sd.get(&k("1.f.w2"), &[nh, hd, dh])?,
                        },
                        to_qkv: sd.get(&k("1.f.to_qkv.weight"), &[3 * d, d])?,
                        c_proj: sd.get(&k("1.f.c_proj.weight"), &[d, d])?,
                        lr_fc: sd.get(&k("1.f.lr_fc.weight"), &[3 * nh, d])?,
                        lr_fc_bias: sd.get(&k("1.f.lr_fc.bias"), &[3 * nh])?,
                        o_norm: sd.get(&k("1.f.o_norm.weight"), &[d])?,
                        head_dim: hd,
                        base_lr: c.base_lr,
                    },
                    mlp_fc: sd.get(&k("2.f.c_fc.weight"), &[c.mlp_inter_multi * d, d])?,
                    mlp_proj: sd.get(&k("2.f.c_proj.weight"), &[d, c.mlp_inter_multi * d])?,
                })
            })
            .collect::<std::result::Result<Vec<_>, WeightsError>>()?;
        Ok(Self {
            tokenizer: sd.get("tokenizer.1.weight", &[d, 12 * p * p])?,
            input_ln: sd.get("input_layernorm.weight", &[d])?,
            decoder_ln: sd.get("decoder.0.weight", &[d])?,
            decoder: sd.get("decoder.1.weight", &[c.gaussian_channels() * p * p, d])?,
            novel_view: NovelViewHead::from_state_dict(sd, d, p)?,
            triplane: TriplaneHead::from_state_dict(sd, d)?,
            blocks,
            config,
            device: device.clone(),
        })
    }

    /// A fresh fast-weight state per block (the learned initial weights).
    pub fn initial_states(&self) -> Result<Vec<LactState>> {
        self.blocks.iter().map(|b| LactState::new(b.lact.initial.clone(), self.config.elastic)).collect()
    }

    /// Posed inputs `[V, 12, H, W]` for cameras and images `[n, 3, H, W]` picked by `image_of`.
    pub fn posed(&self, images: &Tensor, cameras: &[ViewCamera], image_of: &[usize]) -> Result<Tensor> {
        let (_, _, h, w) = images.dims4()?;
        // One view per rayon task: the rays are per-pixel scalar work (a training step makes 12 views).
        let views = cameras
            .par_iter()
            .zip(image_of)
            .map(|(cam, &i)| {
                let rgb: Vec<f32> = images.get(i)?.flatten_all()?.to_vec1()?;
                posed_input(cam, &rgb, h, w, &self.device)
            })
            .collect::<Result<Vec<_>>>()?;
        Tensor::stack(&views, 0)
    }

    /// Tokenizer: p x p patches of the posed input, flattened (row, col, channel),
    /// through a bias-free Linear. `[V, 12, H, W]` -> `[V, N, d]`.
    pub fn tokenize(&self, posed: &Tensor) -> Result<Tensor> {
        let (v, c, h, w) = posed.dims4()?;
        let p = self.config.patch;
        let patches = posed.reshape((v, c, h / p, p, w / p, p))?.permute((0, 2, 4, 3, 5, 1))?.reshape((
            v,
            (h / p) * (w / p),
            p * p * c,
        ))?;
        linear(&patches, &self.tokenizer)
    }

    /// Tokens of posed views after the input LayerNorm, `[V*N, d]`.
    pub fn embed(&self, posed: &Tensor, trace: &mut Trace<'_>) -> Result<Tensor> {
        let tokens = self.tokenize(posed)?;
        record(trace, "tokenizer_out", &tokens);
        let (v, n, d) = tokens.dims3()?;
        layer_norm(&tokens.reshape((v * n, d))?, &self.input_ln, LN_EPS)
    }

    /// Runs every block over `x` `[T, d]` (`views` windows) with the op list `ops`,
    /// starting each block from `states[i]` (updated in place).
    pub fn run_blocks(
        &self,
        mut x: Tensor,
        views: usize,
        states: &mut [LactState],
        ops: &[TttOp],
        trace: &mut Trace<'_>,
    ) -> Result<Tensor> {
        for (i, (block, state)) in self.blocks.iter().zip(states.iter_mut()).enumerate() {
            let _span = tracing::debug_span!("block", i).entered();
            x = block.forward(&x, views, state, ops, &self.config, i, trace)?;
        }
        Ok(x)
    }

    /// Decodes virtual-view tokens `[u*N, d]` into Gaussians along their cameras' rays.
    pub fn decode(
        &self,
        query: &Tensor,
        virtual_cameras: &[ViewCamera],
        height: usize,
        width: usize,
        trace: &mut Trace<'_>,
    ) -> Result<GaussianTensors> {
        let out = linear(&layer_norm(query, &self.decoder_ln, LN_EPS)?, &self.decoder)?;
        record(trace, "decoder_out", &out);
        decode_gaussians(&out, virtual_cameras, height, width, &self.config)
    }

    /// The whole forward pass with the schedule of `schedule` (the official `tttLRM.forward`).
    pub fn forward(
        &self,
        scene: &SceneViews<'_>,
        schedule: Schedule,
        trace: &mut Trace<'_>,
    ) -> Result<GaussianTensors> {
        match self.forward_views(scene, &[], schedule, trace)?.gaussians {
            Some(g) => Ok(g),
            None => candle_core::bail!("the forward pass decoded no Gaussians"),
        }
    }

    /// Posed tokens of novel views: their rays, no colour, after the input LayerNorm.
    pub fn embed_rays(&self, cameras: &[ViewCamera], height: usize, width: usize) -> Result<Tensor> {
        let views = cameras.iter().map(|c| ray_input(c, height, width, &self.device)).collect::<Result<Vec<_>>>()?;
        self.embed(&Tensor::stack(&views, 0)?, &mut None)
    }

    /// Decodes novel-view tokens `[n*N, d]` into images `[n, H, W, 3]`.
    pub fn decode_novel_views(&self, tokens: &Tensor, views: usize, height: usize, width: usize) -> Result<Tensor> {
        match &self.novel_view {
            Some(head) => head.decode(tokens, views, height, width),
            None => Err(super::novel_view::missing_head()),
        }
    }

    /// The forward pass with `novel_cameras` appended as apply-only ray tokens
    /// after the virtual views; they read the same final fast weights and are
    /// decoded by the novel-view head. Gaussians are decoded unless the pass has
    /// novel views and no virtual views (novel-view pretraining).
    pub fn forward_views(
        &self,
        scene: &SceneViews<'_>,
        novel_cameras: &[ViewCamera],
        schedule: Schedule,
        trace: &mut Trace<'_>,
    ) -> Result<ViewOutputs> {
        let _span = tracing::info_span!(
            "tttlrm_forward",
            views = scene.cameras.len(),
            virtual_views = scene.virtual_cameras.len(),
            novel_views = novel_cameras.len()
        )
        .entered();
        let (v, _, h, w) = scene.images.dims4()?;
        let u = scene.virtual_cameras.len();
        let nv = novel_cameras.len();
        let p = self.config.patch;
        if h % p != 0 || w % p != 0 {
            candle_core::bail!("image size {h}x{w} is not a multiple of the patch size {p}");
        }
        if nv > 0 && self.novel_view.is_none() {
            // Before the pass, not after it.
            return Err(super::novel_view::missing_head());
        }
        let mut image_of: Vec<usize> = (0..v).collect();
        image_of.extend_from_slice(scene.virtual_indices);
        let cameras: Vec<ViewCamera> = scene.cameras.iter().chain(scene.virtual_cameras).copied().collect();
        let posed = self.posed(scene.images, &cameras, &image_of)?;
        let mut x = self.embed(&posed, trace)?;
        record(trace, "tokens_ln", &x);
        if nv > 0 {
            x = Tensor::cat(&[&x, &self.embed_rays(novel_cameras, h, w)?], 0)?;
        }
        let n = (h / p) * (w / p);
        let ops = schedule_ops(schedule, v * n, (v + u + nv) * n, n, self.config.miniupdate_views);
        let mut states = self.initial_states()?;
        let x = self.run_blocks(x, v + u + nv, &mut states, &ops, trace)?;
        let gaussians = if u > 0 || nv == 0 {
            let query = x.narrow(0, v * n, u * n)?;
            record(trace, "query_tokens", &query);
            Some(self.decode(&query, scene.virtual_cameras, h, w, trace)?)
        } else {
            None
        };
        let novel_views =
            if nv > 0 { Some(self.decode_novel_views(&x.narrow(0, (v + u) * n, nv * n)?, nv, h, w)?) } else { None };
        Ok(ViewOutputs { gaussians, novel_views })
    }
}
