//! tttLRM's second decoder: the same fast weights read by learnable triplane
//! tokens instead of virtual views, decoded into a triplane radiance field
//! (`ttt_scene::triplane` fixes the field's layout and the renderer's
//! conventions). The official release has no triplane code; this is ours.
//!
//! Design:
//! - Tokens: three axis-aligned planes (XY, XZ, YZ) of `R x R` cells over the
//!   box `[-extent, extent]^3` of the normalised scene frame, cut into patches
//!   of `pt x pt` cells: `3 (R/pt)^2` tokens, each a learned embedding plus its
//!   plane's learned embedding, through the input LayerNorm like view tokens.
//! - The box: prepared scenes put the mean input camera at the origin and every
//!   input camera within `[-1, 1]` per axis (`SceneTransform::fit`), so with
//!   `extent` 1 an object seen from a ring of cameras sits inside the box.
//!   Content past the box (a room's walls, a forward-facing capture's
//!   background) lives in the planes' outer band, the shell: space beyond the
//!   box contracted into it (`ttt_scene::triplane`). The default shape, R 96
//!   in 12 x 12 tokens with a shell of 0.5, gives the box the middle 64 x 64
//!   cells (8 x 8 tokens) and the shell a ring two tokens wide. Fields
//!   without a shell (older checkpoints, no `triplane.shell` key) end at the
//!   box: their rays leave it onto the white background.
//! - Apply-only: the tokens read each block's final fast weights and never
//!   update them; in window attention each plane is one window; they pass the
//!   MLPs like view tokens. Because nothing crosses windows but the fast
//!   weights, running them after the input tokens, block by block with the
//!   final states, equals appending them to the sequence.
//! - Token decoder: LayerNorm + bias-free Linear to the token's `pt x pt x C`
//!   patch of features (laid out row, column, channel like the tokenizer),
//!   giving the three `R x R x C` planes; the field's MLP is a weight of the
//!   model, shared by every scene. A linear map of a `d`-wide token makes each
//!   patch's `pt pt C` features a point of a `d`-dimensional subspace (64 of
//!   2048 in the bundled shape), which blurs a patch's detail; the optional
//!   detail path adds a GELU MLP of the same normalised token (`D` hidden
//!   units) to the linear map's features. Its output layer starts at zero
//!   (`grow_detail`), so a model grown with it starts exactly where it was.
//!
//! Key names: `triplane.tokens` `[3 T, d]`, `triplane.plane_embed` `[3, d]`,
//! `triplane.decoder.0.weight` `[d]`, `triplane.decoder.1.weight`
//! `[pt pt C, d]`, `triplane.mlp.0.weight` `[H, C]`, `triplane.mlp.0.bias`
//! `[H]`, `triplane.mlp.2.weight` `[4, H]`, `triplane.mlp.2.bias` `[4]`,
//! `triplane.extent` `[1]`, `triplane.shell` `[1]` (optional: 0); the detail
//! path (optional, all three or none) `triplane.detail.0.weight` `[D, d]`,
//! `triplane.detail.0.bias` `[D]`, `triplane.detail.2.weight` `[pt pt C, D]`.
//! The sizes are read from the shapes.

use std::collections::HashMap;

use candle_core::{Device, Result, Tensor};
use ttt_scene::demo::SplitMix64;
use ttt_scene::triplane::TriplaneField;

use super::lact::LactState;
use super::layers::{layer_norm, linear};
use super::rays::ViewCamera;
use super::tttlrm::{TttLrm, TttOp};
use super::weights::{StateDict, WeightsError};

const LN_EPS: f64 = 1e-5;
/// Marks a model that has the triplane decoder.
pub const TOKENS_KEY: &str = "triplane.tokens";
/// The shell's width (absent: no shell).
pub const SHELL_KEY: &str = "triplane.shell";
/// The detail path's hidden layer (absent: no detail path).
pub const DETAIL_UP_KEY: &str = "triplane.detail.0.weight";
const DETAIL_UP_BIAS_KEY: &str = "triplane.detail.0.bias";
const DETAIL_DOWN_KEY: &str = "triplane.detail.2.weight";

