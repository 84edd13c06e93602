//! The LaCT update and apply on flat buffers: the fast network's forward, the hand-derived
//! gradients in one element-wise pass, Newton-Schulz by three GEMMs per step, and the
//! column renormalisation, head by head, without intermediate tensors.
//!
//! Inputs live in the layer's fused `[T, 3d]` buffer (q | k | v, each head a column block
//! of width hd), so head h's k is the block at column d + h*hd with row stride 3d.

use candle_core::{Result, Tensor};
use rayon::prelude::*;
use ttt_kernels::amx::{gemm_bf16, gemm_bf16_xxt, round_bf16, round_bf16_slice};
use ttt_kernels::{act, copy_to, gemm, rows, Mat, MatMut, Threads};

use super::host;
use crate::config::{FastWeightPrecision, NsPrecision};
use crate::lact::{FastWeights, LactState, NS_COEFFS};

/// Shapes of one LaCT layer's fused inputs.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LactDims {
    /// Tokens in the buffer.
    pub t: usize,
    /// Model width.
    pub d: usize,
    /// Heads, head width, hidden width of the fast network.
    pub nh: usize,
    pub hd: usize,
    pub dh: usize,
}

impl LactDims {
    fn qkv<'a>(&self, qkv: &'a [f32], which: usize, head: usize, start: usize, len: usize) -> Mat<'a> {
        Mat::new(qkv, self.t, 3 * self.d).block(start, len, which * self.d + head * self.hd, self.hd)
    }
}

/// NS(G) for one `[r, c]` matrix: X = G/(|G|_F + 1e-7), then `steps` times
/// A = X X^T, B = bA + cA A, X = aX + B X, on the wide orientation (r <= c).
pub(crate) fn newton_schulz(g: Mat<'_>, steps: usize) -> Vec<f32> {
    let (mut x, m, n) = wide(g);
    let denom = rows::sum_of_squares(&x).sqrt() + 1e-7;
    act::div_scalar(&mut x, denom);
    let (a, b, cc) = NS_COEFFS;
    let (a, b, cc) = (a as f32, b as f32, cc as f32);
    let mut am = vec![0f32; m * m];
    let mut bm = vec![0f32; m * m];
    let mut xn = vec![0f32; m * n];
    for _ in 0..steps {
        let xv = Mat::new(&x, m, n);
        // A = X X^T and A A are symmetric: only their upper blocks are computed.
        symmetric_product(&mut am, xv, xv.t(), None, 1.0);
        bm.copy_from_slice(&am);
        let av = Mat::new(&am, m, m);
        symmetric_product(&mut bm, av, av, Some(b), cc);
        xn.copy_from_slice(&x);
        gemm(MatMut::new(&mut xn, m, n), Mat::new(&bm, m, m), Mat::new(&x, m, n), Some(a), 1.0, Threads::Auto);
        std::mem::swap(&mut x, &mut xn);
    }
    back_to(g, x, m, n)
}

/// G copied in its wide orientation (`m <= n`, transposed when G is tall): (X, m, n).
fn wide(g: Mat<'_>) -> (Vec<f32>, usize, usize) {
    let (r, c) = (g.rows(), g.cols());
    let (m, n) = (r.min(c), r.max(c));
    let mut x = vec![0f32; m * n];
    copy_to(if r > c { g.t() } else { g }, &mut x);
    (x, m, n)
}

/// The wide `[m, n]` result in G's own orientation.
fn back_to(g: Mat<'_>, x: Vec<f32>, m: usize, n: usize) -> Vec<f32> {
    if g.rows() > g.cols() {
        let mut t = vec![0f32; x.len()];
        copy_to(Mat::new(&x, m, n).t(), &mut t);
        t
    } else {
        x
    }
}

/// Smallest side of the diagonal blocks of [`symmetric_product`] (at most 4 a side):
/// small enough that skipping the lower blocks saves work, large enough that each
/// block's GEMM stays efficient.
const SYM_BLOCK: usize = 128;

