//! One transformer block on flat buffers: window attention, LaCT, MLP, each
//! `x <- x + f(LN(x))`, recording the same named intermediates as the candle path.

use candle_core::{Result, Tensor};
use rayon::prelude::*;
use ttt_kernels::{act, copy_to, gemm, rows, Mat, MatMut, Threads};

use super::host;
use super::lact::{self as fused_lact, LactDims};
use crate::config::ModelConfig;
use crate::lact::LactState;
use crate::layers::inference_only;
use crate::tttlrm::{record, Block, Trace, TttOp};

const LN_EPS: f32 = 1e-5;
/// torch's RMSNorm default eps for the q/k norms: the float32 machine epsilon.
const QK_NORM_EPS: f32 = f32::EPSILON;

/// True when this block and state can run on the fused path: nothing tracks a gradient,
/// no selective update.
pub(crate) fn supported(block: &Block, state: &LactState, x: &Tensor) -> bool {
    let w = &state.weights;
    state.elastic.is_none()
        && inference_only(&[x, &w.w0, &w.w1, &w.w2, &block.ln[0], &block.ln[1], &block.ln[2]])
        && inference_only(&[&block.attn.to_qkv, &block.attn.c_proj, &block.attn.q_norm, &block.attn.k_norm])
        && inference_only(&[&block.lact.to_qkv, &block.lact.c_proj, &block.lact.lr_fc, &block.lact.lr_fc_bias])
        && inference_only(&[&block.lact.o_norm, &block.mlp_fc, &block.mlp_proj])
}

/// Records `block.{index}.{name}` from a flat buffer (a tensor is only made when tracing).
fn record_flat(trace: &mut Trace<'_>, index: usize, name: &str, v: &[f32], shape: (usize, usize)) -> Result<()> {
    if trace.is_some() {
        record(trace, &format!("block.{index}.{name}"), &Tensor::from_slice(v, shape, &candle_core::Device::Cpu)?);
    }
    Ok(())
}

/// `out = x @ w^T` for a PyTorch-layout weight `[out, in]`.
fn linear(x: &[f32], rows: usize, w: &Tensor, out: &mut [f32]) -> Result<()> {
    let (o, i) = w.dims2()?;
    let w = host(w)?;
    gemm(MatMut::new(out, rows, o), Mat::new(x, rows, i), Mat::new(w.slice(), o, i).t(), None, 1.0, Threads::Auto);
    Ok(())
}

