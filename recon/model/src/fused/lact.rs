//! The LaCT update and apply on flat buffers: the fast network's forward, the hand-derived
//! gradients in one element-wise pass, Newton-Schulz by three GEMMs per step, and the
//! column renormalisation, head by head, without intermediate tensors.
//!
//! Inputs live in the layer's fused `[T, 3d]` buffer (q | k | v, each head a column block
//! of width hd), so head h's k is the block at column d + h*hd with row stride 3d.

use candle_core::{Result, Tensor};
use ttt_kernels::{act, gemm, rows, Mat, MatMut, Threads};

use super::host;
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
pub(crate) fn newton_schulz(g: &[f32], r: usize, c: usize, steps: usize) -> Vec<f32> {
    let transpose = r > c;
    let (m, n) = if transpose { (c, r) } else { (r, c) };
    let mut x = if transpose { transposed(g, r, c) } else { g.to_vec() };
    let denom = rows::sum_of_squares(&x).sqrt() + 1e-7;
    act::div_scalar(&mut x, denom);
    let (a, b, cc) = NS_COEFFS;
    let (a, b, cc) = (a as f32, b as f32, cc as f32);
    let mut am = vec![0f32; m * m];
    let mut bm = vec![0f32; m * m];
    let mut xn = vec![0f32; m * n];
    for _ in 0..steps {
        let xv = Mat::new(&x, m, n);
        gemm(MatMut::new(&mut am, m, m), xv, xv.t(), None, 1.0, Threads::Auto);
        bm.copy_from_slice(&am);
        let av = Mat::new(&am, m, m);
        gemm(MatMut::new(&mut bm, m, m), av, av, Some(b), cc, Threads::Auto);
        xn.copy_from_slice(&x);
        gemm(MatMut::new(&mut xn, m, n), Mat::new(&bm, m, m), Mat::new(&x, m, n), Some(a), 1.0, Threads::Auto);
        std::mem::swap(&mut x, &mut xn);
    }
    if transpose {
        transposed(&x, m, n)
    } else {
        x
    }
}

fn transposed(x: &[f32], r: usize, c: usize) -> Vec<f32> {
    let mut t = vec![0f32; x.len()];
    for i in 0..r {
        for j in 0..c {
            t[j * r + i] = x[i * c + j];
        }
    }
    t
}

/// One update on tokens `[start, start+len)`: W <- renorm(W + NS(G)) for each head
/// (float32 Newton-Schulz, no selective update: callers check both).
pub(crate) fn update(
    state: &mut LactState,
    qkv: &[f32],
    lr: &[f32],
    dims: LactDims,
    start: usize,
    len: usize,
    steps: usize,
) -> Result<()> {
    let [a0, a1, a2] = updated(state, qkv, lr, dims, start, len, steps)?;
    let dev = state.weights.w0.device().clone();
    state.weights = FastWeights {
        w0: Tensor::from_vec(a0, state.weights.w0.shape(), &dev)?,
        w1: Tensor::from_vec(a1, state.weights.w1.shape(), &dev)?,
        w2: Tensor::from_vec(a2, state.weights.w2.shape(), &dev)?,
    };
    Ok(())
}

/// The three updated weight buffers of [`update`].
fn updated(
    state: &LactState,
    qkv: &[f32],
    lr: &[f32],
    dims: LactDims,
    start: usize,
    len: usize,
    steps: usize,
) -> Result<[Vec<f32>; 3]> {
    let LactDims { nh, hd, dh, .. } = dims;
    let (w0, w1, w2) = (host(&state.weights.w0)?, host(&state.weights.w1)?, host(&state.weights.w2)?);
    let (n0, n1, n2) = (host(&state.init_norms.w0)?, host(&state.init_norms.w1)?, host(&state.init_norms.w2)?);
    let (w0, w1, w2) = (w0.slice(), w1.slice(), w2.slice());
    let mut next = [w0.to_vec(), w1.to_vec(), w2.to_vec()];
    let mut g = vec![0f32; len * dh];
    let mut a = vec![0f32; len * dh];
    let mut e = vec![0f32; len * dh];
    for h in 0..nh {
        let (k, v) = (dims.qkv(qkv, 1, h, start, len), dims.qkv(qkv, 2, h, start, len));
        let m = hd * dh;
        let w0h = Mat::new(&w0[h * m..(h + 1) * m], hd, dh);
        let w1h = Mat::new(&w1[h * m..(h + 1) * m], dh, hd);
        let w2h = Mat::new(&w2[h * m..(h + 1) * m], hd, dh);
        gemm(MatMut::new(&mut g, len, dh), k, w0h, None, 1.0, Threads::Auto);
        gemm(MatMut::new(&mut a, len, dh), k, w2h, None, 1.0, Threads::Auto);
        gemm(MatMut::new(&mut e, len, dh), v, w1h.t(), None, 1.0, Threads::Auto);
        let rates: Vec<[f32; 3]> = (start..start + len)
            .map(|t| {
                let r = &lr[t * 3 * nh + 3 * h..t * 3 * nh + 3 * h + 3];
                [r[0], r[1], r[2]]
            })
            .collect();
        act::lact_gradient_chain(&mut g, &mut a, &mut e, &rates, dh);
        // G0 = k^T (lr0 e_g), G1 = (lr1 hidden)^T v, G2 = k^T (lr2 e_a).
        let mut grads = [vec![0f32; m], vec![0f32; m], vec![0f32; m]];
        gemm(MatMut::new(&mut grads[0], hd, dh), k.t(), Mat::new(&g, len, dh), None, 1.0, Threads::Auto);
        gemm(MatMut::new(&mut grads[1], dh, hd), Mat::new(&a, len, dh).t(), v, None, 1.0, Threads::Auto);
        gemm(MatMut::new(&mut grads[2], hd, dh), k.t(), Mat::new(&e, len, dh), None, 1.0, Threads::Auto);
        let shapes = [(hd, dh), (dh, hd), (hd, dh)];
        let norms = [n0.slice(), n1.slice(), n2.slice()];
        for (i, grad) in grads.iter().enumerate() {
            let (r, c) = shapes[i];
            let ns = newton_schulz(grad, r, c, steps);
            let w = &mut next[i][h * m..(h + 1) * m];
            act::add_assign(w, &ns);
            rows::renormalize_columns(w, c, &norms[i][h * c..(h + 1) * c], 1e-5);
        }
    }
    Ok(next)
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
) -> Result<()> {
    let LactDims { d, nh, hd, dh, .. } = dims;
    let (w0, w1, w2) = (host(&weights.w0)?, host(&weights.w1)?, host(&weights.w2)?);
    let (w0, w1, w2) = (w0.slice(), w1.slice(), w2.slice());
    let mut g = vec![0f32; len * dh];
    let mut a = vec![0f32; len * dh];
    let out_rows = out.len() / d;
    for h in 0..nh {
        let q = dims.qkv(qkv, 0, h, start, len);
        let m = hd * dh;
        gemm(MatMut::new(&mut g, len, dh), q, Mat::new(&w0[h * m..(h + 1) * m], hd, dh), None, 1.0, Threads::Auto);
        gemm(MatMut::new(&mut a, len, dh), q, Mat::new(&w2[h * m..(h + 1) * m], hd, dh), None, 1.0, Threads::Auto);
        act::swiglu(&mut g, &a);
        let dst = MatMut::new(out, out_rows, d).block(out_row, len, h * hd, hd);
        gemm(dst, Mat::new(&g, len, dh), Mat::new(&w1[h * m..(h + 1) * m], dh, hd), None, 1.0, Threads::Auto);
    }
    Ok(())
}