/// `dst = alpha*dst + beta*l@r` for a product known to be symmetric (m x m): the blocks on
/// and above the diagonal are computed, in parallel, one thread each, and mirrored. With
/// 4 blocks a side this is 10 of 16 block products (Newton-Schulz at the official size
/// spends most of its time here).
fn symmetric_product(dst: &mut [f32], l: Mat<'_>, r: Mat<'_>, alpha: Option<f32>, beta: f32) {
    let m = l.rows();
    let nb = (m / SYM_BLOCK).clamp(1, 4);
    if nb == 1 {
        gemm(MatMut::new(dst, m, m), l, r, alpha, beta, Threads::Auto);
        return;
    }
    let edge = |b: usize| b * m / nb;
    let pairs: Vec<(usize, usize)> = (0..nb).flat_map(|i| (i..nb).map(move |j| (i, j))).collect();
    let src: &[f32] = dst;
    let blocks: Vec<Vec<f32>> = pairs
        .par_iter()
        .map(|&(i, j)| {
            let (r0, r1, c0, c1) = (edge(i), edge(i + 1), edge(j), edge(j + 1));
            let mut out = vec![0f32; (r1 - r0) * (c1 - c0)];
            if alpha.is_some() {
                copy_to(Mat::new(src, m, m).block(r0, r1 - r0, c0, c1 - c0), &mut out);
            }
            let lb = l.block(r0, r1 - r0, 0, l.cols());
            let rb = r.block(0, r.rows(), c0, c1 - c0);
            gemm(MatMut::new(&mut out, r1 - r0, c1 - c0), lb, rb, alpha, beta, Threads::One);
            out
        })
        .collect();
    for (&(i, j), out) in pairs.iter().zip(&blocks) {
        let (r0, r1, c0, c1) = (edge(i), edge(i + 1), edge(j), edge(j + 1));
        let w = c1 - c0;
        for (a, row) in (r0..r1).zip(out.chunks_exact(w)) {
            dst[a * m + c0..a * m + c1].copy_from_slice(row);
            if i != j {
                for (b, &v) in (c0..c1).zip(row) {
                    dst[b * m + a] = v;
                }
            }
        }
    }
}

/// NS(G) with every operation's result rounded to bfloat16, as the official code runs it
/// (`lact::newton_schulz` with `NsPrecision::Bf16` is the op-by-op reference); the three
/// products run as bf16 GEMMs with float32 accumulation, on AMX tiles where the CPU has them.
pub(crate) fn newton_schulz_bf16(g: Mat<'_>, steps: usize) -> Vec<f32> {
    let (mut x, m, n) = wide(g);
    round_bf16_slice(&mut x);
    let norm = round_bf16(rows::sum_of_squares(&x).sqrt());
    let denom = round_bf16(norm + 1e-7);
    map(&mut x, |v| v / denom);
    let (a, b, cc) = NS_COEFFS;
    let (a, b, cc) = (a as f32, b as f32, cc as f32);
    let mut am = vec![0f32; m * m];
    let mut ca = vec![0f32; m * m];
    let mut bm = vec![0f32; m * m];
    let mut bx = vec![0f32; m * n];
    for _ in 0..steps {
        let xv = Mat::new(&x, m, n);
        // X X^T from its upper blocks; (cA) A in full, as its two halves round differently.
        gemm_bf16_xxt(MatMut::new(&mut am, m, m), xv);
        round_bf16_slice(&mut am);
        // B = b*A + (c*A) @ A, in the official evaluation order, each result rounded.
        zip_map(&mut ca, &am, |_, v| cc * v);
        gemm_bf16(MatMut::new(&mut bm, m, m), Mat::new(&ca, m, m), Mat::new(&am, m, m));
        zip_map(&mut bm, &am, |o, v| round_bf16(b * v) + round_bf16(o));
        gemm_bf16(MatMut::new(&mut bx, m, n), Mat::new(&bm, m, m), Mat::new(&x, m, n));
        zip_map(&mut x, &bx, |o, v| round_bf16(a * o) + round_bf16(v));
    }
    back_to(g, x, m, n)
}

