//! A LaCT layer's token inputs as one differentiable op: the `[T, 3d]` projection (q | k | v,
//! head-major inside each) through SiLU, q and k L2-normalised (`y / (||y|| + eps)` per head),
//! packed `[nh, T, 3hd]` with q | k | v side by side per head (what `grad_ops::lact`'s packed
//! ops read, as `PackedTokens`).
//!
//! Composed, this is SiLU, three narrows (each padded back to `[T, 3d]` with fresh zeros in
//! candle's backward), a reshape, transpose and copy per part and six ops per norm. Backward
//! per head segment, with `y = silu(x)`, `n = ||y||`, `c = n + eps` and the upstream `g`:
//! for q and k `dy = g / c - y <y, g> / (n c^2)`, for v `dy = g`; then `dx = dy silu'(x)`,
//! `silu'(x) = s (1 + x (1 - s))`.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use ttt_kernels::act::sigmoid;

use crate::grad_ops::{contiguous_f32, gradient_like, host_f32};

/// The packing of a `[T, 3d]` projection into `[heads, T, 3 head_dim]`.
#[derive(Clone, Copy, Debug)]
pub struct LactProjection {
    /// Heads.
    pub heads: usize,
    /// Width of a head.
    pub head_dim: usize,
    /// Added to q's and k's norms before dividing.
    pub eps: f32,
}

impl LactProjection {
    /// The packed inputs of `x` `[T, 3d]` (float32), differentiable.
    pub fn apply(self, x: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op1(self)
    }

    fn d(&self) -> usize {
        self.heads * self.head_dim
    }

    fn tokens(&self, l: &Layout) -> Result<usize> {
        match l.dims() {
            &[t, c] if c == 3 * self.d() && self.d() > 0 => Ok(t),
            d => candle_core::bail!("lact projection: input is {d:?}, expected [tokens, {}]", 3 * self.d()),
        }
    }

    /// Head `h`'s segment `part` (0 q, 1 k, 2 v) of projection row `row`.
    fn segment<'a>(&self, row: &'a [f32], h: usize, part: usize) -> &'a [f32] {
        let at = part * self.d() + h * self.head_dim;
        &row[at..at + self.head_dim]
    }
}

impl CustomOp1 for LactProjection {
    fn name(&self) -> &'static str {
        "lact-projection"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s, l, self.name(), "the projection")?;
        let t = self.tokens(l)?;
        let (hd, width) = (self.head_dim, 3 * self.d());
        let mut out = vec![0f32; x.len()];
        if t > 0 {
            // One output row per (head, token): [q | k | v] of that head.
            out.par_chunks_mut(3 * hd).enumerate().for_each(|(i, dst)| {
                let (h, tok) = (i / t, i % t);
                let row = &x[tok * width..(tok + 1) * width];
                for part in 0..3 {
                    let y = &mut dst[part * hd..(part + 1) * hd];
                    for (o, &v) in y.iter_mut().zip(self.segment(row, h, part)) {
                        *o = v * sigmoid(v);
                    }
                    if part < 2 {
                        let c = y.iter().map(|v| v * v).sum::<f32>().sqrt() + self.eps;
                        y.iter_mut().for_each(|v| *v /= c);
                    }
                }
            });
        }
        Ok((CpuStorage::F32(out), Shape::from((self.heads, t, 3 * hd))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (xh, gh) = (host_f32(x, self.name())?, host_f32(grad, self.name())?);
        let (xv, gv) = (xh.slice(), gh.slice());
        let t = self.tokens(x.layout())?;
        let (hd, width) = (self.head_dim, 3 * self.d());
        let mut dx = vec![0f32; xv.len()];
        if t > 0 {
            dx.par_chunks_mut(width).enumerate().for_each(|(tok, drow)| {
                let row = &xv[tok * width..(tok + 1) * width];
                let (mut y, mut sig) = (vec![0f32; hd], vec![0f32; hd]);
                for h in 0..self.heads {
                    let g_at = (h * t + tok) * 3 * hd;
                    for part in 0..3 {
                        let xs = self.segment(row, h, part);
                        let g = &gv[g_at + part * hd..g_at + (part + 1) * hd];
                        for ((o, sv), &v) in y.iter_mut().zip(sig.iter_mut()).zip(xs) {
                            *sv = sigmoid(v);
                            *o = v * *sv;
                        }
                        // dL/dy, from dL/d(y / c) for q and k.
                        let (scale, k) = if part < 2 {
                            let n = y.iter().map(|v| v * v).sum::<f32>().sqrt();
                            let c = n + self.eps;
                            let yg: f32 = y.iter().zip(g).map(|(a, b)| a * b).sum();
                            (1.0 / c, if n > 0.0 { yg / (n * c * c) } else { 0.0 })
                        } else {
                            (1.0, 0.0)
                        };
                        let at = part * self.d() + h * hd;
                        for j in 0..hd {
                            let s = sig[j];
                            let dy = g[j] * scale - y[j] * k;
                            drow[at + j] = dy * s * (1.0 + xs[j] * (1.0 - s));
                        }
                    }
                }
            });
        }
        gradient_like(dx, x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grad_ops::max_abs;
    use candle_core::{DType, Device, Var};

    /// The composed packing: SiLU, split by part and head, L2-normalised q and k.
    fn composed(x: &Tensor, heads: usize, hd: usize, eps: f64) -> Tensor {
        let (t, c) = x.dims2().unwrap();
        let d = c / 3;
        let y = crate::layers::silu(x).unwrap();
        let parts: Vec<Tensor> = (0..3)
            .map(|i| {
                let p = y.narrow(1, i * d, d).unwrap().reshape((t, heads, hd)).unwrap().transpose(0, 1).unwrap();
                if i == 2 {
                    return p;
                }
                let n = (p.sqr().unwrap().sum_keepdim(2).unwrap().sqrt().unwrap() + eps).unwrap();
                p.broadcast_div(&n).unwrap()
            })
            .collect();
        Tensor::cat(&parts, 2).unwrap()
    }

    #[test]
    fn values_and_gradients_match_the_composed_packing() {
        let (t, heads, hd) = (9, 2, 5);
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (t, 3 * heads * hd), &Device::Cpu).unwrap()).unwrap();
        let probe = Tensor::randn(0f32, 1.0, (heads, t, 3 * hd), &Device::Cpu).unwrap();
        let op = LactProjection { heads, head_dim: hd, eps: 1e-5 };
        let fused = op.apply(x.as_tensor()).unwrap();
        let plain = composed(x.as_tensor(), heads, hd, 1e-5);
        let diff = max_abs(&(&fused - &plain).unwrap());
        assert!(diff < 1e-6, "forward: {diff}");
        let gf = (&fused * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (&plain * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let (a, b) = (gf.get(x.as_tensor()).unwrap(), gp.get(x.as_tensor()).unwrap());
        let (diff, scale) = (max_abs(&(a - b).unwrap()), max_abs(b));
        assert!(scale > 0.0 && diff < 1e-5 * scale, "gradient: {diff} (scale {scale})");
    }

    #[test]
    fn other_widths_are_errors() {
        let op = LactProjection { heads: 2, head_dim: 4, eps: 1e-5 };
        let x = Tensor::zeros((3, 23), DType::F32, &Device::Cpu).unwrap();
        assert!(op.apply(&x).is_err());
        let x = Tensor::zeros((3, 24), DType::F32, &Device::Cpu).unwrap();
        assert_eq!(op.apply(&x).unwrap().dims(), &[2, 3, 12]);
    }
}
