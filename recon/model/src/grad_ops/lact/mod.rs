//! LaCT's fast-weight network in the training graph as two differentiable ops: the apply
//! `f(x) = (silu(x W0) * (x W2)) W1` and the update's hand-derived gradients
//! (`lact::dot_product_gradients`).
//!
//! Composed, the two are about 25 tensor ops a layer on `[n, dh]` buffers, and candle's
//! backward adds two fresh buffers per op (a zero gradient, then the sum into it). Here each
//! op runs its GEMMs on `ttt_kernels` over fixed blocks of rows in parallel (the products,
//! n x 64 x 128 in the bundled model, are too small for a parallel GEMM) and its
//! element-wise work in one pass. The gradient op's backward is the derivative of a
//! derivative. With `s = sigmoid(g)`, `p = silu(g) = g s`, `p' = s (1 + g (1 - s))`,
//! `p'' = s (1 - s) (2 + g (1 - 2s))`, per head:
//!
//! - Forward: `g = k W0`, `a = k W2`, `e = v W1^T`; `u0 = lr0 e a p'`, `u2 = lr2 e p`,
//!   `u1 = lr1 p a`; `G0 = k^T u0`, `G2 = k^T u2`, `G1 = u1^T v`.
//! - Backward from dG0, dG1, dG2: `du0 = k dG0`, `du2 = k dG2`, `du1 = v dG1^T`;
//!   `dlr0 = <du0, e a p'>`, `dlr2 = <du2, e p>`, `dlr1 = <du1, p a>` per token; with
//!   `x0 = lr0 du0`, `x2 = lr2 du2`, `x1 = lr1 du1`: `de = x0 a p' + x2 p`,
//!   `da = x0 e p' + x1 p`, `dg = (x2 e + x1 a) p' + x0 e a p''`; then
//!   `dk = u0 dG0^T + u2 dG2^T + dg W0^T + da W2^T`, `dv = u1 dG1 + de W1`,
//!   `dW0 = k^T dg`, `dW2 = k^T da`, `dW1 = de^T v`.
//!
//! The ops read their tokens from a `[nh, T, width]` buffer, a row range and column offsets
//! (`Tokens`): either k and v side by side, or a layer's whole packed projection
//! ([`projection::LactProjection`]: q | k | v per head, activated and normalised in one op), so that no
//! narrow of it enters the graph (candle's backward of a narrow pads it back to full size with
//! fresh zeros). Their gradient in that buffer is full-size, zero outside what they read.

mod apply;
mod gradients;
pub mod projection;
#[cfg(test)]
mod tests;

use candle_core::{Layout, Result, Tensor};
use ttt_kernels::Mat;

use self::apply::LactApply;
use self::gradients::LactGradients;
use crate::grad_ops::{mm, product, sum_into, BLOCK_ROWS};
use crate::lact::FastWeights;

/// Sizes of the fast network: heads, head width, hidden width.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Dims {
    nh: usize,
    hd: usize,
    dh: usize,
}

impl Dims {
    fn of(w: &FastWeights) -> Result<Self> {
        let (nh, hd, dh) = w.w0.dims3()?;
        if w.w2.dims3()? != (nh, hd, dh) || w.w1.dims3()? != (nh, dh, hd) {
            candle_core::bail!(
                "lact: fast weights of shapes {:?}, {:?}, {:?} (want [nh, hd, dh], [nh, dh, hd], [nh, hd, dh])",
                w.w0.dims(),
                w.w1.dims(),
                w.w2.dims()
            );
        }
        Ok(Self { nh, hd, dh })
    }

    /// Values in one head's matrix.
    fn per_head(&self) -> usize {
        self.hd * self.dh
    }

    fn check_weights(&self, w: &[f32], op: &str) -> Result<()> {
        if w.len() != 3 * self.nh * self.per_head() {
            candle_core::bail!("{op}: {} fast-weight values for {self:?}", w.len());
        }
        Ok(())
    }
}

/// Where an op's tokens lie in its `[nh, T, width]` input: rows `start..start + len` of
/// every head (the learning rates `[nh, T, 3]` share the rows).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Tokens {
    start: usize,
    len: usize,
    width: usize,
}

