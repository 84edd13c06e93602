//! `y = x W^T` (a dense layer, PyTorch weight layout `[out, in]`) as one differentiable op.
//!
//! candle's matmul records the weight's transpose and the product as two nodes, and its
//! backward makes `dy W` and `x^T dy` through two more matmuls plus the transposes'
//! copies. This op runs the three products on `ttt_kernels::gemm` over fixed blocks of
//! `BLOCK_ROWS` token rows, one block per rayon task (the training step's products,
//! 768 x 64 x 64-256, are below the size where one GEMM pays for two threads):
//! `y = x W^T` and `dx = dy W` block by block, and `dW = dy^T x` as per-block partial sums
//! added in block order, so the result does not depend on the number of cores.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use ttt_kernels::{Mat, MatMut};

use super::{contiguous_f32, gradient_like, host_f32, mm, product, sum_into, BLOCK_ROWS};

/// The dense layer `x [T, in] @ w[out, in]^T -> [T, out]`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Linear;

impl Linear {
    /// `x @ w^T` for float32 `x [T, in]` and `w [out, in]`, differentiable in both.
    pub fn apply(x: &Tensor, w: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op2(&w.contiguous()?, Linear)
    }
}

/// `dst[T, n] = a[T, k] @ b[k, n]` with `a`'s rows in blocks, one task each.
fn row_blocks(dst: &mut [f32], a: &[f32], b: Mat<'_>, k: usize, n: usize) {
    dst.par_chunks_mut(BLOCK_ROWS * n).zip(a.par_chunks(BLOCK_ROWS * k)).for_each(|(d, a)| {
        let rows = a.len() / k;
        mm(MatMut::new(d, rows, n), Mat::new(a, rows, k), b, false);
    });
}

impl CustomOp2 for Linear {
    fn name(&self) -> &'static str {
        "linear"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, w) = (contiguous_f32(s1, l1, "linear", "x")?, contiguous_f32(s2, l2, "linear", "w")?);
        let (Ok((t, k)), Ok((n, kw))) = (l1.shape().dims2(), l2.shape().dims2()) else {
            candle_core::bail!("linear: x must be [T, in] and w [out, in], got {:?} and {:?}", l1.dims(), l2.dims());
        };
        if k != kw {
            candle_core::bail!("linear: x is [{t}, {k}] but w is [{n}, {kw}]");
        }
        let mut y = vec![0f32; t * n];
        if k > 0 {
            row_blocks(&mut y, x, Mat::new(w, n, k).t(), k, n);
        }
        Ok((CpuStorage::F32(y), Shape::from((t, n))))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _res: &Tensor, dy: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (t, k) = x.dims2()?;
        let n = w.dim(0)?;
        let (xs, ws, dys) = (host_f32(x, "linear")?, host_f32(w, "linear")?, host_f32(dy, "linear")?);
        let (xs, ws, dys) = (xs.slice(), ws.slice(), dys.slice());
        // dx = dy W: [T, n] @ [n, k].
        let mut dx = vec![0f32; t * k];
        if n > 0 && k > 0 {
            row_blocks(&mut dx, dys, Mat::new(ws, n, k), n, k);
        }
        // dW = dy^T x: [n, T] @ [T, k], a partial sum per block of rows, added in block order.
        let parts: Vec<Vec<f32>> = dys
            .par_chunks(BLOCK_ROWS * n.max(1))
            .zip(xs.par_chunks(BLOCK_ROWS * k.max(1)))
            .map(|(dy, x)| {
                let rows = x.len() / k.max(1);
                if n == 0 || k == 0 {
                    return vec![0f32; n * k];
                }
                product(n, k, Mat::new(dy, rows, n).t(), Mat::new(x, rows, k))
            })
            .collect();
        let mut dw = vec![0f32; n * k];
        for part in &parts {
            sum_into(&mut dw, part);
        }
        Ok((gradient_like(dx, x)?, gradient_like(dw, w)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grad_ops::max_abs;
    use candle_core::{DType, Device, Var};

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        max_abs(&(a - b).unwrap())
    }

    #[test]
    fn values_and_gradients_match_candles_matmul() {
        let dev = Device::Cpu;
        // 450 rows: two full blocks and a short third one.
        let x0 = Tensor::randn(0f32, 1.0, (450, 24), &dev).unwrap();
        let w0 = Tensor::randn(0f32, 0.3, (40, 24), &dev).unwrap();
        let probe = Tensor::randn(0f32, 1.0, (450, 40), &dev).unwrap();
        let (x, w) = (Var::from_tensor(&x0).unwrap(), Var::from_tensor(&w0).unwrap());
        let fused = Linear::apply(x.as_tensor(), w.as_tensor()).unwrap();
        let plain = x.as_tensor().matmul(&w.as_tensor().t().unwrap()).unwrap();
        assert!(max_diff(&fused, &plain) < 1e-5, "forward: {}", max_diff(&fused, &plain));
        let gf = (&fused * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (&plain * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in [("x", &x), ("w", &w)] {
            let (a, b) = (gf.get(v.as_tensor()).unwrap(), gp.get(v.as_tensor()).unwrap());
            let scale = max_abs(b);
            assert!(scale > 0.0);
            assert!(max_diff(a, b) < 1e-5 * scale, "d{name}: {} (scale {scale})", max_diff(a, b));
        }
    }

    #[test]
    fn mismatched_shapes_and_dtypes_are_errors() {
        let dev = Device::Cpu;
        let x = Tensor::zeros((4, 8), DType::F32, &dev).unwrap();
        assert!(Linear::apply(&x, &Tensor::zeros((3, 7), DType::F32, &dev).unwrap()).is_err());
        assert!(Linear::apply(&x, &Tensor::zeros(8, DType::F32, &dev).unwrap()).is_err());
        let x64 = x.to_dtype(DType::F64).unwrap();
        assert!(Linear::apply(&x64, &Tensor::zeros((3, 8), DType::F64, &dev).unwrap()).is_err());
    }
}
