//! The LaCT fast-weight layer: a SwiGLU network whose weights are the scene
//! memory, updated by hand-derived gradient steps orthogonalised with Muon.
//!
//! Heads: the per-token learning rates come as 3*nh columns; head h uses
//! columns 3h, 3h+1, 3h+2 (lr0, lr1, lr2). The official code only runs with
//! one head; this is the only layout consistent with its 3*nh outputs.

use std::sync::Arc;

use candle_core::{Result, Tensor, D};

use super::collective::{bit_digest, Collective};
use super::config::{Elastic, NsPrecision};
use super::grad_ops::lact::projection::LactProjection;
use super::grad_ops::lact::PackedTokens;
use super::grad_ops::newton_schulz::NewtonSchulz;
use super::layers::{linear, rms_norm, round_bf16, sigmoid, silu, softplus, tracked_f32};

/// Quintic Newton-Schulz coefficients (Muon).
pub(crate) const NS_COEFFS: (f64, f64, f64) = (3.4445, -4.7750, 2.0315);

/// The three fast weights of every head: w0, w2 `[nh, hd, dh]`, w1 `[nh, dh, hd]`.
#[derive(Clone, Debug)]
pub struct FastWeights {
    pub w0: Tensor,
    pub w1: Tensor,
    pub w2: Tensor,
}

impl FastWeights {
    /// Bytes held (float32).
    pub fn bytes(&self) -> usize {
        4 * (self.w0.elem_count() + self.w1.elem_count() + self.w2.elem_count())
    }

    fn map(&self, f: impl Fn(&Tensor) -> Result<Tensor>) -> Result<Self> {
        Ok(Self { w0: f(&self.w0)?, w1: f(&self.w1)?, w2: f(&self.w2)? })
    }
}

/// Fast-weight state across updates: weights, initial column norms, and the
/// selective-update state when enabled.
#[derive(Clone, Debug)]
pub struct LactState {
    pub weights: FastWeights,
    pub(super) init_norms: FastWeights,
    /// Fisher estimate and anchor, for the selective update.
    pub(crate) elastic: Option<(Elastic, FastWeights, FastWeights)>,
    /// The ranks this state's tokens are sharded over: each update's gradients are summed
    /// over them (`collective` module); `None` in one process.
    pub collective: Option<Arc<dyn Collective>>,
}

/// Column norms over axis 1: for w0/w2 one per hidden unit, for w1 one per output channel.
fn column_norms(w: &Tensor) -> Result<Tensor> {
    w.sqr()?.sum_keepdim(1)?.sqrt()
}

/// NS(G): orthogonalises each matrix of the batch `[nh, r, c]` by quintic Newton-Schulz:
/// X = G/(|G|_F + 1e-7), then `steps` times A = X X^T, B = bA + (cA)A, X = aX + BX.
pub fn newton_schulz(g: &Tensor, steps: usize, precision: NsPrecision) -> Result<Tensor> {
    let round = |t: Tensor| -> Result<Tensor> {
        match precision {
            NsPrecision::F32 => Ok(t),
            NsPrecision::Bf16 => round_bf16(&t),
        }
    };
    let (_, r, c) = g.dims3()?;
    let transpose = r > c;
    let mut x = round(if transpose { g.transpose(1, 2)?.contiguous()? } else { g.clone() })?;
    let norm = round(x.sqr()?.sum_keepdim((1, 2))?.sqrt()?)?;
    let denom = round((norm + 1e-7)?)?;
    x = round(x.broadcast_div(&denom)?)?;
    let (a, b, cc) = NS_COEFFS;
    for _ in 0..steps {
        let xt = x.t()?;
        let am = round(x.matmul(&xt)?)?;
        // B = b*A + (c*A) @ A, in the official evaluation order.
        let ca_a = round(round((&am * cc)?)?.matmul(&am)?)?;
        let bm = round((round((&am * b)?)? + ca_a)?)?;
        let bx = round(bm.matmul(&x)?)?;
        x = round((round((&x * a)?)? + bx)?)?;
    }
    if transpose {
        x.transpose(1, 2)?.contiguous()
    } else {
        Ok(x)
    }
}

/// NS of the three gradients inside an update: one differentiable op (`grad_ops::newton_schulz`) when
/// gradients flow in float32, else the op-by-op iteration (bf16 rounding, or no gradient to keep).
fn orthogonalize(g: &FastWeights, steps: usize, precision: NsPrecision) -> Result<FastWeights> {
    let all = [&g.w0, &g.w1, &g.w2];
    if precision == NsPrecision::F32 && tracked_f32(&all) {
        let [w0, w1, w2] = NewtonSchulz { steps }.apply(all)?;
        return Ok(FastWeights { w0, w1, w2 });
    }
    g.map(|t| newton_schulz(t, steps, precision))
}