impl Tokens {
    /// All `n` rows of a buffer `width` wide.
    fn all(n: usize, width: usize) -> Self {
        Self { start: 0, len: n, width }
    }

    /// Head `h`'s rows `r0..r1` (relative to `start`) of `buf` (`T` rows a head).
    fn slice<'a>(&self, buf: &'a [f32], t: usize, h: usize, r0: usize, r1: usize) -> &'a [f32] {
        let at = |r: usize| (h * t + self.start + r) * self.width;
        &buf[at(r0)..at(r1)]
    }

    /// [`Tokens::slice`] as a `[r1 - r0, width]` matrix.
    fn rows<'a>(&self, buf: &'a [f32], t: usize, h: usize, r0: usize, r1: usize) -> Mat<'a> {
        Mat::new(self.slice(buf, t, h, r0, r1), r1 - r0, self.width)
    }

    /// The rows of the buffer `[nh, T, width]` checked against `layout`, or an error.
    fn check(&self, l: &Layout, d: Dims, op: &str, what: &str) -> Result<usize> {
        match l.dims() {
            &[nh, t, w] if nh == d.nh && w == self.width && self.start + self.len <= t => Ok(t),
            dims => candle_core::bail!(
                "{op}: {what} is {dims:?}, expected [{}, at least {} tokens, {}]",
                d.nh,
                self.start + self.len,
                self.width
            ),
        }
    }
}

/// A layer's packed LaCT projection `[nh, T, 3hd]` (per head q | k | v, q and k
/// L2-normalised) and its learning rates `[nh, T, 3]`: what the packed ops read.
#[derive(Clone, Debug)]
pub struct PackedTokens {
    /// `[nh, T, 3hd]`.
    pub qkv: Tensor,
    /// `[nh, T, 3]`, contiguous.
    pub lr: Tensor,
}

/// The three weights end to end, `[w0 | w1 | w2]`: the ops' first input.
fn flat(w: &FastWeights) -> Result<Tensor> {
    Tensor::cat(&[w.w0.flatten_all()?, w.w1.flatten_all()?, w.w2.flatten_all()?], 0)
}

/// The three matrices back out of a flat `[w0 | w1 | w2]` buffer.
fn unflat(t: &Tensor, d: Dims) -> Result<FastWeights> {
    let n = d.nh * d.per_head();
    Ok(FastWeights {
        w0: t.narrow(0, 0, n)?.reshape((d.nh, d.hd, d.dh))?,
        w1: t.narrow(0, n, n)?.reshape((d.nh, d.dh, d.hd))?,
        w2: t.narrow(0, 2 * n, n)?.reshape((d.nh, d.hd, d.dh))?,
    })
}

/// One head's weights: `[W0 | W2]` side by side (`[hd, 2dh]`, copied) and W1 (`[dh, hd]`).
struct HeadWeights<'a> {
    w02: Vec<f32>,
    w1: &'a [f32],
}

impl<'a> HeadWeights<'a> {
    fn of(w: &'a [f32], d: Dims, h: usize) -> Self {
        let p = d.per_head();
        let part = |i: usize| &w[i * d.nh * p + h * p..i * d.nh * p + (h + 1) * p];
        Self { w02: side_by_side(part(0), part(2), d.dh), w1: part(1) }
    }

    fn w02(&self, d: Dims) -> Mat<'_> {
        Mat::new(&self.w02, d.hd, 2 * d.dh)
    }

    fn w1(&self, d: Dims) -> Mat<'_> {
        Mat::new(self.w1, d.dh, d.hd)
    }
}

/// `[l | r]` row by row, each `width` wide.
fn side_by_side(l: &[f32], r: &[f32], width: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(2 * l.len());
    for (a, b) in l.chunks_exact(width).zip(r.chunks_exact(width)) {
        out.extend_from_slice(a);
        out.extend_from_slice(b);
    }
    out
}