/// `x <- bf16(f(x))` element-wise.
fn map(x: &mut [f32], f: impl Fn(f32) -> f32 + Sync) {
    x.par_chunks_mut(1 << 14).for_each(|c| c.iter_mut().for_each(|v| *v = round_bf16(f(*v))));
}

/// `out <- bf16(f(out, y))` element-wise.
fn zip_map(out: &mut [f32], y: &[f32], f: impl Fn(f32, f32) -> f32 + Sync) {
    out.par_chunks_mut(1 << 14)
        .zip(y.par_chunks(1 << 14))
        .for_each(|(o, y)| o.iter_mut().zip(y).for_each(|(o, &y)| *o = round_bf16(f(*o, y))));
}

/// NS in the configured precision.
pub(crate) fn orthogonalize(g: Mat<'_>, steps: usize, precision: NsPrecision) -> Vec<f32> {
    match precision {
        NsPrecision::F32 => newton_schulz(g, steps),
        NsPrecision::Bf16 => newton_schulz_bf16(g, steps),
    }
}

/// `[w0 | w2]` of one head, `[hd, 2 dh]`: both fast-network inputs in one GEMM.
fn side_by_side(w0: &[f32], w2: &[f32], hd: usize, dh: usize) -> Vec<f32> {
    let mut out = vec![0f32; hd * 2 * dh];
    for (i, row) in out.chunks_exact_mut(2 * dh).enumerate() {
        row[..dh].copy_from_slice(&w0[i * dh..(i + 1) * dh]);
        row[dh..].copy_from_slice(&w2[i * dh..(i + 1) * dh]);
    }
    out
}

/// One update on tokens `[start, start+len)`: W <- renorm(W + NS(G)) for each head
/// (no selective update: callers check).
pub(crate) fn update(
    state: &mut LactState,
    qkv: &[f32],
    lr: &[f32],
    dims: LactDims,
    start: usize,
    len: usize,
    steps: usize,
    precision: NsPrecision,
    products: FastWeightPrecision,
) -> Result<()> {
    // The new weights, computed while the old ones are borrowed from their tensors.
    let [a0, a1, a2] = {
        let LactDims { nh, hd, dh, .. } = dims;
        let (w0, w1, w2) = (host(&state.weights.w0)?, host(&state.weights.w1)?, host(&state.weights.w2)?);
        let (n0, n1, n2) = (host(&state.init_norms.w0)?, host(&state.init_norms.w1)?, host(&state.init_norms.w2)?);
        let (w0, w1, w2) = (w0.slice(), w1.slice(), w2.slice());
        let mut next = [w0.to_vec(), w1.to_vec(), w2.to_vec()];
        let m = hd * dh;
        // Per head: [G0 | G2] (`[hd, 2dh]`) then G1 (`[dh, hd]`), all heads in one buffer so a
        // sharded pass sums them over the ranks in one call.
        let mut grads = vec![0f32; nh * 3 * m];
        if len > 0 {
            let mut ga = vec![0f32; len * 2 * dh];
            let mut e = vec![0f32; len * dh];
            for (h, g) in grads.chunks_exact_mut(3 * m).enumerate() {
                let (k, v) = (dims.qkv(qkv, 1, h, start, len), dims.qkv(qkv, 2, h, start, len));
                let w02 = side_by_side(&w0[h * m..(h + 1) * m], &w2[h * m..(h + 1) * m], hd, dh);
                let w1h = Mat::new(&w1[h * m..(h + 1) * m], dh, hd);
                product(MatMut::new(&mut ga, len, 2 * dh), k, Mat::new(&w02, hd, 2 * dh), products);
                product(MatMut::new(&mut e, len, dh), v, w1h.t(), products);
                let rates: Vec<[f32; 3]> = (start..start + len)
                    .map(|t| {
                        let r = &lr[t * 3 * nh + 3 * h..t * 3 * nh + 3 * h + 3];
                        [r[0], r[1], r[2]]
                    })
                    .collect();
                act::lact_gradient_chain(&mut ga, &mut e, &rates, dh);
                // [G0 | G2] = k^T [lr0 e_g | lr2 e_a], G1 = (lr1 hidden)^T v.
                let (g02, g1) = g.split_at_mut(2 * m);
                product(MatMut::new(g02, hd, 2 * dh), k.t(), Mat::new(&ga, len, 2 * dh), products);
                product(MatMut::new(g1, dh, hd), Mat::new(&e, len, dh).t(), v, products);
            }
        }
        if let Some(c) = &state.collective {
            c.all_reduce_sum(&mut grads)?;
        }
        for (h, g) in grads.chunks_exact(3 * m).enumerate() {
            let g02v = Mat::new(&g[..2 * m], hd, 2 * dh);
            let grads = [g02v.block(0, hd, 0, dh), Mat::new(&g[2 * m..], dh, hd), g02v.block(0, hd, dh, dh)];
            let norms = [n0.slice(), n1.slice(), n2.slice()];
            for (i, grad) in grads.into_iter().enumerate() {
                let c = grad.cols();
                let ns = orthogonalize(grad, steps, precision);
                let w = &mut next[i][h * m..(h + 1) * m];
                act::add_assign(w, &ns);
                rows::renormalize_columns(w, c, &norms[i][h * c..(h + 1) * c], 1e-5);
            }
        }
        next
    };
    let dev = state.weights.w0.device().clone();
    state.weights = FastWeights {
        w0: Tensor::from_vec(a0, state.weights.w0.shape(), &dev)?,
        w1: Tensor::from_vec(a1, state.weights.w1.shape(), &dev)?,
        w2: Tensor::from_vec(a2, state.weights.w2.shape(), &dev)?,
    };
    state.verify_across_ranks()
}