/// The sizes of a triplane decoder.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriplaneShape {
    /// Cells per plane side, R.
    pub resolution: usize,
    /// Cells per token side, pt (R a multiple of it).
    pub patch: usize,
    /// Feature channels, C.
    pub channels: usize,
    /// The field MLP's hidden width, H.
    pub hidden: usize,
    /// Half the box side in the normalised frame.
    pub extent: f32,
    /// The contracted band of the planes beyond the box, in units of `extent` (0: none).
    pub shell: f32,
    /// The token decoder's detail path's hidden width, D (0: none).
    pub detail: usize,
}

impl Default for TriplaneShape {
    /// R 96 in 8 x 8 patches (3 x 144 tokens), 32 channels, 64 hidden units, the unit box,
    /// a shell of 0.5 (the box on the middle 64 x 64 cells) and a detail path of 128 units.
    fn default() -> Self {
        Self { resolution: 96, patch: 8, channels: 32, hidden: 64, extent: 1.0, shell: 0.5, detail: 128 }
    }
}

impl TriplaneShape {
    /// Tokens per plane.
    pub fn tokens_per_plane(&self) -> usize {
        (self.resolution / self.patch).pow(2)
    }
}

/// The triplane tokens, their decoder and the field MLP.
#[derive(Clone, Debug)]
pub struct TriplaneHead {
    pub shape: TriplaneShape,
    pub tokens: Tensor,
    pub plane_embed: Tensor,
    pub ln: Tensor,
    pub proj: Tensor,
    pub w1: Tensor,
    pub b1: Tensor,
    pub w2: Tensor,
    pub b2: Tensor,
    /// The detail path: hidden weight `[D, d]`, its bias `[D]`, output weight `[pt pt C, D]`.
    pub detail: Option<(Tensor, Tensor, Tensor)>,
}

impl TriplaneHead {
    /// The head from `sd` when it has one (shapes checked against each other), `None` otherwise.
    pub fn from_state_dict(sd: &StateDict, d: usize) -> std::result::Result<Option<Self>, WeightsError> {
        let Some(tokens) = sd.tensors().get(TOKENS_KEY) else { return Ok(None) };
        let bad =
            |why: String| WeightsError::Inconsistent { path: sd.path().into(), name: TOKENS_KEY.into(), detail: why };
        let per_plane = tokens.dims().first().copied().unwrap_or(0) / 3;
        let w1 = sd.tensors().get("triplane.mlp.0.weight").ok_or_else(|| bad("no triplane.mlp.0.weight".into()))?;
        let (hidden, channels) = match w1.dims() {
            [h, c] => (*h, *c),
            other => return Err(bad(format!("triplane.mlp.0.weight is {other:?}, expected [H, C]"))),
        };
        let proj_rows = sd.tensors().get("triplane.decoder.1.weight").map_or(0, |t| t.dims()[0]);
        let patch = ((proj_rows / channels.max(1)) as f64).sqrt().round() as usize;
        let side = (per_plane as f64).sqrt().round() as usize;
        if side * side != per_plane || patch * patch * channels != proj_rows || patch == 0 {
            return Err(bad(format!(
                "{per_plane} tokens a plane and a {proj_rows}-row decoder do not make square patches of {channels} channels"
            )));
        }
        let extent_t = sd.get("triplane.extent", &[1])?;
        let extent = extent_t.to_vec1::<f32>().map_err(|e| bad(e.to_string()))?[0];
        let shell = match sd.tensors().get(SHELL_KEY) {
            Some(_) => sd.get(SHELL_KEY, &[1])?.to_vec1::<f32>().map_err(|e| bad(e.to_string()))?[0],
            None => 0.0,
        };
        if !(0.0..=16.0).contains(&shell) {
            return Err(bad(format!("{SHELL_KEY} is {shell}, expected 0 to 16")));
        }
        let detail_hidden = sd.tensors().get(DETAIL_UP_KEY).map_or(0, |t| t.dims()[0]);
        let detail = match detail_hidden {
            0 => None,
            h => Some((
                sd.get(DETAIL_UP_KEY, &[h, d])?,
                sd.get(DETAIL_UP_BIAS_KEY, &[h])?,
                sd.get(DETAIL_DOWN_KEY, &[patch * patch * channels, h])?,
            )),
        };
        let shape =
            TriplaneShape { resolution: side * patch, patch, channels, hidden, extent, shell, detail: detail_hidden };
        Ok(Some(Self {
            detail,
            tokens: sd.get(TOKENS_KEY, &[3 * per_plane, d])?,
            plane_embed: sd.get("triplane.plane_embed", &[3, d])?,
            ln: sd.get("triplane.decoder.0.weight", &[d])?,
            proj: sd.get("triplane.decoder.1.weight", &[patch * patch * channels, d])?,
            w1: sd.get("triplane.mlp.0.weight", &[hidden, channels])?,
            b1: sd.get("triplane.mlp.0.bias", &[hidden])?,
            w2: sd.get("triplane.mlp.2.weight", &[4, hidden])?,
            b2: sd.get("triplane.mlp.2.bias", &[4])?,
            shape,
        }))
    }

