//! LayerNorm (bias-free) and RMSNorm over the last axis as one differentiable op each.
//!
//! Written with plain tensor ops, a norm is 7 ops forward and about 20 in candle's
//! backward, each a fresh buffer and a pass over it; the training graph holds 30-odd
//! norms a step. This op does the forward with `ttt_kernels::rows` (one pass a row)
//! and the backward in two passes a row, from the closed forms (per row, `n` = the axis length):
//!
//! - LayerNorm: `xhat = (x - mean) * r`, `y = xhat * w`, `r = 1 / sqrt(var + eps)`;
//!   `dw = sum_rows dy * xhat`, `dx = r * (g - mean(g) - xhat * mean(g * xhat))`, `g = dy * w`.
//! - RMSNorm: `y = x * r * w`, `r = 1 / sqrt(mean(x^2) + eps)`;
//!   `dw = sum_rows dy * x * r`, `dx = r * (g - x * r^2 * mean(g * x))`.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{contiguous_f32, gradient_like, host_f32};

/// Rows per rayon task of the backward: below a few thousand elements a task costs more than its row work.
const ROWS_PER_TASK: usize = 64;

/// Which normalisation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowNormKind {
    /// `(x - mean) / sqrt(var + eps) * w`.
    Layer,
    /// `x / sqrt(mean(x^2) + eps) * w`.
    Rms,
}

/// The fused norm: `x` `[..., n]` and `w` `[n]`, both float32.
#[derive(Clone, Copy, Debug)]
pub struct RowNorm {
    /// LayerNorm or RMSNorm.
    pub kind: RowNormKind,
    /// Added to the variance (or mean square) before the square root.
    pub eps: f32,
}

impl RowNorm {
    /// `x` normalised over its last axis and scaled by `w`, differentiable in both.
    pub fn apply(self, x: &Tensor, w: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op2(&w.contiguous()?, self)
    }

    /// The row's centre (0 for RMSNorm) and `r`, the reciprocal of its spread.
    fn stats(self, row: &[f32]) -> (f32, f32) {
        let n = row.len() as f32;
        match self.kind {
            RowNormKind::Layer => {
                let mean = row.iter().sum::<f32>() / n;
                let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
                (mean, 1.0 / (var + self.eps).sqrt())
            }
            RowNormKind::Rms => {
                let ms = row.iter().map(|v| v * v).sum::<f32>() / n;
                (0.0, 1.0 / (ms + self.eps).sqrt())
            }
        }
    }

    /// One row's `dx` (into `dx`) and its share of `dw` (added to `dw`).
    fn row_backward(self, x: &[f32], w: &[f32], dy: &[f32], dx: &mut [f32], dw: &mut [f32]) {
        let n = x.len() as f32;
        let (centre, r) = self.stats(x);
        // xhat = (x - centre) * r for both kinds (centre 0 for RMSNorm).
        let (mut sum_g, mut sum_g_xhat) = (0.0f32, 0.0f32);
        for j in 0..x.len() {
            let xhat = (x[j] - centre) * r;
            let g = dy[j] * w[j];
            dw[j] += dy[j] * xhat;
            sum_g += g;
            sum_g_xhat += g * xhat;
        }
        let mean_g = if self.kind == RowNormKind::Layer { sum_g / n } else { 0.0 };
        let mean_g_xhat = sum_g_xhat / n;
        for j in 0..x.len() {
            let xhat = (x[j] - centre) * r;
            dx[j] = r * (dy[j] * w[j] - mean_g - xhat * mean_g_xhat);
        }
    }
}

