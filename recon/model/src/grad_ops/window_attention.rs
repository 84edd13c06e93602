//! Window self-attention with q/k RMSNorm as one differentiable op, from the `[T, 3d]`
//! projection (q | k | v, head-major inside each; T = v windows of N tokens) to the heads
//! merged `[T, d]`.
//!
//! Composed, a block's attention is about 17 tensor ops between the two projections
//! (reshape, permute, three gathers made contiguous, two norms, the scores, their scaling
//! and softmax, the values' product, the merge of heads), most of them `[v, h, N, N]` or
//! `[v, h, N, hd]` buffers; in candle's backward each one's gradient is a zero-filled buffer
//! plus a sum, and these were a quarter of the elements of the training graph. This op
//! runs one view per rayon task and recomputes the small per-head products in the
//! backward. Per view and head, with `q = rms(q_raw) * wq`, `k = rms(k_raw) * wk`,
//! `P = softmax(q k^T / sqrt(hd))`, `O = P v`:
//!
//! - `dP = dO v^T`, `dv = P^T dO`, `dS = P * (dP - rowsum(dP * P))`;
//! - `dq = dS k / sqrt(hd)`, `dk = dS^T q / sqrt(hd)`;
//! - through each RMSNorm (`r = 1 / sqrt(mean(x^2) + eps)`, `g = dy * w`):
//!   `dx = r (g - x r^2 mean(g x))`, `dw = sum over rows, heads and views of dy x r`.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use ttt_kernels::{copy_to, gemm, rows, Mat, MatMut, Threads};

use super::{contiguous_f32, gradient_like, host_f32};

/// Window attention over `[T, 3d]` in `views` windows: `heads` heads of `head_dim`, RMSNorm
/// eps `eps` on q and k.
#[derive(Clone, Copy, Debug)]
pub struct WindowAttention {
    /// Windows (views); the tokens split evenly among them.
    pub views: usize,
    /// Heads.
    pub heads: usize,
    /// Width of a head.
    pub head_dim: usize,
    /// The q/k RMSNorm's epsilon.
    pub eps: f32,
}

/// Shapes of one call: views, tokens per view, heads, head width.
#[derive(Clone, Copy, Debug)]
struct Dims {
    v: usize,
    n: usize,
    h: usize,
    hd: usize,
}

impl Dims {
    fn d(&self) -> usize {
        self.h * self.hd
    }
}

/// One view's and head's forward state: normalised q and k, and the attention P.
struct HeadState {
    q_raw: Vec<f32>,
    k_raw: Vec<f32>,
    q: Vec<f32>,
    k: Vec<f32>,
    p: Vec<f32>,
}

impl WindowAttention {
    /// The attention output `[T, d]` of `qkv` `[T, 3d]` with the q and k norm weights
    /// `[head_dim]`, differentiable in all three (float32).
    pub fn apply(self, qkv: &Tensor, q_norm: &Tensor, k_norm: &Tensor) -> Result<Tensor> {
        qkv.contiguous()?.apply_op3(&q_norm.contiguous()?, &k_norm.contiguous()?, self)
    }

    fn dims(&self, l: &Layout) -> Result<Dims> {
        let (h, hd) = (self.heads, self.head_dim);
        let v = self.views;
        match l.dims() {
            &[t, c] if c == 3 * h * hd && h > 0 && hd > 0 && v > 0 && t % v == 0 => Ok(Dims { v, n: t / v, h, hd }),
            d => candle_core::bail!("window attention: qkv is {d:?}, expected [tokens of {v} views, {}]", 3 * h * hd),
        }
    }

    /// q, k normalised and P for view `view`, head `head` of `qkv` (one view's `[N, 3d]` rows).
    fn head_state(&self, qkv: Mat<'_>, d: Dims, head: usize, wq: &[f32], wk: &[f32]) -> HeadState {
        let (n, hd) = (d.n, d.hd);
        let block = |which: usize| qkv.block(0, n, which * d.d() + head * hd, hd);
        let mut st = HeadState {
            q_raw: vec![0f32; n * hd],
            k_raw: vec![0f32; n * hd],
            q: vec![0f32; n * hd],
            k: vec![0f32; n * hd],
            p: vec![0f32; n * n],
        };
        copy_to(block(0), &mut st.q_raw);
        copy_to(block(1), &mut st.k_raw);
        rows::rms_norm_serial(&st.q_raw, wq, self.eps, &mut st.q);
        rows::rms_norm_serial(&st.k_raw, wk, self.eps, &mut st.k);
        let scale = 1.0 / (hd as f32).sqrt();
        let (q, k) = (Mat::new(&st.q, n, hd), Mat::new(&st.k, n, hd));
        gemm(MatMut::new(&mut st.p, n, n), q, k.t(), None, scale, Threads::One);
        rows::softmax_serial(&mut st.p, n);
        st
    }