    /// The token inputs `[3 T, d]`: embedding plus plane embedding (before the input LayerNorm).
    fn token_inputs(&self) -> Result<Tensor> {
        let t = self.shape.tokens_per_plane();
        let d = self.tokens.dim(1)?;
        let planes = self.plane_embed.unsqueeze(1)?.broadcast_as((3, t, d))?.reshape((3 * t, d))?;
        &self.tokens + planes
    }

    /// Output tokens `[3 T, d]` to the packed field vector (planes, then the MLP), tracked.
    pub fn decode(&self, out: &Tensor) -> Result<Tensor> {
        let TriplaneShape { resolution: r, patch: p, channels: c, .. } = self.shape;
        let g = r / p;
        let normed = layer_norm(out, &self.ln, LN_EPS)?;
        let mut feats = linear(&normed, &self.proj)?; // [3 g g, p p C]
        if let Some((up, bias, down)) = &self.detail {
            let hidden = linear(&normed, up)?.broadcast_add(bias)?.gelu()?; // [3 g g, D]
            feats = (feats + linear(&hidden, down)?)?;
        }
        // [3, g, g, p, p, C] -> [3, g, p, g, p, C] = [3, R, R, C]
        let planes = feats.reshape((3, g, g, p, p, c))?.permute((0, 1, 3, 2, 4, 5))?.reshape((3 * c * r * r,))?;
        Tensor::cat(
            &[
                &planes,
                &self.w1.flatten_all()?,
                &self.b1.flatten_all()?,
                &self.w2.flatten_all()?,
                &self.b2.flatten_all()?,
            ],
            0,
        )
    }

    /// A packed vector (from [`TriplaneHead::decode`]) as a field.
    pub fn field(&self, packed: &Tensor) -> Result<TriplaneField> {
        let s = self.shape;
        Ok(TriplaneField::from_packed(&packed.to_vec1::<f32>()?, s.resolution, s.channels, s.hidden, s.extent)
            .with_shell(s.shell))
    }
}

/// The error of a pass that asks a model without the decoder for a triplane.
pub(crate) fn missing_head() -> candle_core::Error {
    candle_core::Error::Msg(format!("this model has no triplane decoder (its weights lack {TOKENS_KEY})"))
}