/// NS(G) for each matrix of `[nh, r, c]` on the fused kernels (what inference runs; bf16
/// products on AMX tiles where the CPU has them). Same values as [`newton_schulz`] up to
/// float32 summation order.
pub fn newton_schulz_fused(g: &Tensor, steps: usize, precision: NsPrecision) -> Result<Tensor> {
    let (nh, r, c) = g.dims3()?;
    let host = crate::fused::host(g)?;
    let values = host.slice();
    let mut out = Vec::with_capacity(nh * r * c);
    for h in 0..nh {
        let m = ttt_kernels::Mat::new(&values[h * r * c..(h + 1) * r * c], r, c);
        out.extend(crate::fused::lact::orthogonalize(m, steps, precision));
    }
    Tensor::from_vec(out, (nh, r, c), g.device())
}

/// `f(x) = (silu(x w0) * (x w2)) w1` per head; `x` is `[nh, n, hd]`. One differentiable op
/// (`grad_ops::lact`) when gradients flow in float32.
pub fn apply(w: &FastWeights, x: &Tensor) -> Result<Tensor> {
    if tracked_f32(&[&w.w0, &w.w1, &w.w2, x]) {
        return crate::grad_ops::lact::apply(w, x);
    }
    apply_composed(w, x)
}

/// [`apply`] op by op.
pub(crate) fn apply_composed(w: &FastWeights, x: &Tensor) -> Result<Tensor> {
    let g = x.matmul(&w.w0)?;
    let a = x.matmul(&w.w2)?;
    (silu(&g)? * a)?.matmul(&w.w1)
}

/// Gradients of sum over tokens of lr * <f(k), v>, by hand through the SwiGLU.
/// `k`, `v`: `[nh, n, hd]`; `lr`: three `[nh, n, 1]`. Returns (G0, G1, G2). One differentiable
/// op (`grad_ops::lact`) when gradients flow in float32.
pub fn dot_product_gradients(w: &FastWeights, k: &Tensor, v: &Tensor, lr: [&Tensor; 3]) -> Result<FastWeights> {
    if tracked_f32(&[&w.w0, &w.w1, &w.w2, k, v, lr[0], lr[1], lr[2]]) {
        return crate::grad_ops::lact::dot_product_gradients(w, k, v, lr);
    }
    dot_product_gradients_composed(w, k, v, lr)
}

/// [`dot_product_gradients`] op by op.
pub(crate) fn dot_product_gradients_composed(
    w: &FastWeights,
    k: &Tensor,
    v: &Tensor,
    lr: [&Tensor; 3],
) -> Result<FastWeights> {
    let g = k.matmul(&w.w0)?; // [nh, n, dh]
    let a = k.matmul(&w.w2)?;
    let e = v.matmul(&w.w1.t()?)?; // dL/dhidden
    let sig = sigmoid(&g)?;
    let silu_g = (&g * &sig)?;
    let hidden = (&silu_g * &a)?;
    let e_a = (&e * &silu_g)?;
    // d silu(g)/dg = sig * (1 + g * (1 - sig))
    let dsilu = (&sig * ((&g * (1.0 - &sig)?)? + 1.0)?)?;
    let e_g = ((&e * &a)? * dsilu)?;
    let [lr0, lr1, lr2] = lr;
    Ok(FastWeights {
        w0: k.broadcast_mul(lr0)?.t()?.matmul(&e_g)?,
        w1: hidden.broadcast_mul(lr1)?.t()?.matmul(v)?,
        w2: k.broadcast_mul(lr2)?.t()?.matmul(&e_a)?,
    })
}

impl LactState {
    /// The state at the start of a forward pass: the learned initial weights.
    pub fn new(initial: FastWeights, elastic: Option<Elastic>) -> Result<Self> {
        let init_norms = initial.map(column_norms)?;
        let elastic = match elastic {
            Some(e) => Some((e, initial.map(|t| t.zeros_like())?, initial.clone())),
            None => None,
        };
        Ok(Self { weights: initial, init_norms, elastic, collective: None })
    }

    /// The same state with its updates summed over `collective`'s ranks.
    pub fn sharded(mut self, collective: Arc<dyn Collective>) -> Self {
        self.collective = Some(collective);
        self
    }

    /// After an update of a sharded state, when the group asks for it: fails unless
    /// every rank holds bit-identical fast weights.
    pub(crate) fn verify_across_ranks(&self) -> Result<()> {
        let Some(c) = self.collective.as_ref().filter(|c| c.verifies()) else { return Ok(()) };
        let w = &self.weights;
        if !c.all_equal(bit_digest(&[&w.w0, &w.w1, &w.w2])?)? {
            candle_core::bail!("the fast weights differ across ranks after an update (rank {})", c.rank());
        }
        c.note_verified();
        Ok(())
    }