/// `f(q) = (silu(q w0) * (q w2)) w1` for tokens `[start, start+len)`, written to rows
/// `out_row..out_row+len` of `out` `[rows, d]` (heads side by side, as the merge lays them).
pub(crate) fn apply(
    weights: &FastWeights,
    qkv: &[f32],
    dims: LactDims,
    start: usize,
    len: usize,
    out: &mut [f32],
    out_row: usize,
    products: FastWeightPrecision,
) -> Result<()> {
    let LactDims { d, nh, hd, dh, .. } = dims;
    let (w0, w1, w2) = (host(&weights.w0)?, host(&weights.w1)?, host(&weights.w2)?);
    let (w0, w1, w2) = (w0.slice(), w1.slice(), w2.slice());
    let mut ga = vec![0f32; len * 2 * dh];
    let out_rows = out.len() / d;
    for h in 0..nh {
        let q = dims.qkv(qkv, 0, h, start, len);
        let m = hd * dh;
        let w02 = side_by_side(&w0[h * m..(h + 1) * m], &w2[h * m..(h + 1) * m], hd, dh);
        product(MatMut::new(&mut ga, len, 2 * dh), q, Mat::new(&w02, hd, 2 * dh), products);
        act::swiglu(&mut ga, dh);
        let hidden = Mat::new(&ga, len, 2 * dh).block(0, len, 0, dh);
        let dst = MatMut::new(out, out_rows, d).block(out_row, len, h * hd, hd);
        product(dst, hidden, Mat::new(&w1[h * m..(h + 1) * m], dh, hd), products);
    }
    Ok(())
}

/// `dst = a @ b` in the fast-weight products' precision.
fn product(dst: MatMut<'_>, a: Mat<'_>, b: Mat<'_>, precision: FastWeightPrecision) {
    match precision {
        FastWeightPrecision::F32 => gemm(dst, a, b, None, 1.0, Threads::Auto),
        FastWeightPrecision::Bf16 => gemm_bf16(dst, a, b),
    }
}