/// A per-head `[hd, 2dh]` sum of `[X0 | X2]` and a `[dh, hd]` X1 written into the flat
/// `[w0 | w1 | w2]` layout of `out` at head `h`.
fn write_head(out: &mut [f32], d: Dims, h: usize, x02: &[f32], x1: &[f32]) {
    let p = d.per_head();
    for (i, row) in x02.chunks_exact(2 * d.dh).enumerate() {
        let at = h * p + i * d.dh;
        out[at..at + d.dh].copy_from_slice(&row[..d.dh]);
        out[2 * d.nh * p + at..2 * d.nh * p + at + d.dh].copy_from_slice(&row[d.dh..]);
    }
    out[d.nh * p + h * p..d.nh * p + (h + 1) * p].copy_from_slice(x1);
}

/// Every (head, first row, end row) block of `n` tokens, heads first.
fn blocks(nh: usize, n: usize) -> Vec<(usize, usize, usize)> {
    (0..nh).flat_map(|h| (0..n).step_by(BLOCK_ROWS).map(move |r0| (h, r0, (r0 + BLOCK_ROWS).min(n)))).collect()
}

/// Writes a block's `[rows, width]` values into columns `col..col + width` of head `h`'s rows
/// `r0..r1` of a full-size `[nh, T, tokens.width]` gradient.
#[allow(clippy::too_many_arguments)]
fn scatter(
    out: &mut [f32],
    tk: Tokens,
    t: usize,
    h: usize,
    r0: usize,
    r1: usize,
    col: usize,
    block: &[f32],
    width: usize,
) {
    for (r, src) in (r0..r1).zip(block.chunks_exact(width)) {
        let at = (h * t + tk.start + r) * tk.width + col;
        out[at..at + width].copy_from_slice(src);
    }
}

/// silu(g), silu'(g) and silu''(g).
#[inline(always)]
fn silu_derivatives(g: f32) -> (f32, f32, f32) {
    let s = ttt_kernels::act::sigmoid(g);
    (g * s, s * (1.0 + g * (1.0 - s)), s * (1.0 - s) * (2.0 + g * (1.0 - 2.0 * s)))
}

/// The fast network applied to `x` `[nh, n, hd]` (float32), differentiable in the weights and x.
pub fn apply(w: &FastWeights, x: &Tensor) -> Result<Tensor> {
    let dims = Dims::of(w)?;
    let (_, n, hd) = x.dims3()?;
    if hd != dims.hd {
        candle_core::bail!("lact apply: x is {:?} for heads of {}", x.dims(), dims.hd);
    }
    flat(w)?.apply_op2(&x.contiguous()?, LactApply { dims, tokens: Tokens::all(n, hd), col: 0 })
}

/// The fast network applied to the q of tokens `start..start + len` of a packed projection:
/// `[nh, len, hd]`.
pub fn apply_packed(w: &FastWeights, p: &PackedTokens, start: usize, len: usize) -> Result<Tensor> {
    let dims = Dims::of(w)?;
    let tokens = Tokens { start, len, width: 3 * dims.hd };
    flat(w)?.apply_op2(&p.qkv, LactApply { dims, tokens, col: 0 })
}

/// The update's gradients (G0, G1, G2) of `sum lr * <f(k), v>` (see `lact::dot_product_gradients`),
/// differentiable in the weights, k, v and the learning rates.
pub fn dot_product_gradients(w: &FastWeights, k: &Tensor, v: &Tensor, lr: [&Tensor; 3]) -> Result<FastWeights> {
    let dims = Dims::of(w)?;
    let kv = Tensor::cat(&[k, v], 2)?;
    let lr = Tensor::cat(&lr, 2)?;
    let op = LactGradients { dims, tokens: Tokens::all(kv.dim(1)?, 2 * dims.hd), k_col: 0, v_col: dims.hd };
    unflat(&flat(w)?.apply_op3(&kv, &lr, op)?, dims)
}

/// [`dot_product_gradients`] of tokens `start..start + len` of a packed projection.
pub fn dot_product_gradients_packed(
    w: &FastWeights,
    p: &PackedTokens,
    start: usize,
    len: usize,
) -> Result<FastWeights> {
    let dims = Dims::of(w)?;
    let tokens = Tokens { start, len, width: 3 * dims.hd };
    let op = LactGradients { dims, tokens, k_col: dims.hd, v_col: 2 * dims.hd };
    unflat(&flat(w)?.apply_op3(&p.qkv, &p.lr, op)?, dims)
}
