//! Small building blocks written with plain tensor ops (so autograd can pass
//! through them): bias-free LayerNorm, RMSNorm (one fused op each when gradients
//! flow, `grad_ops::norm`), SiLU and GELU (likewise, `grad_ops::activation`), linear, softplus.

use candle_core::{DType, Result, Tensor, D};

use crate::grad_ops::activation::Activation;
use crate::grad_ops::norm::{RowNorm, RowNormKind};

/// True when no gradient can flow through these tensors, so candle's fused
/// (parallel, but not differentiable) kernels are safe to use.
pub(crate) fn inference_only(ts: &[&Tensor]) -> bool {
    ts.iter().all(|t| !t.track_op())
}

/// True when a gradient flows through these float32 tensors: where the training path's
/// fused ops (`grad_ops`) replace the composed ones.
pub(crate) fn tracked_f32(ts: &[&Tensor]) -> bool {
    !inference_only(ts) && ts.iter().all(|t| t.dtype() == DType::F32)
}

/// LayerNorm over the last axis without bias: `(x - mean) / sqrt(var + eps) * w`.
pub fn layer_norm(x: &Tensor, w: &Tensor, eps: f64) -> Result<Tensor> {
    if inference_only(&[x, w]) {
        return candle_nn::ops::layer_norm(&x.contiguous()?, w, &w.zeros_like()?, eps as f32);
    }
    if tracked_f32(&[x, w]) {
        return RowNorm { kind: RowNormKind::Layer, eps: eps as f32 }.apply(x, w);
    }
    let mean = x.mean_keepdim(D::Minus1)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    xc.broadcast_div(&(var + eps)?.sqrt()?)?.broadcast_mul(w)
}

/// RMSNorm over the last axis: `x / sqrt(mean(x^2) + eps) * w`.
pub fn rms_norm(x: &Tensor, w: &Tensor, eps: f64) -> Result<Tensor> {
    if inference_only(&[x, w]) {
        return candle_nn::ops::rms_norm(&x.contiguous()?, w, eps as f32);
    }
    if tracked_f32(&[x, w]) {
        return RowNorm { kind: RowNormKind::Rms, eps: eps as f32 }.apply(x, w);
    }
    let ms = x.sqr()?.mean_keepdim(D::Minus1)?;
    x.broadcast_div(&(ms + eps)?.sqrt()?)?.broadcast_mul(w)
}

/// `x @ w^T` for a PyTorch-layout weight `[out, in]`; `x` is `[..., in]`.
/// Leading axes are folded into one GEMM (a batched matmul would copy the weight per batch).
pub fn linear(x: &Tensor, w: &Tensor) -> Result<Tensor> {
    let dims = x.dims();
    if dims.len() == 2 {
        // No reshapes: each is a graph node whose backward zero-fills and adds a buffer.
        if tracked_f32(&[x, w]) {
            return crate::grad_ops::linear::Linear::apply(x, w);
        }
        return x.matmul(&w.t()?);
    }
    let k = *dims.last().ok_or_else(|| candle_core::Error::Msg("linear of a scalar".into()))?;
    let rows = x.elem_count() / k.max(1);
    let y = x.reshape((rows, k))?.matmul(&w.t()?)?;
    let mut out = dims.to_vec();
    *out.last_mut().expect("rank >= 1") = w.dim(0)?;
    y.reshape(out)
}

/// softplus(x) = ln(1 + e^x), computed stably as max(x, 0) + ln(1 + e^-|x|).
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    let pos = x.relu()?;
    let tail = (x.abs()?.neg()?.exp()? + 1.0)?.log()?;
    pos + tail
}

/// SiLU, `x * sigmoid(x)`: one fused op (`grad_ops::activation`) when gradients flow in float32.
pub fn silu(x: &Tensor) -> Result<Tensor> {
    if tracked_f32(&[x]) {
        return Activation::Silu.apply(x);
    }
    x.silu()
}

/// GELU with the exact erf: one fused op (`grad_ops::activation`) when gradients flow in float32.
pub fn gelu_erf(x: &Tensor) -> Result<Tensor> {
    if tracked_f32(&[x]) {
        return Activation::GeluErf.apply(x);
    }
    x.gelu_erf()
}

