//! Softmax over the last axis as one differentiable op.
//!
//! `candle_nn::ops::softmax` is composed (max, subtract, exp, sum, divide) and its
//! backward about three times as many ops, each a buffer the size of the attention
//! scores. This op runs the forward with `ttt_kernels::rows::softmax_serial` and the
//! backward in one pass a row: `dx = y * (dy - <dy, y>)`.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{contiguous_f32, gradient_like, host_f32};

/// Rows per rayon task: an attention row is a few hundred values.
const ROWS_PER_TASK: usize = 64;

/// Softmax over the last axis (float32), differentiable.
#[derive(Clone, Copy, Debug)]
pub struct SoftmaxLastDim;

impl SoftmaxLastDim {
    /// softmax(x) over its last axis.
    pub fn apply(self, x: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op1(self)
    }
}

impl CustomOp1 for SoftmaxLastDim {
    fn name(&self) -> &'static str {
        "softmax-last-dim"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s, l, "softmax", "x")?;
        let width = l.dims().last().copied().unwrap_or(0);
        let mut y = x.to_vec();
        if width > 0 {
            y.par_chunks_mut(width * ROWS_PER_TASK).for_each(|rows| ttt_kernels::rows::softmax_serial(rows, width));
        }
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let width = arg.dims().last().copied().unwrap_or(0);
        let y = host_f32(res, "softmax")?;
        let y = y.slice();
        let mut dx = host_f32(grad_res, "softmax")?.slice().to_vec();
        if width > 0 {
            dx.par_chunks_mut(width * ROWS_PER_TASK).zip(y.par_chunks(width * ROWS_PER_TASK)).for_each(|(d, y)| {
                for (dr, yr) in d.chunks_exact_mut(width).zip(y.chunks_exact(width)) {
                    let dot: f32 = dr.iter().zip(yr).map(|(a, b)| a * b).sum();
                    for (dv, &yv) in dr.iter_mut().zip(yr) {
                        *dv = yv * (*dv - dot);
                    }
                }
            });
        }
        gradient_like(dx, arg)
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs;
    use super::*;
    use candle_core::{DType, Device, Var, D};

    #[test]
    fn values_and_gradients_match_candles_softmax() {
        let dev = Device::Cpu;
        // 150 rows: more than two rayon tasks, and a last task that is not full.
        let x0 = (Tensor::randn(0f32, 1.0, (3, 50, 37), &dev).unwrap() * 4.0).unwrap();
        let probe = Tensor::randn(0f32, 1.0, (3, 50, 37), &dev).unwrap();
        let x = Var::from_tensor(&x0).unwrap();
        let fused = SoftmaxLastDim.apply(x.as_tensor()).unwrap();
        let plain = candle_nn::ops::softmax(x.as_tensor(), D::Minus1).unwrap();
        let diff = max_abs(&(&fused - &plain).unwrap());
        assert!(diff < 1e-6, "forward: {diff}");
        let gf = (&fused * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (&plain * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let (a, b) = (gf.get(x.as_tensor()).unwrap(), gp.get(x.as_tensor()).unwrap());
        let diff = max_abs(&(a - b).unwrap());
        assert!(diff < 1e-5 * max_abs(b), "gradient: {diff}");
    }

    #[test]
    fn other_dtypes_are_errors() {
        let x = Tensor::zeros((2, 3), DType::F64, &Device::Cpu).unwrap();
        assert!(SoftmaxLastDim.apply(&x).is_err());
    }
}
