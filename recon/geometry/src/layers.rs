//! The building blocks every part shares: linear, LayerNorm, the GELU MLP,
//! LayerScale, scaled dot-product attention and the pre-norm block.

use candle_core::{Result, Tensor, D};
use ttt_model::StateDict;

use crate::rope::Rope;

/// `y = x W^T + b`.
#[derive(Clone, Debug)]
pub struct Linear {
    w: Tensor,
    b: Option<Tensor>,
}

impl Linear {
    /// `{prefix}.weight` `[out, in]` and, with `bias`, `{prefix}.bias`.
    pub fn load(sd: &StateDict, prefix: &str, inp: usize, out: usize, bias: bool) -> crate::Result<Self> {
        let w = sd.get(&format!("{prefix}.weight"), &[out, inp])?;
        let b = if bias { Some(sd.get(&format!("{prefix}.bias"), &[out])?) } else { None };
        Ok(Self { w, b })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.broadcast_matmul(&self.w.t()?)?;
        match &self.b {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        }
    }
}

/// LayerNorm over the last dimension, affine or not.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    w: Tensor,
    b: Tensor,
    eps: f32,
}

impl LayerNorm {
    pub fn load(sd: &StateDict, prefix: &str, dim: usize, eps: f32) -> crate::Result<Self> {
        Ok(Self { w: sd.get(&format!("{prefix}.weight"), &[dim])?, b: sd.get(&format!("{prefix}.bias"), &[dim])?, eps })
    }

    /// Without affine parameters (the camera head's modulation norm).
    pub fn plain(dim: usize, eps: f32, device: &candle_core::Device) -> Result<Self> {
        Ok(Self {
            w: Tensor::ones(dim, candle_core::DType::F32, device)?,
            b: Tensor::zeros(dim, candle_core::DType::F32, device)?,
            eps,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        candle_nn::ops::layer_norm(&x.contiguous()?, &self.w, &self.b, self.eps)
    }
}

/// fc1 -> exact (erf) GELU -> fc2.
#[derive(Clone, Debug)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    pub fn load(sd: &StateDict, prefix: &str, dim: usize, hidden: usize) -> crate::Result<Self> {
        Ok(Self {
            fc1: Linear::load(sd, &format!("{prefix}.fc1"), dim, hidden, true)?,
            fc2: Linear::load(sd, &format!("{prefix}.fc2"), hidden, dim, true)?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&self.fc1.forward(x)?.gelu_erf()?)
    }
}

/// softmax(q k^T / sqrt(d) + mask) v; q `[B, H, N, d]`, k and v `[B, H, M, d]`, mask `[N, M]` additive.
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
    attention_weights(q, k, mask)?.matmul(&v.contiguous()?)
}

/// The attention weights softmax(q k^T / sqrt(d) + mask), `[B, H, N, M]`.
pub fn attention_weights(q: &Tensor, k: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
    let d = q.dim(D::Minus1)?;
    let scores = (q.contiguous()?.matmul(&k.t()?.contiguous()?)? / (d as f64).sqrt())?;
    let scores = match mask {
        Some(m) => scores.broadcast_add(m)?,
        None => scores,
    };
    candle_nn::ops::softmax_last_dim(&scores)
}

/// IncVGGT's relevance of every key (its eq. 3): the attention it received,
/// summed over heads and queries, `[M]`.
pub fn key_relevance(weights: &Tensor) -> Result<Vec<f32>> {
    let m = weights.dim(D::Minus1)?;
    weights.sum_keepdim(0)?.sum_keepdim(1)?.sum_keepdim(2)?.reshape(m)?.to_vec1()
}

/// Splits `[B, N, 3C]` qkv into q, k, v `[B, H, N, C/H]`.
pub fn split_heads(qkv: &Tensor, heads: usize) -> Result<(Tensor, Tensor, Tensor)> {
    let (b, n, c3) = qkv.dims3()?;
    let hd = c3 / 3 / heads;
    let qkv = qkv.reshape((b, n, 3, heads, hd))?.permute((2, 0, 3, 1, 4))?;
    Ok((qkv.get(0)?, qkv.get(1)?, qkv.get(2)?))
}

/// `[B, H, N, d]` back to `[B, N, H d]`.
pub fn merge_heads(x: &Tensor) -> Result<Tensor> {
    let (b, h, n, d) = x.dims4()?;
    x.transpose(1, 2)?.reshape((b, n, h * d))
}

/// A pre-norm transformer block: `x += ls1 attn(LN(x)); x += ls2 MLP(LN(x))`,
/// with optional QK-norm (LayerNorm over the head size, shared by the heads).
#[derive(Clone, Debug)]
pub struct Block {
    norm1: LayerNorm,
    qkv: Linear,
    q_norm: Option<LayerNorm>,
    k_norm: Option<LayerNorm>,
    proj: Linear,
    ls1: Tensor,
    norm2: LayerNorm,
    mlp: Mlp,
    ls2: Tensor,
    heads: usize,
}