/// Logistic sigmoid (candle's differentiable op).
pub fn sigmoid(x: &Tensor) -> Result<Tensor> {
    candle_nn::ops::sigmoid(x)
}

/// Rounds to bfloat16 and back (round to nearest even), for the bf16 emulation.
pub fn round_bf16(x: &Tensor) -> Result<Tensor> {
    x.to_dtype(DType::BF16)?.to_dtype(DType::F32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn softplus_matches_definition() {
        let x = Tensor::new(&[-30.0f32, -2.0, 0.0, 1.5, 30.0], &Device::Cpu).unwrap();
        let y: Vec<f32> = softplus(&x).unwrap().to_vec1().unwrap();
        for (xi, yi) in [-30.0f32, -2.0, 0.0, 1.5, 30.0].iter().zip(y) {
            let r = (1.0f64 + (*xi as f64).exp()).ln() as f32;
            assert!((yi - r).abs() <= 1e-6 * r.abs().max(1.0), "{xi}: {yi} vs {r}");
        }
    }

    #[test]
    fn fused_kernels_agree_and_gradients_still_flow() {
        let x = Tensor::randn(0f32, 2.0, (7, 33), &Device::Cpu).unwrap();
        let w = Tensor::randn(1f32, 0.1, 33, &Device::Cpu).unwrap();
        let xv = candle_core::Var::from_tensor(&x).unwrap();
        for (fused, slow) in [
            (layer_norm(&x, &w, 1e-5).unwrap(), layer_norm(xv.as_tensor(), &w, 1e-5).unwrap()),
            (rms_norm(&x, &w, 1e-5).unwrap(), rms_norm(xv.as_tensor(), &w, 1e-5).unwrap()),
        ] {
            let d = (fused - slow).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(d < 1e-5, "{d}");
        }
        // The differentiable path really carries gradients, attention included.
        // q_norm reaches the output only through the softmax.
        let q_norm = candle_core::Var::ones(4, candle_core::DType::F32, &Device::Cpu).unwrap();
        let attn = crate::attention::SelfAttention {
            to_qkv: Tensor::randn(0f32, 0.2, (3 * 8, 8), &Device::Cpu).unwrap(),
            c_proj: Tensor::randn(0f32, 0.2, (8, 8), &Device::Cpu).unwrap(),
            q_norm: q_norm.as_tensor().clone(),
            k_norm: Tensor::ones(4, candle_core::DType::F32, &Device::Cpu).unwrap(),
            head_dim: 4,
        };
        let xa = candle_core::Var::randn(0f32, 1.0, (10, 8), &Device::Cpu).unwrap();
        let ga = attn.forward(xa.as_tensor(), 2).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let gq = ga.get(q_norm.as_tensor()).expect("gradient reaches q_norm through the softmax");
        assert!(gq.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0);
        let y = layer_norm(xv.as_tensor(), &w, 1e-5).unwrap().sqr().unwrap().sum_all().unwrap();
        let g = y.backward().unwrap();
        assert!(g.get(xv.as_tensor()).is_some());
    }

    #[test]
    fn norms() {
        let x = Tensor::new(&[[1.0f32, 2.0, 3.0, 6.0]], &Device::Cpu).unwrap();
        let w = Tensor::new(&[1.0f32, 1.0, 2.0, 1.0], &Device::Cpu).unwrap();
        let ln: Vec<f32> = layer_norm(&x, &w, 0.0).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let m: f32 = 3.0;
        let sd = ((4.0 + 1.0 + 0.0 + 9.0) / 4.0f32).sqrt();
        assert!((ln[0] - (1.0 - m) / sd).abs() < 1e-6 && (ln[2] - 0.0).abs() < 1e-6);
        let rms: Vec<f32> = rms_norm(&x, &w, 0.0).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let r = ((1.0 + 4.0 + 9.0 + 36.0) / 4.0f32).sqrt();
        assert!((rms[3] - 6.0 / r).abs() < 1e-6 && (rms[2] - 6.0 / r).abs() < 1e-6);
    }
}