impl TttLrm {
    /// The field of `images` `[v, 3, H, W]` seen from `cameras`: the input views through the
    /// blocks with `schedule`'s updates (no virtual views), then the triplane tokens read the
    /// final fast weights. The packed field `[P]`, tracked for training.
    pub fn forward_triplane(
        &self,
        images: &Tensor,
        cameras: &[ViewCamera],
        schedule: crate::config::Schedule,
    ) -> Result<Tensor> {
        if self.triplane.is_none() {
            return Err(missing_head());
        }
        let (v, _, h, w) = images.dims4()?;
        let p = self.config.patch;
        if h % p != 0 || w % p != 0 {
            candle_core::bail!("image size {h}x{w} is not a multiple of the patch size {p}");
        }
        let idx: Vec<usize> = (0..v).collect();
        let x = self.embed(&self.posed(images, cameras, &idx)?, &mut None)?;
        let n = (h / p) * (w / p);
        let mut ops = crate::tttlrm::schedule_ops(schedule, v * n, v * n, n, self.config.miniupdate_views);
        // The schedule's apply over virtual views has nothing to apply to here.
        ops.retain(|op| op.update || op.start < op.end);
        let mut states = self.initial_states()?;
        self.run_blocks(x, v, &mut states, &ops, &mut None)?;
        self.read_triplane(&states)
    }

    /// The triplane tokens through every block with `states` (each block's final fast
    /// weights, left unchanged), decoded: the packed field `[P]`, tracked for training.
    pub fn read_triplane(&self, states: &[LactState]) -> Result<Tensor> {
        let head = self.triplane.as_ref().ok_or_else(missing_head)?;
        let x = layer_norm(&head.token_inputs()?, &self.input_ln, LN_EPS)?;
        let n = x.dim(0)?;
        let ops = [TttOp { start: 0, end: n, update: false, apply: true }];
        let mut states = states.to_vec();
        let out = self.run_blocks(x, 3, &mut states, &ops, &mut None)?;
        head.decode(&out)
    }
}

/// Random weights for a triplane decoder of `shape` on a model of width `d` (tokens and
/// embeddings N(0, 0.02), decoder LayerNorm 1 and Linear N(0, 0.02), MLP He-initialised
/// first layer, small second layer, zero biases), from their own seeded stream.
pub fn random_triplane(d: usize, shape: TriplaneShape, seed: u64, device: &Device) -> Result<HashMap<String, Tensor>> {
    let mut rng = SplitMix64::new(seed ^ 0x5452_4950_4c41_4e45);
    let mut normal = |n: usize, std: f32| crate::random_init::normal(&mut rng, n, std);
    let TriplaneShape { patch: p, channels: c, hidden: h, detail, .. } = shape;
    let t = shape.tokens_per_plane();
    let mut out = HashMap::new();
    let mut put = |name: &str, data: Vec<f32>, dims: &[usize]| -> Result<()> {
        out.insert(name.to_string(), Tensor::from_vec(data, dims, device)?);
        Ok(())
    };
    put(TOKENS_KEY, normal(3 * t * d, 0.02), &[3 * t, d])?;
    put("triplane.plane_embed", normal(3 * d, 0.02), &[3, d])?;
    put("triplane.decoder.0.weight", vec![1.0; d], &[d])?;
    put("triplane.decoder.1.weight", normal(p * p * c * d, 0.02), &[p * p * c, d])?;
    put("triplane.mlp.0.weight", normal(h * c, (2.0 / c as f32).sqrt()), &[h, c])?;
    put("triplane.mlp.0.bias", vec![0.0; h], &[h])?;
    put("triplane.mlp.2.weight", normal(4 * h, 0.05), &[4, h])?;
    put("triplane.mlp.2.bias", vec![0.0; 4], &[4])?;
    put("triplane.extent", vec![shape.extent], &[1])?;
    put(SHELL_KEY, vec![shape.shell], &[1])?;
    if detail > 0 {
        out.extend(detail_path(d, p * p * c, detail, &mut normal, device)?);
    }
    Ok(out)
}