    fn weights<'a>(&self, s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
        let w = contiguous_f32(s, l, "window attention", what)?;
        if w.len() != self.head_dim {
            candle_core::bail!("window attention: {what} has {} values for heads of {}", w.len(), self.head_dim);
        }
        Ok(w)
    }
}

/// RMSNorm backward of one head's rows (`x` `[rows, w.len()]`, `dy` the same): writes dx
/// into `dx` and adds `dy x r` into `dw`.
fn rms_backward(x: &[f32], w: &[f32], dy: &[f32], eps: f32, mut dx: MatMut<'_>, dw: &mut [f32]) {
    let width = w.len();
    let mut row = vec![0f32; width];
    for (i, (xr, gr)) in x.chunks_exact(width).zip(dy.chunks_exact(width)).enumerate() {
        let ms = xr.iter().map(|v| v * v).sum::<f32>() / width as f32;
        let r = 1.0 / (ms + eps).sqrt();
        let mut gx = 0f32;
        for j in 0..width {
            gx += gr[j] * w[j] * xr[j];
            dw[j] += gr[j] * xr[j] * r;
        }
        let m = gx / width as f32;
        for j in 0..width {
            row[j] = r * (gr[j] * w[j] - xr[j] * r * r * m);
        }
        dx.set_row(i, &row);
    }
}

