//! Window self-attention: each view's tokens attend only to themselves,
//! with q/k RMSNorm per head (learned weight, eps = float32 epsilon).

use candle_core::{Result, Tensor};

use super::grad_ops::softmax::SoftmaxLastDim;
use super::grad_ops::window_attention::WindowAttention;
use super::layers::{linear, rms_norm, tracked_f32};

/// Weights of one self-attention sub-layer.
pub struct SelfAttention {
    pub to_qkv: Tensor,
    pub c_proj: Tensor,
    pub q_norm: Tensor,
    pub k_norm: Tensor,
    pub head_dim: usize,
}

/// torch's RMSNorm default eps (None): the float32 machine epsilon.
const QK_NORM_EPS: f64 = f32::EPSILON as f64;

impl SelfAttention {
    /// `x`: `[T, d]` (already layer-normed), `views` windows of `T / views` tokens -> `[T, d]`.
    pub fn forward(&self, x: &Tensor, views: usize) -> Result<Tensor> {
        // [T, 3d] laid out (q|k|v, head, head_dim)
        let qkv = linear(x, &self.to_qkv)?;
        let out = if tracked_f32(&[&qkv, &self.q_norm, &self.k_norm]) {
            let heads = x.dim(1)? / self.head_dim;
            let op = WindowAttention { views, heads, head_dim: self.head_dim, eps: QK_NORM_EPS as f32 };
            op.apply(&qkv, &self.q_norm, &self.k_norm)?
        } else {
            Self::attend_composed(&qkv, views, &self.q_norm, &self.k_norm, self.head_dim)?
        };
        linear(&out, &self.c_proj)
    }

    /// The attention between the two projections, op by op: `qkv` `[T, 3d]` -> `[T, d]`.
    pub(crate) fn attend_composed(
        qkv: &Tensor,
        views: usize,
        q_norm: &Tensor,
        k_norm: &Tensor,
        head_dim: usize,
    ) -> Result<Tensor> {
        let (t, c) = qkv.dims2()?;
        let (v, n, d) = (views, t / views.max(1), c / 3);
        let h = d / head_dim;
        // -> [3, v, h, N, hd]
        let qkv = qkv.reshape((v, n, 3, h, head_dim))?.permute((2, 0, 3, 1, 4))?;
        let q = rms_norm(&qkv.get(0)?.contiguous()?, q_norm, QK_NORM_EPS)?;
        let k = rms_norm(&qkv.get(1)?.contiguous()?, k_norm, QK_NORM_EPS)?;
        let val = qkv.get(2)?.contiguous()?;
        let scale = 1.0 / (head_dim as f64).sqrt();
        let scores = (q.matmul(&k.t()?)? * scale)?;
        // candle's fused softmax has no backward: with gradients, ours (`grad_ops::softmax`).
        let attn = if !scores.track_op() {
            candle_nn::ops::softmax_last_dim(&scores)?
        } else if tracked_f32(&[&scores]) {
            SoftmaxLastDim.apply(&scores)?
        } else {
            candle_nn::ops::softmax(&scores, candle_core::D::Minus1)?
        };
        // [v, h, N, hd] -> [v, N, h*hd]
        attn.matmul(&val)?.transpose(1, 2)?.reshape((t, d))
    }
}
