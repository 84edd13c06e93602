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
//! ([`Tokens`]): either k and v side by side, or a layer's whole packed projection
//! ([`LactProjection`]: q | k | v per head, activated and normalised in one op), so that no
//! narrow of it enters the graph (candle's backward of a narrow pads it back to full size with
//! fresh zeros). Their gradient in that buffer is full-size, zero outside what they read.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use ttt_kernels::act::{lact_gradient_chain, sigmoid, swiglu};
use ttt_kernels::{gemm, Mat, MatMut, Threads};

use super::{contiguous_f32, host_f32};
use crate::lact::FastWeights;

/// Token rows per parallel block. Fixed, so that the partial sums over blocks add up in the
/// same order on any number of cores (the results do not depend on the machine).
const BLOCK_ROWS: usize = 192;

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

/// `dst = l @ r`, or `dst += l @ r` with `add`, on the calling thread.
fn mm(dst: MatMut<'_>, l: Mat<'_>, r: Mat<'_>, add: bool) {
    gemm(dst, l, r, add.then_some(1.0), 1.0, Threads::One);
}

/// A fresh `rows x cols` product `l @ r`.
fn product(rows: usize, cols: usize, l: Mat<'_>, r: Mat<'_>) -> Vec<f32> {
    let mut out = vec![0f32; rows * cols];
    mm(MatMut::new(&mut out, rows, cols), l, r, false);
    out
}

/// Element-wise sums of per-block partial results, in block order.
fn sum_into(acc: &mut [f32], part: &[f32]) {
    for (a, b) in acc.iter_mut().zip(part) {
        *a += b;
    }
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
    let s = sigmoid(g);
    (g * s, s * (1.0 + g * (1.0 - s)), s * (1.0 - s) * (2.0 + g * (1.0 - 2.0 * s)))
}

/// `f(x) = (silu(x W0) * (x W2)) W1` per head of the tokens' columns `col..col + hd`.
#[derive(Clone, Copy, Debug)]
struct LactApply {
    dims: Dims,
    tokens: Tokens,
    col: usize,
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

impl CustomOp2 for LactApply {
    fn name(&self) -> &'static str {
        "lact-apply"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let d = self.dims;
        let w = contiguous_f32(s1, l1, self.name(), "the fast weights")?;
        d.check_weights(w, self.name())?;
        let x = contiguous_f32(s2, l2, self.name(), "x")?;
        let (tk, col) = (self.tokens, self.col);
        let t = tk.check(l2, d, self.name(), "x")?;
        let heads: Vec<HeadWeights> = (0..d.nh).map(|h| HeadWeights::of(w, d, h)).collect();
        let parts: Vec<Vec<f32>> = blocks(d.nh, tk.len)
            .par_iter()
            .map(|&(h, r0, r1)| {
                let c = r1 - r0;
                let xb = tk.rows(x, t, h, r0, r1).block(0, c, col, d.hd);
                let mut ga = product(c, 2 * d.dh, xb, heads[h].w02(d));
                swiglu(&mut ga, d.dh);
                let hidden = Mat::new(&ga, c, 2 * d.dh).block(0, c, 0, d.dh);
                product(c, d.hd, hidden, heads[h].w1(d))
            })
            .collect();
        Ok((CpuStorage::F32(parts.concat()), Shape::from((d.nh, tk.len, d.hd))))
    }

