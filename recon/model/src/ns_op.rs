//! Newton-Schulz orthogonalisation (Muon's quintic iteration) as one differentiable op.
//!
//! Written with tensor ops, NS with 5 steps is about 45 ops forward and three times that
//! in candle's backward, each a fresh buffer; the training graph holds one per fast
//! weight per layer. This op runs the forward on the fused kernels and the backward by
//! reverse-mode through the iteration, recomputing the iterates (they are small). For one
//! wide matrix (`m <= n`, a tall one is transposed first):
//!
//! - `X_0 = G / s`, `s = |G|_F + 1e-7`; per step `A = X X^T`, `B = bA + cA A`, `X' = aX + B X`.
//! - Reverse step, from `Y = dL/dX'`: `dB = Y X^T`, `dA = b dB + c(dB A + A dB)` (A and B are
//!   symmetric), `dL/dX = aY + B Y + (dA + dA^T) X`.
//! - Through the scaling: `dG = dX_0 / s - G <dX_0, G> / (s^2 |G|_F)`.

use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor};
use ttt_kernels::{copy_to, gemm, Mat, MatMut, Threads};

use crate::lact::NS_COEFFS;

/// NS(G) for each matrix of `[nh, r, c]` (float32), differentiable in G.
#[derive(Clone, Copy, Debug)]
pub struct NewtonSchulz {
    /// Iterations.
    pub steps: usize,
}

impl NewtonSchulz {
    /// NS(g), with a backward through the iteration.
    pub fn apply(self, g: &Tensor) -> Result<Tensor> {
        g.contiguous()?.apply_op1(self)
    }
}

/// `[nh, r, c]` of a layout, or an error.
fn dims3(l: &Layout) -> Result<(usize, usize, usize)> {
    match l.dims() {
        &[nh, r, c] => Ok((nh, r, c)),
        d => candle_core::bail!("newton-schulz: expected [heads, rows, cols], got {d:?}"),
    }
}

/// The contiguous float32 data of a storage.
fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let data = match s {
        CpuStorage::F32(v) => v.as_slice(),
        _ => candle_core::bail!("newton-schulz: float32 only"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("newton-schulz: the input must be contiguous"),
    }
}

/// `[r, c]` copied in its wide orientation `[m, n]`, `m <= n`.
fn wide(g: &[f32], r: usize, c: usize) -> Vec<f32> {
    let mut x = vec![0f32; r * c];
    let m = Mat::new(g, r, c);
    copy_to(if r > c { m.t() } else { m }, &mut x);
    x
}

/// A wide `[m, n]` matrix back in the `[r, c]` orientation, appended to `out`.
fn unwide(x: &[f32], r: usize, c: usize, out: &mut Vec<f32>) {
    if r > c {
        let mut t = vec![0f32; x.len()];
        copy_to(Mat::new(x, c, r).t(), &mut t);
        out.extend(t);
    } else {
        out.extend_from_slice(x);
    }
}

/// `dst = beta * l @ r`, or `dst += beta * l @ r` with `add`.
fn product(dst: &mut [f32], rows: usize, cols: usize, l: Mat<'_>, r: Mat<'_>, add: bool, beta: f32) {
    gemm(MatMut::new(dst, rows, cols), l, r, add.then_some(1.0), beta, Threads::Auto);
}

/// dL/dG for one wide matrix `g` `[m, n]` from dL/dNS(G) `y` `[m, n]`.
fn backward_one(g: &[f32], mut y: Vec<f32>, m: usize, n: usize, steps: usize) -> Vec<f32> {
    let (a, b, c) = (NS_COEFFS.0 as f32, NS_COEFFS.1 as f32, NS_COEFFS.2 as f32);
    let norm = g.iter().map(|v| v * v).sum::<f32>().sqrt();
    let s = norm + 1e-7;
    // The iterates X_0 .. X_{steps-1} and each step's A and B.
    let mut xs = Vec::with_capacity(steps);
    let mut ams = Vec::with_capacity(steps);
    let mut bms = Vec::with_capacity(steps);
    let mut x: Vec<f32> = g.iter().map(|v| v / s).collect();
    for _ in 0..steps {
        let xv = Mat::new(&x, m, n);
        let mut am = vec![0f32; m * m];
        product(&mut am, m, m, xv, xv.t(), false, 1.0);
        let mut bm: Vec<f32> = am.iter().map(|v| b * v).collect();
        let av = Mat::new(&am, m, m);
        product(&mut bm, m, m, av, av, true, c);
        let mut next: Vec<f32> = x.iter().map(|v| a * v).collect();
        product(&mut next, m, n, Mat::new(&bm, m, m), xv, true, 1.0);
        xs.push(std::mem::replace(&mut x, next));
        ams.push(am);
        bms.push(bm);
    }
    let mut db = vec![0f32; m * m];
    let mut da = vec![0f32; m * m];
    for k in (0..steps).rev() {
        let (xk, am, bm) = (Mat::new(&xs[k], m, n), Mat::new(&ams[k], m, m), Mat::new(&bms[k], m, m));
        let yv = Mat::new(&y, m, n);
        product(&mut db, m, m, yv, xk.t(), false, 1.0);
        let dbv = Mat::new(&db, m, m);
        for (d, v) in da.iter_mut().zip(&db) {
            *d = b * v;
        }
        product(&mut da, m, m, dbv, am, true, c);
        product(&mut da, m, m, am, dbv, true, c);
        // dA + dA^T, in place of dA.
        for i in 0..m {
            for j in i..m {
                let v = da[i * m + j] + da[j * m + i];
                da[i * m + j] = v;
                da[j * m + i] = v;
            }
        }
        let mut dx: Vec<f32> = y.iter().map(|v| a * v).collect();
        product(&mut dx, m, n, bm, yv, true, 1.0);
        product(&mut dx, m, n, Mat::new(&da, m, m), xk, true, 1.0);
        y = dx;
    }
    let dot: f32 = y.iter().zip(g).map(|(d, v)| d * v).sum();
    let k = if norm > 0.0 { dot / (s * s * norm) } else { 0.0 };
    y.iter().zip(g).map(|(d, v)| d / s - k * v).collect()
}