impl CustomOp3 for WindowAttention {
    fn name(&self) -> &'static str {
        "window-attention"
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
        let d = self.dims(l1)?;
        let qkv = contiguous_f32(s1, l1, "window attention", "qkv")?;
        let (wq, wk) = (self.weights(s2, l2, "the q norm")?, self.weights(s3, l3, "the k norm")?);
        let (n, hd, dd) = (d.n, d.hd, d.d());
        let mut out = vec![0f32; d.v * n * dd];
        if n > 0 {
            out.par_chunks_mut(n * dd).zip(qkv.par_chunks(n * 3 * dd)).for_each(|(dst, rows)| {
                let view = Mat::new(rows, n, 3 * dd);
                for head in 0..d.h {
                    let st = self.head_state(view, d, head, wq, wk);
                    let values = view.block(0, n, 2 * dd + head * hd, hd);
                    let o = MatMut::new(dst, n, dd).block(0, n, head * hd, hd);
                    gemm(o, Mat::new(&st.p, n, n), values, None, 1.0, Threads::One);
                }
            });
        }
        Ok((CpuStorage::F32(out), Shape::from((d.v * n, dd))))
    }

    fn bwd(
        &self,
        qkv: &Tensor,
        q_norm: &Tensor,
        k_norm: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let op = "window attention";
        let (qh, wqh, wkh, gh) =
            (host_f32(qkv, op)?, host_f32(q_norm, op)?, host_f32(k_norm, op)?, host_f32(grad, op)?);
        let (qv, wq, wk, dout) = (qh.slice(), wqh.slice(), wkh.slice(), gh.slice());
        let d = self.dims(qkv.layout())?;
        let n = d.n;
        let (hd, dd) = (d.hd, d.d());
        let scale = 1.0 / (hd as f32).sqrt();
        let mut dqkv = vec![0f32; qv.len()];
        // Per view: the partial gradients of the two norm weights.
        let partial: Vec<(Vec<f32>, Vec<f32>)> = if n == 0 {
            Vec::new()
        } else {
            dqkv.par_chunks_mut(n * 3 * dd)
                .zip(qv.par_chunks(n * 3 * dd))
                .zip(dout.par_chunks(n * dd))
                .map(|((dst, rows), dview)| {
                    let view = Mat::new(rows, n, 3 * dd);
                    let (mut dwq, mut dwk) = (vec![0f32; hd], vec![0f32; hd]);
                    let mut dp = vec![0f32; n * n];
                    let mut dq = vec![0f32; n * hd];
                    let mut dk = vec![0f32; n * hd];
                    for head in 0..d.h {
                        let st = self.head_state(view, d, head, wq, wk);
                        let dovw = Mat::new(dview, n, dd).block(0, n, head * hd, hd);
                        let values = view.block(0, n, 2 * dd + head * hd, hd);
                        let p = Mat::new(&st.p, n, n);
                        gemm(
                            MatMut::new(dst, n, 3 * dd).block(0, n, 2 * dd + head * hd, hd),
                            p.t(),
                            dovw,
                            None,
                            1.0,
                            Threads::One,
                        );
                        gemm(MatMut::new(&mut dp, n, n), dovw, values.t(), None, 1.0, Threads::One);
                        // dS = P * (dP - rowsum(dP * P)), in place of dP.
                        for (dr, pr) in dp.chunks_exact_mut(n).zip(st.p.chunks_exact(n)) {
                            let c: f32 = dr.iter().zip(pr).map(|(a, b)| a * b).sum();
                            for (x, &pv) in dr.iter_mut().zip(pr) {
                                *x = pv * (*x - c);
                            }
                        }
                        let ds = Mat::new(&dp, n, n);
                        gemm(MatMut::new(&mut dq, n, hd), ds, Mat::new(&st.k, n, hd), None, scale, Threads::One);
                        gemm(MatMut::new(&mut dk, n, hd), ds.t(), Mat::new(&st.q, n, hd), None, scale, Threads::One);
                        let qcols = MatMut::new(dst, n, 3 * dd).block(0, n, head * hd, hd);
                        rms_backward(&st.q_raw, wq, &dq, self.eps, qcols, &mut dwq);
                        let kcols = MatMut::new(dst, n, 3 * dd).block(0, n, dd + head * hd, hd);
                        rms_backward(&st.k_raw, wk, &dk, self.eps, kcols, &mut dwk);
                    }
                    (dwq, dwk)
                })
                .collect()
        };
        let (mut dwq, mut dwk) = (vec![0f32; hd], vec![0f32; hd]);
        for (pq, pk) in &partial {
            for j in 0..hd {
                dwq[j] += pq[j];
                dwk[j] += pk[j];
            }
        }
        Ok((gradient_like(dqkv, qkv)?, gradient_like(dwq, q_norm)?, gradient_like(dwk, k_norm)?))
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs;
    use super::*;
    use crate::attention::SelfAttention;
    use candle_core::{DType, Device, Var};

    fn var(shape: &[usize], offset: f64) -> Var {
        let t = Tensor::randn(0f32, 1.0, shape, &Device::Cpu).unwrap();
        Var::from_tensor(&(t + offset).unwrap()).unwrap()
    }

    #[test]
    fn values_and_gradients_match_the_composed_attention() {
        let (v, n, h, hd) = (3, 7, 2, 4);
        let qkv = var(&[v * n, 3 * h * hd], 0.0);
        let (wq, wk) = (var(&[hd], 1.0), var(&[hd], 1.0));
        let probe = Tensor::randn(0f32, 1.0, (v * n, h * hd), &Device::Cpu).unwrap();
        let op = WindowAttention { views: v, heads: h, head_dim: hd, eps: f32::EPSILON };
        let fused = op.apply(qkv.as_tensor(), wq.as_tensor(), wk.as_tensor()).unwrap();
        let plain = SelfAttention::attend_composed(qkv.as_tensor(), v, wq.as_tensor(), wk.as_tensor(), hd).unwrap();
        let (diff, scale) = (max_abs(&(&fused - &plain).unwrap()), max_abs(&plain));
        assert!(diff < 1e-5 * scale, "forward: {diff} (scale {scale})");
        let gf = (&fused * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (&plain * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, t) in [("qkv", &qkv), ("q norm", &wq), ("k norm", &wk)] {
            let (a, b) = (gf.get(t.as_tensor()).unwrap(), gp.get(t.as_tensor()).unwrap());
            let (diff, scale) = (max_abs(&(a - b).unwrap()), max_abs(b));
            assert!(scale > 0.0 && diff < 2e-5 * scale, "{name}: {diff} (scale {scale})");
        }
    }

    #[test]
    fn mismatched_shapes_are_errors() {
        let dev = Device::Cpu;
        let op = WindowAttention { views: 2, heads: 2, head_dim: 4, eps: f32::EPSILON };
        let w = Tensor::ones(4, DType::F32, &dev).unwrap();
        let qkv = Tensor::zeros((10, 23), DType::F32, &dev).unwrap();
        assert!(op.apply(&qkv, &w, &w).is_err());
        // 11 tokens do not split into 2 views.
        assert!(op.apply(&Tensor::zeros((11, 24), DType::F32, &dev).unwrap(), &w, &w).is_err());
        let qkv = Tensor::zeros((10, 24), DType::F32, &dev).unwrap();
        let w3 = Tensor::ones(3, DType::F32, &dev).unwrap();
        assert!(op.apply(&qkv, &w3, &w).is_err());
        assert!(op.apply(&qkv, &w, &w).is_ok());
    }
}