    fn bwd(&self, w: &Tensor, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let d = self.dims;
        let (wh, xh, dyh) = (host_f32(w, self.name())?, host_f32(x, self.name())?, host_f32(grad, self.name())?);
        let (wv, xv, dyv) = (wh.slice(), xh.slice(), dyh.slice());
        let (tk, col) = (self.tokens, self.col);
        let t = tk.check(x.layout(), d, self.name(), "x")?;
        let heads: Vec<HeadWeights> = (0..d.nh).map(|h| HeadWeights::of(wv, d, h)).collect();
        let all = blocks(d.nh, tk.len);
        let out_rows = Tokens::all(tk.len, d.hd);
        // Per block: dx rows, and partial [dW0 | dW2], dW1.
        let parts: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = all
            .par_iter()
            .map(|&(h, r0, r1)| {
                let (c, hw, dh) = (r1 - r0, &heads[h], d.dh);
                let xb = tk.rows(xv, t, h, r0, r1).block(0, c, col, d.hd);
                let dyb = out_rows.rows(dyv, tk.len, h, r0, r1);
                let ga = product(c, 2 * dh, xb, hw.w02(d));
                let dhidden = product(c, dh, dyb, hw.w1(d).t());
                let mut hidden = vec![0f32; c * dh];
                let mut dga = vec![0f32; c * 2 * dh];
                for r in 0..c {
                    for j in 0..dh {
                        let (g, a, dhv) = (ga[r * 2 * dh + j], ga[r * 2 * dh + dh + j], dhidden[r * dh + j]);
                        let s = sigmoid(g);
                        let p = g * s;
                        hidden[r * dh + j] = p * a;
                        dga[r * 2 * dh + j] = dhv * a * s * (1.0 + g * (1.0 - s));
                        dga[r * 2 * dh + dh + j] = dhv * p;
                    }
                }
                let dgam = Mat::new(&dga, c, 2 * dh);
                let dw1 = product(dh, d.hd, Mat::new(&hidden, c, dh).t(), dyb);
                let dw02 = product(d.hd, 2 * dh, xb.t(), dgam);
                let dx = product(c, d.hd, dgam, hw.w02(d).t());
                (dx, dw02, dw1)
            })
            .collect();
        let mut dw = vec![0f32; wv.len()];
        for h in 0..d.nh {
            let (mut dw02, mut dw1) = (vec![0f32; 2 * d.per_head()], vec![0f32; d.per_head()]);
            for (_, p02, p1) in all.iter().zip(&parts).filter(|(b, _)| b.0 == h).map(|(_, p)| p) {
                sum_into(&mut dw02, p02);
                sum_into(&mut dw1, p1);
            }
            write_head(&mut dw, d, h, &dw02, &dw1);
        }
        let mut dx = vec![0f32; x.elem_count()];
        for (&(h, r0, r1), (block, _, _)) in all.iter().zip(&parts) {
            scatter(&mut dx, tk, t, h, r0, r1, col, block, d.hd);
        }
        Ok((Some(Tensor::from_vec(dw, w.shape(), w.device())?), Some(Tensor::from_vec(dx, x.shape(), x.device())?)))
    }
}

/// The update's gradients of the fast weights, from the tokens' k and v (columns `k_col`,
/// `v_col`) and the three learning rates side by side (`[nh, T, 3]`); out in the flat weight
/// layout.
#[derive(Clone, Copy, Debug)]
struct LactGradients {
    dims: Dims,
    tokens: Tokens,
    k_col: usize,
    v_col: usize,
}