/// The block's forward, as `Block::forward` computes it.
pub(crate) fn forward(
    block: &Block,
    x: &Tensor,
    views: usize,
    state: &mut LactState,
    ops: &[TttOp],
    cfg: &ModelConfig,
    index: usize,
    trace: &mut Trace<'_>,
) -> Result<Tensor> {
    let (t, d) = x.dims2()?;
    let dev = x.device().clone();
    let mut rec = |name: &str, v: &[f32], shape: (usize, usize)| record_flat(trace, index, name, v, shape);
    let mut xs = host(x)?.slice().to_vec();
    let mut h = vec![0f32; t * d];
    let mut tmp = vec![0f32; t * d];

    // Window attention.
    rows::layer_norm(&xs, host(&block.ln[0])?.slice(), LN_EPS, &mut h);
    let mut qkv = vec![0f32; t * 3 * d];
    linear(&h, t, &block.attn.to_qkv, &mut qkv)?;
    window_attention(block, &qkv, views, t, d, &mut h)?;
    linear(&h, t, &block.attn.c_proj, &mut tmp)?;
    rec("attn_out", &tmp, (t, d))?;
    act::add_assign(&mut xs, &tmp);

    // LaCT.
    let lact = &block.lact;
    let (nh, hd) = (lact.heads(), lact.head_dim);
    let dims = LactDims { t, d, nh, hd, dh: lact.initial.w0.dim(2)? };
    rows::layer_norm(&xs, host(&block.ln[1])?.slice(), LN_EPS, &mut h);
    linear(&h, t, &lact.to_qkv, &mut qkv)?;
    act::silu(&mut qkv);
    for head in 0..nh {
        rows::l2_normalize_segments(&mut qkv, 3 * d, head * hd, hd, 1e-5);
        rows::l2_normalize_segments(&mut qkv, 3 * d, d + head * hd, hd, 1e-5);
    }
    let mut lr = vec![0f32; t * 3 * nh];
    linear(&h, t, &lact.lr_fc, &mut lr)?;
    let bias = host(&lact.lr_fc_bias)?;
    for (r, b) in lr.iter_mut().zip(bias.slice().iter().cycle()) {
        *r += b;
    }
    rec("lact_lr_fc_out", &lr, (t, 3 * nh))?;
    let shift = (lact.base_lr as f64).exp_m1().ln() as f32;
    for r in lr.iter_mut() {
        *r = act::softplus(*r + shift);
    }
    let mut o = vec![0f32; t * d];
    let mut row = 0;
    // Applies queued while no update comes between them and their ranges join: one pass
    // over the joined range (the full schedule's inputs-then-virtuals become one).
    let mut pending: Option<(usize, usize)> = None;
    let mut flush = |pending: &mut Option<(usize, usize)>, state: &LactState, row: &mut usize| -> Result<()> {
        if let Some((start, end)) = pending.take() {
            fused_lact::apply(&state.weights, &qkv, dims, start, end - start, &mut o, *row, cfg.fast_weight_precision)?;
            *row += end - start;
        }
        Ok(())
    };
    for op in ops {
        if op.update {
            flush(&mut pending, state, &mut row)?;
            let (steps, ns, fw) = (cfg.muon_steps, cfg.ns_precision, cfg.fast_weight_precision);
            fused_lact::update(state, &qkv, &lr, dims, op.start, op.end - op.start, steps, ns, fw)?;
        }
        if op.apply {
            pending = match pending {
                Some((start, end)) if end == op.start => Some((start, op.end)),
                _ => {
                    flush(&mut pending, state, &mut row)?;
                    Some((op.start, op.end))
                }
            };
        }
    }
    flush(&mut pending, state, &mut row)?;
    if row != t {
        candle_core::bail!("the op list applies the fast weights to {row} of {t} tokens");
    }
    if index == 0 {
        record(trace, "block.0.lact_w0_final", &state.weights.w0);
        record(trace, "block.0.lact_w1_final", &state.weights.w1);
        record(trace, "block.0.lact_w2_final", &state.weights.w2);
    }
    rows::rms_norm(&o, host(&lact.o_norm)?.slice(), 1e-5, &mut h);
    linear(&h, t, &lact.c_proj, &mut tmp)?;
    let mut rec = |name: &str, v: &[f32], shape: (usize, usize)| record_flat(trace, index, name, v, shape);
    rec("lact_out", &tmp, (t, d))?;
    act::add_assign(&mut xs, &tmp);

    // MLP.
    rows::layer_norm(&xs, host(&block.ln[2])?.slice(), LN_EPS, &mut h);
    let inner = block.mlp_fc.dim(0)?;
    let mut f = vec![0f32; t * inner];
    linear(&h, t, &block.mlp_fc, &mut f)?;
    act::gelu_erf(&mut f);
    linear(&f, t, &block.mlp_proj, &mut tmp)?;
    rec("mlp_out", &tmp, (t, d))?;
    act::add_assign(&mut xs, &tmp);
    rec("out", &xs, (t, d))?;
    Tensor::from_vec(xs, (t, d), &dev)
}

/// Self-attention inside each view's window, heads of `attn.head_dim`, q/k RMSNorm;
/// reads the `[T, 3d]` projection (q | k | v, head-major inside each) and writes `[T, d]`.
fn window_attention(block: &Block, qkv: &[f32], views: usize, t: usize, d: usize, out: &mut [f32]) -> Result<()> {
    let attn = &block.attn;
    let hd = attn.head_dim;
    let n = t / views;
    let heads = d / hd;
    let (qn, kn) = (host(&attn.q_norm)?, host(&attn.k_norm)?);
    let (qn, kn) = (qn.slice(), kn.slice());
    let scale = 1.0 / (hd as f32).sqrt();
    out.par_chunks_mut(n * d).enumerate().for_each(|(v, dst)| {
        let mut q = vec![0f32; n * hd];
        let mut k = vec![0f32; n * hd];
        let mut raw = vec![0f32; n * hd];
        let mut s = vec![0f32; n * n];
        let all = Mat::new(qkv, t, 3 * d);
        for h in 0..heads {
            let block = |which: usize| all.block(v * n, n, which * d + h * hd, hd);
            copy_to(block(0), &mut raw);
            rows::rms_norm_serial(&raw, qn, QK_NORM_EPS, &mut q);
            copy_to(block(1), &mut raw);
            rows::rms_norm_serial(&raw, kn, QK_NORM_EPS, &mut k);
            let kv = Mat::new(&k, n, hd);
            gemm(MatMut::new(&mut s, n, n), Mat::new(&q, n, hd), kv.t(), None, scale, Threads::One);
            rows::softmax_serial(&mut s, n);
            let o = MatMut::new(dst, n, d).block(0, n, h * hd, hd);
            gemm(o, Mat::new(&s, n, n), block(2), None, 1.0, Threads::One);
        }
    });
    Ok(())
}