    /// Turns the selective update on (fresh Fisher estimate, anchor at the current
    /// weights), changes its constants, or turns it off, from the next update on.
    pub fn set_elastic(&mut self, elastic: Option<Elastic>) -> Result<()> {
        self.elastic = match (elastic, self.elastic.take()) {
            (None, _) => None,
            (Some(e), Some((_, fisher, anchor))) => Some((e, fisher, anchor)),
            (Some(e), None) => Some((e, self.weights.map(|t| t.zeros_like())?, self.weights.clone())),
        };
        Ok(())
    }

    /// Bytes of the whole state (weights, norms, Fisher and anchor if any).
    pub fn bytes(&self) -> usize {
        let e = self.elastic.as_ref().map_or(0, |(_, f, a)| f.bytes() + a.bytes());
        self.weights.bytes() + self.init_norms.bytes() + e
    }

    /// One update on a token range: W <- renorm(W + NS(G)), with the elastic pull when enabled.
    pub fn update(
        &mut self,
        k: &Tensor,
        v: &Tensor,
        lr: [&Tensor; 3],
        steps: usize,
        precision: NsPrecision,
    ) -> Result<()> {
        let grads = if k.dim(1)? == 0 {
            // A rank whose shard holds none of this update's tokens adds nothing to the sum.
            self.weights.map(|w| w.zeros_like())?
        } else {
            dot_product_gradients(&self.weights, k, v, lr)?
        };
        self.step(grads, steps, precision)
    }

    /// [`LactState::update`] on tokens `start..start + len` of a packed projection (the training path).
    pub fn update_packed(
        &mut self,
        tokens: &PackedTokens,
        start: usize,
        len: usize,
        steps: usize,
        precision: NsPrecision,
    ) -> Result<()> {
        let grads = if len == 0 {
            self.weights.map(|w| w.zeros_like())?
        } else {
            crate::grad_ops::lact::dot_product_gradients_packed(&self.weights, tokens, start, len)?
        };
        self.step(grads, steps, precision)
    }

    /// The update from this rank's gradients: summed over the ranks, orthogonalised, added.
    fn step(&mut self, grads: FastWeights, steps: usize, precision: NsPrecision) -> Result<()> {
        let grads = match &self.collective {
            Some(c) => grads.map(|g| {
                let mut buf = g.flatten_all()?.to_vec1::<f32>()?;
                c.all_reduce_sum(&mut buf)?;
                Tensor::from_vec(buf, g.shape(), g.device())
            })?,
            None => grads,
        };
        let ns = orthogonalize(&grads, steps, precision)?;
        let mut next = FastWeights {
            w0: (&self.weights.w0 + &ns.w0)?,
            w1: (&self.weights.w1 + &ns.w1)?,
            w2: (&self.weights.w2 + &ns.w2)?,
        };
        if let Some((e, fisher, anchor)) = &mut self.elastic {
            let pull = |w: &Tensor, f: &mut Tensor, g: &Tensor, anchor: &Tensor| -> Result<Tensor> {
                *f = ((&*f * e.fisher_alpha as f64)? + (g.sqr()? * (1.0 - e.fisher_alpha as f64))?)?;
                let max = f.flatten_all()?.max(0)?;
                let f_hat = f.broadcast_div(&(max + 1e-8)?)?;
                let keep = ((1.0 - f_hat)? * e.lambda as f64)?;
                w - (keep * (w - anchor)?)?
            };
            next.w0 = pull(&next.w0, &mut fisher.w0, &ns.w0, &anchor.w0)?;
            next.w1 = pull(&next.w1, &mut fisher.w1, &ns.w1, &anchor.w1)?;
            next.w2 = pull(&next.w2, &mut fisher.w2, &ns.w2, &anchor.w2)?;
        }
        let renorm = |w: &Tensor, n0: &Tensor| -> Result<Tensor> {
            w.broadcast_div(&(column_norms(w)? + 1e-5)?)?.broadcast_mul(n0)
        };
        self.weights = FastWeights {
            w0: renorm(&next.w0, &self.init_norms.w0)?,
            w1: renorm(&next.w1, &self.init_norms.w1)?,
            w2: renorm(&next.w2, &self.init_norms.w2)?,
        };
        if let Some((e, _, anchor)) = &mut self.elastic {
            let beta = e.anchor_beta as f64;
            *anchor = FastWeights {
                w0: ((&anchor.w0 * beta)? + (&self.weights.w0 * (1.0 - beta))?)?,
                w1: ((&anchor.w1 * beta)? + (&self.weights.w1 * (1.0 - beta))?)?,
                w2: ((&anchor.w2 * beta)? + (&self.weights.w2 * (1.0 - beta))?)?,
            };
        }
        self.verify_across_ranks()
    }
}