impl CustomOp2 for RowNorm {
    fn name(&self) -> &'static str {
        match self.kind {
            RowNormKind::Layer => "layer-norm",
            RowNormKind::Rms => "rms-norm",
        }
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, w) = (contiguous_f32(s1, l1, "row norm", "x")?, contiguous_f32(s2, l2, "row norm", "w")?);
        let n = w.len();
        if l1.dims().last() != Some(&n) || l2.dims().len() != 1 {
            candle_core::bail!("row norm: x {:?} and w {:?} disagree on the last axis", l1.dims(), l2.dims());
        }
        let mut y = vec![0.0f32; x.len()];
        if n > 0 {
            // The inference path's fused row kernels (SIMD, rows split over rayon).
            match self.kind {
                RowNormKind::Layer => ttt_kernels::rows::layer_norm(x, w, self.eps, &mut y),
                RowNormKind::Rms => ttt_kernels::rows::rms_norm(x, w, self.eps, &mut y),
            }
        }
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (xs, ws, dys) = (host_f32(x, "row norm")?, host_f32(w, "row norm")?, host_f32(grad_res, "row norm")?);
        let (xs, ws, dys) = (xs.slice(), ws.slice(), dys.slice());
        let n = ws.len();
        let mut dx = vec![0.0f32; xs.len()];
        let dw = if n == 0 {
            Vec::new()
        } else {
            dx.par_chunks_mut(n * ROWS_PER_TASK)
                .zip(xs.par_chunks(n * ROWS_PER_TASK).zip(dys.par_chunks(n * ROWS_PER_TASK)))
                .map(|(dxs, (xs, dys))| {
                    let mut dw = vec![0.0f32; n];
                    for ((dxr, xr), dyr) in dxs.chunks_exact_mut(n).zip(xs.chunks_exact(n)).zip(dys.chunks_exact(n)) {
                        self.row_backward(xr, ws, dyr, dxr, &mut dw);
                    }
                    dw
                })
                .reduce(
                    || vec![0.0f32; n],
                    |mut a, b| {
                        a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                        a
                    },
                )
        };
        Ok((gradient_like(dx, x)?, gradient_like(dw, w)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var, D};

    /// The same norms written with plain tensor ops (the definitions).
    fn composed(kind: RowNormKind, x: &Tensor, w: &Tensor, eps: f64) -> Tensor {
        match kind {
            RowNormKind::Layer => {
                let xc = x.broadcast_sub(&x.mean_keepdim(D::Minus1).unwrap()).unwrap();
                let var = xc.sqr().unwrap().mean_keepdim(D::Minus1).unwrap();
                xc.broadcast_div(&(var + eps).unwrap().sqrt().unwrap()).unwrap().broadcast_mul(w).unwrap()
            }
            RowNormKind::Rms => {
                let ms = x.sqr().unwrap().mean_keepdim(D::Minus1).unwrap();
                x.broadcast_div(&(ms + eps).unwrap().sqrt().unwrap()).unwrap().broadcast_mul(w).unwrap()
            }
        }
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn values_and_gradients_match_the_composed_ops() {
        let dev = Device::Cpu;
        // 150 rows: more than two rayon tasks, and a last task that is not full.
        let x0 = Tensor::randn(0f32, 1.0, (3, 50, 24), &dev).unwrap().affine(2.0, 0.5).unwrap();
        let w0 = Tensor::randn(0f32, 1.0, 24, &dev).unwrap().affine(0.3, 1.0).unwrap();
        let probe = Tensor::randn(0f32, 1.0, (3, 50, 24), &dev).unwrap();
        for kind in [RowNormKind::Layer, RowNormKind::Rms] {
            let (x, w) = (Var::from_tensor(&x0).unwrap(), Var::from_tensor(&w0).unwrap());
            let fused = RowNorm { kind, eps: 1e-5 }.apply(x.as_tensor(), w.as_tensor()).unwrap();
            let plain = composed(kind, x.as_tensor(), w.as_tensor(), 1e-5);
            assert!(max_diff(&fused, &plain) < 1e-5, "{kind:?} forward: {}", max_diff(&fused, &plain));
            let gf = (&fused * &probe).unwrap().sum_all().unwrap().backward().unwrap();
            let gp = (&plain * &probe).unwrap().sum_all().unwrap().backward().unwrap();
            for (name, v) in [("x", &x), ("w", &w)] {
                let (a, b) = (gf.get(v.as_tensor()).unwrap(), gp.get(v.as_tensor()).unwrap());
                let scale = b.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
                assert!(max_diff(a, b) < 1e-5 * scale.max(1.0), "{kind:?} d{name}: {} (scale {scale})", max_diff(a, b));
            }
        }
    }

    #[test]
    fn mismatched_axes_and_dtypes_are_errors() {
        let dev = Device::Cpu;
        let x = Tensor::zeros((4, 8), DType::F32, &dev).unwrap();
        let op = RowNorm { kind: RowNormKind::Layer, eps: 1e-5 };
        assert!(op.apply(&x, &Tensor::ones(7, DType::F32, &dev).unwrap()).is_err());
        assert!(op.apply(&x.to_dtype(DType::F64).unwrap(), &Tensor::ones(8, DType::F64, &dev).unwrap()).is_err());
    }
}