impl CustomOp1 for NewtonSchulz {
    fn name(&self) -> &'static str {
        "newton-schulz"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (nh, r, c) = dims3(l)?;
        let g = f32_slice(s, l)?;
        let mut out = Vec::with_capacity(g.len());
        for h in 0..nh {
            let m = Mat::new(&g[h * r * c..(h + 1) * r * c], r, c);
            out.extend(crate::fused::lact::newton_schulz(m, self.steps));
        }
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        if arg.dtype() != DType::F32 {
            candle_core::bail!("newton-schulz backward: float32 only, got {:?}", arg.dtype());
        }
        let (nh, r, c) = arg.dims3()?;
        let g = arg.flatten_all()?.to_vec1::<f32>()?;
        let dy = grad_res.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let (m, n) = (r.min(c), r.max(c));
        let mut dg = Vec::with_capacity(g.len());
        for h in 0..nh {
            let span = h * r * c..(h + 1) * r * c;
            let gw = wide(&g[span.clone()], r, c);
            let yw = wide(&dy[span], r, c);
            unwide(&backward_one(&gw, yw, m, n, self.steps), r, c, &mut dg);
        }
        Ok(Some(Tensor::from_vec(dg, arg.shape(), arg.device())?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::NsPrecision;
    use candle_core::{Device, Var};

    fn max_abs(t: &Tensor) -> f32 {
        t.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn values_and_gradients_match_the_composed_iteration() {
        let dev = Device::Cpu;
        // Wide, tall, and two heads: every orientation the fast weights take.
        for (nh, r, c) in [(1, 6, 10), (1, 10, 6), (2, 7, 7)] {
            let g0 = Tensor::randn(0f32, 1.0, (nh, r, c), &dev).unwrap();
            let probe = Tensor::randn(0f32, 1.0, (nh, r, c), &dev).unwrap();
            let g = Var::from_tensor(&g0).unwrap();
            let fused = NewtonSchulz { steps: 5 }.apply(g.as_tensor()).unwrap();
            let plain = crate::lact::newton_schulz(g.as_tensor(), 5, NsPrecision::F32).unwrap();
            let diff = max_abs(&(&fused - &plain).unwrap());
            assert!(diff < 1e-5, "{nh}x{r}x{c} forward: {diff}");
            let gf = (&fused * &probe).unwrap().sum_all().unwrap().backward().unwrap();
            let gp = (&plain * &probe).unwrap().sum_all().unwrap().backward().unwrap();
            let (a, b) = (gf.get(g.as_tensor()).unwrap(), gp.get(g.as_tensor()).unwrap());
            let (diff, scale) = (max_abs(&(a - b).unwrap()), max_abs(b));
            assert!(scale > 0.0 && diff < 1e-4 * scale, "{nh}x{r}x{c} gradient: {diff} (scale {scale})");
        }
    }

    #[test]
    fn a_zero_matrix_has_a_finite_gradient() {
        let dev = Device::Cpu;
        let g = Var::from_tensor(&Tensor::zeros((1, 4, 6), DType::F32, &dev).unwrap()).unwrap();
        let y = NewtonSchulz { steps: 5 }.apply(g.as_tensor()).unwrap();
        assert_eq!(max_abs(&y), 0.0);
        let grads = y.sum_all().unwrap().backward().unwrap();
        let dg = grads.get(g.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(dg.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn other_ranks_and_dtypes_are_errors() {
        let dev = Device::Cpu;
        assert!(NewtonSchulz { steps: 5 }.apply(&Tensor::zeros((4, 6), DType::F32, &dev).unwrap()).is_err());
        assert!(NewtonSchulz { steps: 5 }.apply(&Tensor::zeros((1, 4, 6), DType::F64, &dev).unwrap()).is_err());
    }
}