/// Weights of one LaCT sub-layer.
pub struct LactLayer {
    pub initial: FastWeights,
    pub to_qkv: Tensor,
    pub c_proj: Tensor,
    pub lr_fc: Tensor,
    pub lr_fc_bias: Tensor,
    pub o_norm: Tensor,
    pub head_dim: usize,
    pub base_lr: f32,
}

/// The per-token inputs of the fast-weight network, split by head.
pub struct LactInputs {
    /// `[nh, T, hd]`, L2-normalised.
    pub q: Tensor,
    /// `[nh, T, hd]`, L2-normalised.
    pub k: Tensor,
    /// `[nh, T, hd]`.
    pub v: Tensor,
    /// lr0, lr1, lr2: `[nh, T, 1]` each.
    pub lr: [Tensor; 3],
    /// Raw `lr_fc` output `[T, 3nh]` (before the base-lr shift and softplus).
    pub lr_fc_out: Tensor,
}

/// Added to q's and k's norms before dividing.
const L2_EPS: f64 = 1e-5;

/// The training path's LaCT inputs: the packed projection and learning rates, and the raw
/// `lr_fc` output (traced).
pub struct PackedInputs {
    /// The packed q | k | v per head and the learning rates.
    pub tokens: PackedTokens,
    /// Raw `lr_fc` output `[T, 3nh]` (before the base-lr shift and softplus).
    pub lr_fc_out: Tensor,
}

/// q / (||q|| + 1e-5) over the last axis.
fn l2_normalize(x: &Tensor) -> Result<Tensor> {
    x.broadcast_div(&(x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()? + L2_EPS)?)
}

impl LactLayer {
    /// Heads.
    pub fn heads(&self) -> usize {
        self.initial.w0.dim(0).unwrap_or(1)
    }

    /// q, k, v and learning rates for tokens `x` `[T, d]` (layer-normed).
    pub fn inputs(&self, x: &Tensor) -> Result<LactInputs> {
        let (t, d) = x.dims2()?;
        let nh = d / self.head_dim;
        let split = |i: usize, qkv: &Tensor| -> Result<Tensor> {
            qkv.narrow(1, i * d, d)?.reshape((t, nh, self.head_dim))?.transpose(0, 1)?.contiguous()
        };
        let qkv = silu(&linear(x, &self.to_qkv)?)?;
        let q = l2_normalize(&split(0, &qkv)?)?;
        let k = l2_normalize(&split(1, &qkv)?)?;
        let v = split(2, &qkv)?;
        let (lr_all, lr_fc_out) = self.rates(x)?;
        let lr = [0, 1, 2].map(|j| lr_all.narrow(2, j, 1).and_then(|t| t.contiguous()));
        let [l0, l1, l2] = lr;
        Ok(LactInputs { q, k, v, lr: [l0?, l1?, l2?], lr_fc_out })
    }

    /// The inputs as one packed projection, for the fused training ops: `Some` when gradients
    /// flow in float32 (`grad_ops::lact::projection`), else `None` (use [`LactLayer::inputs`]).
    pub fn packed_inputs(&self, x: &Tensor) -> Result<Option<PackedInputs>> {
        if !tracked_f32(&[x, &self.to_qkv, &self.lr_fc, &self.lr_fc_bias]) {
            return Ok(None);
        }
        let (_, d) = x.dims2()?;
        let projection = LactProjection { heads: d / self.head_dim, head_dim: self.head_dim, eps: L2_EPS as f32 };
        let qkv = projection.apply(&linear(x, &self.to_qkv)?)?;
        let (lr_all, lr_fc_out) = self.rates(x)?;
        Ok(Some(PackedInputs { tokens: PackedTokens { qkv, lr: lr_all.contiguous()? }, lr_fc_out }))
    }

    /// The per-token learning rates `[nh, T, 3]` (lr0, lr1, lr2 per head) and the raw `lr_fc` output.
    fn rates(&self, x: &Tensor) -> Result<(Tensor, Tensor)> {
        let (t, d) = x.dims2()?;
        let nh = d / self.head_dim;
        let lr_fc_out = linear(x, &self.lr_fc)?.broadcast_add(&self.lr_fc_bias)?;
        let inv_softplus_base = (self.base_lr as f64).exp_m1().ln();
        let lr_all = softplus(&(&lr_fc_out + inv_softplus_base)?)?.reshape((t, nh, 3))?.permute((1, 0, 2))?;
        Ok((lr_all, lr_fc_out))
    }

    /// Output projection of the fast-weight outputs `[nh, T, hd]` -> `[T, d]`.
    pub fn output(&self, o: &Tensor) -> Result<Tensor> {
        let (nh, t, hd) = o.dims3()?;
        let merged = o.transpose(0, 1)?.reshape((t, nh * hd))?;
        linear(&rms_norm(&merged, &self.o_norm, 1e-5)?, &self.c_proj)
    }
}