/// The keys and values one block computed for its new tokens, for a cache.
pub struct NewKv {
    /// Keys after QK-norm and RoPE, `[1, H, N, d]`.
    pub k: Tensor,
    pub v: Tensor,
}

impl Block {
    /// Loads `{prefix}.*`; `eps` is the LayerNorm epsilon (1e-6 in DINOv2, 1e-5 elsewhere).
    pub fn load(
        sd: &StateDict,
        prefix: &str,
        dim: usize,
        heads: usize,
        mlp_ratio: f64,
        qk_norm: bool,
        eps: f32,
    ) -> crate::Result<Self> {
        let hd = dim / heads;
        let p = |s: &str| format!("{prefix}.{s}");
        Ok(Self {
            norm1: LayerNorm::load(sd, &p("norm1"), dim, eps)?,
            qkv: Linear::load(sd, &p("attn.qkv"), dim, 3 * dim, true)?,
            q_norm: if qk_norm { Some(LayerNorm::load(sd, &p("attn.q_norm"), hd, 1e-5)?) } else { None },
            k_norm: if qk_norm { Some(LayerNorm::load(sd, &p("attn.k_norm"), hd, 1e-5)?) } else { None },
            proj: Linear::load(sd, &p("attn.proj"), dim, dim, true)?,
            ls1: sd.get(&p("ls1.gamma"), &[dim])?,
            norm2: LayerNorm::load(sd, &p("norm2"), dim, eps)?,
            mlp: Mlp::load(sd, &p("mlp"), dim, (dim as f64 * mlp_ratio) as usize)?,
            ls2: sd.get(&p("ls2.gamma"), &[dim])?,
            heads,
        })
    }

    /// q, k, v of `x` `[B, N, C]` after QK-norm and RoPE.
    fn qkv(&self, x: &Tensor, rope: Option<&Rope>) -> Result<(Tensor, Tensor, Tensor)> {
        let (mut q, mut k, v) = split_heads(&self.qkv.forward(&self.norm1.forward(x)?)?, self.heads)?;
        if let (Some(qn), Some(kn)) = (&self.q_norm, &self.k_norm) {
            q = qn.forward(&q)?;
            k = kn.forward(&k)?;
        }
        if let Some(r) = rope {
            q = r.apply(&q)?;
            k = r.apply(&k)?;
        }
        Ok((q, k, v))
    }

    /// The raw keys (after the qkv projection, before QK-norm and RoPE), as the official cache stores them.
    pub fn raw_keys(&self, x: &Tensor) -> Result<Tensor> {
        let (_, k, _) = split_heads(&self.qkv.forward(&self.norm1.forward(x)?)?, self.heads)?;
        Ok(k)
    }

    /// QK-norm and RoPE applied to raw keys (to compare with the official cache).
    pub fn normed_keys(&self, k: &Tensor, rope: Option<&Rope>) -> Result<Tensor> {
        let mut k = match &self.k_norm {
            Some(kn) => kn.forward(k)?,
            None => k.clone(),
        };
        if let Some(r) = rope {
            k = r.apply(&k)?;
        }
        Ok(k)
    }

    fn finish(&self, x: &Tensor, attended: &Tensor) -> Result<Tensor> {
        let x = (x + self.proj.forward(&merge_heads(attended)?)?.broadcast_mul(&self.ls1)?)?;
        &x + self.mlp.forward(&self.norm2.forward(&x)?)?.broadcast_mul(&self.ls2)?
    }

    /// The block over `x` `[B, N, C]`, attention within it (with an additive mask `[N, N]`).
    pub fn forward(&self, x: &Tensor, rope: Option<&Rope>, mask: Option<&Tensor>) -> Result<Tensor> {
        let (q, k, v) = self.qkv(x, rope)?;
        self.finish(x, &attention(&q, &k, &v, mask)?)
    }

    /// The block over new tokens `x` `[1, N, C]` attending to `past` keys and
    /// values and to themselves; returns the output, the new keys/values to
    /// cache and every key's relevance (the past keys first, then the new ones).
    pub fn forward_cached(
        &self,
        x: &Tensor,
        rope: Option<&Rope>,
        past: &[(&Tensor, &Tensor)],
    ) -> Result<(Tensor, NewKv, Vec<f32>)> {
        let (q, k, v) = self.qkv(x, rope)?;
        let (ks, vs): (Vec<&Tensor>, Vec<&Tensor>) = past.iter().copied().chain([(&k, &v)]).unzip();
        let (all_k, all_v) = (Tensor::cat(&ks, 2)?, Tensor::cat(&vs, 2)?);
        let weights = attention_weights(&q, &all_k, None)?;
        let relevance = key_relevance(&weights)?;
        let out = self.finish(x, &weights.matmul(&all_v.contiguous()?)?)?;
        Ok((out, NewKv { k, v }, relevance))
    }
}