impl CustomOp3 for LactGradients {
    fn name(&self) -> &'static str {
        "lact-gradients"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (d, op) = (self.dims, self.name());
        let w = contiguous_f32(s1, l1, op, "the fast weights")?;
        d.check_weights(w, op)?;
        let kv = contiguous_f32(s2, l2, op, "k and v")?;
        let lr = contiguous_f32(s3, l3, op, "the learning rates")?;
        let tk = self.tokens;
        let t = tk.check(l2, d, op, "k and v")?;
        let lr_rows = Tokens { width: 3, ..tk };
        if lr_rows.check(l3, d, op, "the learning rates")? != t {
            candle_core::bail!("{op}: {t} tokens of k and v but {:?} learning rates", l3.dims());
        }
        let heads: Vec<HeadWeights> = (0..d.nh).map(|h| HeadWeights::of(w, d, h)).collect();
        let all = blocks(d.nh, tk.len);
        let parts: Vec<(Vec<f32>, Vec<f32>)> = all
            .par_iter()
            .map(|&(h, r0, r1)| {
                let (c, hw, dh) = (r1 - r0, &heads[h], d.dh);
                let rows = tk.rows(kv, t, h, r0, r1);
                let (kb, vb) = (rows.block(0, c, self.k_col, d.hd), rows.block(0, c, self.v_col, d.hd));
                let rates: Vec<[f32; 3]> =
                    lr_rows.slice(lr, t, h, r0, r1).chunks_exact(3).map(|l| [l[0], l[1], l[2]]).collect();
                let mut ga = product(c, 2 * dh, kb, hw.w02(d));
                let mut e = product(c, dh, vb, hw.w1(d).t());
                // ga <- [u0 | u2], e <- u1.
                lact_gradient_chain(&mut ga, &mut e, &rates, dh);
                let g02 = product(d.hd, 2 * dh, kb.t(), Mat::new(&ga, c, 2 * dh));
                let g1 = product(dh, d.hd, Mat::new(&e, c, dh).t(), vb);
                (g02, g1)
            })
            .collect();
        let mut out = vec![0f32; w.len()];
        for h in 0..d.nh {
            let (mut g02, mut g1) = (vec![0f32; 2 * d.per_head()], vec![0f32; d.per_head()]);
            for (p02, p1) in all.iter().zip(&parts).filter(|(b, _)| b.0 == h).map(|(_, p)| p) {
                sum_into(&mut g02, p02);
                sum_into(&mut g1, p1);
            }
            write_head(&mut out, d, h, &g02, &g1);
        }
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }

    fn bwd(
        &self,
        w: &Tensor,
        kv: &Tensor,
        lr: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (d, op) = (self.dims, self.name());
        let (wh, kvh, lrh, dgh) = (host_f32(w, op)?, host_f32(kv, op)?, host_f32(lr, op)?, host_f32(grad, op)?);
        let (wv, kvv, lrv, dgv) = (wh.slice(), kvh.slice(), lrh.slice(), dgh.slice());
        let tk = self.tokens;
        let t = tk.check(kv.layout(), d, op, "k and v")?;
        let lr_rows = Tokens { width: 3, ..tk };
        let heads: Vec<HeadWeights> = (0..d.nh).map(|h| HeadWeights::of(wv, d, h)).collect();
        // The incoming gradients per head in the same arrangement: [dG0 | dG2] and dG1.
        let dheads: Vec<HeadWeights> = (0..d.nh).map(|h| HeadWeights::of(dgv, d, h)).collect();
        let all = blocks(d.nh, tk.len);
        // Per block: dk, dv and dlr rows, partial [dW0 | dW2] and dW1.
        type Part = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>);
        let parts: Vec<Part> = all
            .par_iter()
            .map(|&(h, r0, r1)| {
                let (c, hw, dgw, dh, hd) = (r1 - r0, &heads[h], &dheads[h], d.dh, d.hd);
                let rows = tk.rows(kvv, t, h, r0, r1);
                let (kb, vb) = (rows.block(0, c, self.k_col, hd), rows.block(0, c, self.v_col, hd));
                let rates = lr_rows.slice(lrv, t, h, r0, r1);
                let ga = product(c, 2 * dh, kb, hw.w02(d));
                let e = product(c, dh, vb, hw.w1(d).t());
                let du02 = product(c, 2 * dh, kb, dgw.w02(d));
                let du1 = product(c, dh, vb, dgw.w1(d).t());
                let mut u02 = vec![0f32; c * 2 * dh];
                let mut u1 = vec![0f32; c * dh];
                let mut de = vec![0f32; c * dh];
                let mut dga = vec![0f32; c * 2 * dh];
                let mut dlr = vec![0f32; c * 3];
                for r in 0..c {
                    let (l0, l1, l2) = (rates[3 * r], rates[3 * r + 1], rates[3 * r + 2]);
                    let (mut s0, mut s1, mut s2) = (0f32, 0f32, 0f32);
                    for j in 0..dh {
                        let (gi, ai, hi) = (r * 2 * dh + j, r * 2 * dh + dh + j, r * dh + j);
                        let (g, a, ev) = (ga[gi], ga[ai], e[hi]);
                        let (p, p1, p2) = silu_derivatives(g);
                        let (y0, y2, y1) = (ev * a * p1, ev * p, p * a);
                        u02[gi] = l0 * y0;
                        u02[ai] = l2 * y2;
                        u1[hi] = l1 * y1;
                        let (d0, d2, d1) = (du02[gi], du02[ai], du1[hi]);
                        s0 += d0 * y0;
                        s2 += d2 * y2;
                        s1 += d1 * y1;
                        let (x0, x2, x1) = (l0 * d0, l2 * d2, l1 * d1);
                        de[hi] = x0 * a * p1 + x2 * p;
                        dga[ai] = x0 * ev * p1 + x1 * p;
                        dga[gi] = (x2 * ev + x1 * a) * p1 + x0 * ev * a * p2;
                    }
                    dlr[3 * r..3 * r + 3].copy_from_slice(&[s0, s1, s2]);
                }
                let (dgam, dem) = (Mat::new(&dga, c, 2 * dh), Mat::new(&de, c, dh));
                let mut dk = product(c, hd, Mat::new(&u02, c, 2 * dh), dgw.w02(d).t());
                mm(MatMut::new(&mut dk, c, hd), dgam, hw.w02(d).t(), true);
                let mut dv = product(c, hd, Mat::new(&u1, c, dh), dgw.w1(d));
                mm(MatMut::new(&mut dv, c, hd), dem, hw.w1(d), true);
                let dw1 = product(dh, hd, dem.t(), vb);
                let dw02 = product(hd, 2 * dh, kb.t(), dgam);
                (dk, dv, dlr, dw02, dw1)
            })
            .collect();
        let mut dw = vec![0f32; wv.len()];
        for h in 0..d.nh {
            let (mut dw02, mut dw1) = (vec![0f32; 2 * d.per_head()], vec![0f32; d.per_head()]);
            for (_, _, _, p02, p1) in all.iter().zip(&parts).filter(|(b, _)| b.0 == h).map(|(_, p)| p) {
                sum_into(&mut dw02, p02);
                sum_into(&mut dw1, p1);
            }
            write_head(&mut dw, d, h, &dw02, &dw1);
        }
        let mut dkv = vec![0f32; kv.elem_count()];
        let mut dlr = vec![0f32; lr.elem_count()];
        for (&(h, r0, r1), (dk, dv, dl, _, _)) in all.iter().zip(&parts) {
            scatter(&mut dkv, tk, t, h, r0, r1, self.k_col, dk, d.hd);
            scatter(&mut dkv, tk, t, h, r0, r1, self.v_col, dv, d.hd);
            scatter(&mut dlr, lr_rows, t, h, r0, r1, 0, dl, 3);
        }
        Ok((
            Some(Tensor::from_vec(dw, w.shape(), w.device())?),
            Some(Tensor::from_vec(dkv, kv.shape(), kv.device())?),
            Some(Tensor::from_vec(dlr, lr.shape(), lr.device())?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs;
    use super::*;
    use candle_core::{Device, Var};

    fn var(shape: (usize, usize, usize), scale: f64, offset: f64) -> Var {
        let t = (Tensor::randn(0f32, 1.0, shape, &Device::Cpu).unwrap() * scale).unwrap();
        Var::from_tensor(&(t + offset).unwrap()).unwrap()
    }

    /// Two heads and more tokens than one block, so the blocks' partial sums are exercised.
    const NH: usize = 2;
    const N: usize = BLOCK_ROWS + 37;
    const HD: usize = 8;
    const DH: usize = 12;

    fn weights() -> [Var; 3] {
        [var((NH, HD, DH), 0.5, 0.0), var((NH, DH, HD), 0.5, 0.0), var((NH, HD, DH), 0.5, 0.0)]
    }

    fn fast(w: &[Var; 3]) -> FastWeights {
        FastWeights { w0: w[0].as_tensor().clone(), w1: w[1].as_tensor().clone(), w2: w[2].as_tensor().clone() }
    }

    /// `sum_i <y_i, probe_i>`: a loss whose gradient reaches every output element.
    fn probe_loss(ys: &[&Tensor], probes: &[Tensor]) -> Tensor {
        let terms: Vec<Tensor> = ys.iter().zip(probes).map(|(y, p)| (*y * p).unwrap().sum_all().unwrap()).collect();
        Tensor::stack(&terms, 0).unwrap().sum_all().unwrap()
    }

    fn assert_close(what: &str, a: &Tensor, b: &Tensor) {
        let (diff, scale) = (max_abs(&(a - b).unwrap()), max_abs(b));
        assert!(scale > 0.0 && diff <= 2e-5 * scale, "{what}: {diff} (scale {scale})");
    }

    #[test]
    fn apply_matches_the_composed_network_in_values_and_gradients() {
        let w = weights();
        let x = var((NH, N, HD), 1.0, 0.0);
        let probe = Tensor::randn(0f32, 1.0, (NH, N, HD), &Device::Cpu).unwrap();
        let fused = apply(&fast(&w), x.as_tensor()).unwrap();
        let plain = crate::lact::apply_composed(&fast(&w), x.as_tensor()).unwrap();
        assert_close("f(x)", &fused, &plain);
        let gf = probe_loss(&[&fused], std::slice::from_ref(&probe)).backward().unwrap();
        let gp = probe_loss(&[&plain], std::slice::from_ref(&probe)).backward().unwrap();
        for (name, v) in [("w0", &w[0]), ("w1", &w[1]), ("w2", &w[2]), ("x", &x)] {
            assert_close(name, gf.get(v.as_tensor()).unwrap(), gp.get(v.as_tensor()).unwrap());
        }
    }

    #[test]
    fn update_gradients_match_the_composed_ones_in_values_and_second_derivatives() {
        let w = weights();
        let (k, v) = (var((NH, N, HD), 1.0, 0.0), var((NH, N, HD), 1.0, 0.0));
        let lr: Vec<Var> = (0..3).map(|_| var((NH, N, 1), 0.1, 0.3)).collect();
        let lrs = [lr[0].as_tensor(), lr[1].as_tensor(), lr[2].as_tensor()];
        let probes: Vec<Tensor> = [(NH, HD, DH), (NH, DH, HD), (NH, HD, DH)]
            .iter()
            .map(|&s| Tensor::randn(0f32, 1.0, s, &Device::Cpu).unwrap())
            .collect();
        let fused = dot_product_gradients(&fast(&w), k.as_tensor(), v.as_tensor(), lrs).unwrap();
        let plain = crate::lact::dot_product_gradients_composed(&fast(&w), k.as_tensor(), v.as_tensor(), lrs).unwrap();
        for (name, a, b) in [("G0", &fused.w0, &plain.w0), ("G1", &fused.w1, &plain.w1), ("G2", &fused.w2, &plain.w2)] {
            assert_close(name, a, b);
        }
        let gf = probe_loss(&[&fused.w0, &fused.w1, &fused.w2], &probes).backward().unwrap();
        let gp = probe_loss(&[&plain.w0, &plain.w1, &plain.w2], &probes).backward().unwrap();
        let named = [("w0", &w[0]), ("w1", &w[1]), ("w2", &w[2]), ("k", &k), ("v", &v)];
        for (name, t) in named.into_iter().chain([("lr0", &lr[0]), ("lr1", &lr[1]), ("lr2", &lr[2])]) {
            assert_close(name, gf.get(t.as_tensor()).unwrap(), gp.get(t.as_tensor()).unwrap());
        }
    }

    #[test]
    fn packed_ops_read_their_token_range_and_columns() {
        let w = weights();
        let t = N + 20;
        let (start, len) = (11, N);
        // The packed projection: q | k | v per head, and the rates side by side.
        let qkv = var((NH, t, 3 * HD), 1.0, 0.0);
        let lr = var((NH, t, 3), 0.1, 0.3);
        let p = PackedTokens { qkv: qkv.as_tensor().clone(), lr: lr.as_tensor().clone() };
        let part = |i: usize| qkv.as_tensor().narrow(1, start, len).unwrap().narrow(2, i * HD, HD).unwrap();
        let rate = |j: usize| lr.as_tensor().narrow(1, start, len).unwrap().narrow(2, j, 1).unwrap();
        let (rates, probe) =
            ([rate(0), rate(1), rate(2)], Tensor::randn(0f32, 1.0, (NH, len, HD), &Device::Cpu).unwrap());
        let probes: Vec<Tensor> = [(NH, HD, DH), (NH, DH, HD), (NH, HD, DH)]
            .iter()
            .map(|&s| Tensor::randn(0f32, 1.0, s, &Device::Cpu).unwrap())
            .collect();
        let y = apply_packed(&fast(&w), &p, start, len).unwrap();
        let y_plain = crate::lact::apply_composed(&fast(&w), &part(0).contiguous().unwrap()).unwrap();
        assert_close("f(q)", &y, &y_plain);
        let g = dot_product_gradients_packed(&fast(&w), &p, start, len).unwrap();
        let (k, v) = (part(1).contiguous().unwrap(), part(2).contiguous().unwrap());
        let g_plain =
            crate::lact::dot_product_gradients_composed(&fast(&w), &k, &v, [&rates[0], &rates[1], &rates[2]]).unwrap();
        for (name, a, b) in [("G0", &g.w0, &g_plain.w0), ("G1", &g.w1, &g_plain.w1), ("G2", &g.w2, &g_plain.w2)] {
            assert_close(name, a, b);
        }
        let loss = |y: &Tensor, g: &FastWeights| {
            (probe_loss(&[y], std::slice::from_ref(&probe)) + probe_loss(&[&g.w0, &g.w1, &g.w2], &probes)).unwrap()
        };
        let gf = loss(&y, &g).backward().unwrap();
        let gp = loss(&y_plain, &g_plain).backward().unwrap();
        for (name, t) in [("w0", &w[0]), ("w1", &w[1]), ("w2", &w[2]), ("qkv", &qkv), ("lr", &lr)] {
            assert_close(name, gf.get(t.as_tensor()).unwrap(), gp.get(t.as_tensor()).unwrap());
        }
        // Nothing outside the range or the columns read.
        let dq = gf.get(qkv.as_tensor()).unwrap();
        assert_eq!(max_abs(&dq.narrow(1, 0, start).unwrap()), 0.0);
        assert_eq!(max_abs(&dq.narrow(1, start + len, t - start - len).unwrap()), 0.0);
    }

    #[test]
    fn mismatched_shapes_are_errors() {
        let w = fast(&weights());
        let x = Tensor::zeros((NH, 5, HD + 1), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(apply(&w, &x).is_err());
        let k = Tensor::zeros((NH, 5, HD), candle_core::DType::F32, &Device::Cpu).unwrap();
        let lr = Tensor::zeros((NH, 4, 1), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(dot_product_gradients(&w, &k, &k, [&lr, &lr, &lr]).is_err());
    }
}