/// A detail path of `hidden` units from `d`-wide tokens to `rows` features: He-initialised
/// hidden layer, zero bias, zero output layer (it adds nothing until trained).
fn detail_path(
    d: usize,
    rows: usize,
    hidden: usize,
    normal: &mut impl FnMut(usize, f32) -> Vec<f32>,
    device: &Device,
) -> Result<HashMap<String, Tensor>> {
    Ok(HashMap::from([
        (
            DETAIL_UP_KEY.to_string(),
            Tensor::from_vec(normal(hidden * d, (2.0 / d as f32).sqrt()), (hidden, d), device)?,
        ),
        (DETAIL_UP_BIAS_KEY.to_string(), Tensor::zeros(hidden, candle_core::DType::F32, device)?),
        (DETAIL_DOWN_KEY.to_string(), Tensor::zeros((rows, hidden), candle_core::DType::F32, device)?),
    ]))
}

/// Adds a detail path of `hidden` units to a triplane decoder that has none (`tensors`
/// holds its weights), seeded by `seed`; its zero output layer leaves the decoded planes
/// unchanged. For fine-tuning a trained model into one with the path.
pub fn grow_detail(tensors: &mut HashMap<String, Tensor>, hidden: usize, seed: u64) -> Result<()> {
    let bad = |why: String| candle_core::Error::Msg(format!("cannot grow the triplane's detail path: {why}"));
    if tensors.contains_key(DETAIL_UP_KEY) {
        return Err(bad("it already has one".into()));
    }
    if hidden == 0 {
        return Err(bad("0 hidden units".into()));
    }
    let (d, rows) = match (tensors.get(TOKENS_KEY), tensors.get("triplane.decoder.1.weight")) {
        (Some(t), Some(p)) => (t.dims2()?.1, p.dims2()?.0),
        _ => return Err(bad("the model has no triplane decoder".into())),
    };
    let device = tensors[TOKENS_KEY].device().clone();
    let mut rng = SplitMix64::new(seed ^ 0x4445_5441_494c);
    let mut normal = |n: usize, std: f32| crate::random_init::normal(&mut rng, n, std);
    tensors.extend(detail_path(d, rows, hidden, &mut normal, &device)?);
    Ok(())
}

/// A triplane decoder without a shell (`tensors` holds its weights) grown by a ring of `ring`
/// tokens on every side of each plane, which become its shell (`2 ring / g` for a grid of `g`
/// tokens a side): the old tokens keep their cells, now the box's (their outputs still move,
/// as a plane's window attention now also sees the ring); each ring token starts as a copy of
/// the nearest old edge token. The decoder and the MLP are kept. For fine-tuning an older
/// model into one with a shell.
pub fn grow_shell(tensors: &mut HashMap<String, Tensor>, ring: usize) -> Result<()> {
    let bad = |why: String| candle_core::Error::Msg(format!("cannot grow the triplane's shell: {why}"));
    if tensors.get(SHELL_KEY).map(|t| t.to_vec1::<f32>()).transpose()?.is_some_and(|v| v[0] > 0.0) {
        return Err(bad("it already has one".into()));
    }
    let tokens = tensors.get(TOKENS_KEY).ok_or_else(|| bad(format!("no {TOKENS_KEY}")))?;
    let (n, d) = tokens.dims2()?;
    let g = ((n / 3) as f64).sqrt().round() as usize;
    if 3 * g * g != n || g == 0 {
        return Err(bad(format!("{n} tokens are not three square grids")));
    }
    let gn = g + 2 * ring;
    let rows = tokens.to_vec2::<f32>()?;
    let mut grown = Vec::with_capacity(3 * gn * gn);
    for plane in 0..3 {
        for y in 0..gn {
            for x in 0..gn {
                let (oy, ox) = (y.saturating_sub(ring).min(g - 1), x.saturating_sub(ring).min(g - 1));
                grown.push(rows[(plane * g + oy) * g + ox].clone());
            }
        }
    }
    let device = tokens.device().clone();
    tensors.insert(TOKENS_KEY.into(), Tensor::new(grown, &device)?.reshape((3 * gn * gn, d))?);
    tensors.insert(SHELL_KEY.into(), Tensor::new(&[2.0 * ring as f32 / g as f32], &device)?);
    Ok(())
}

#[cfg(test)]
mod tests;
