//! Newton-Schulz orthogonalisation (Muon's quintic iteration) of a layer's three fast-weight
//! gradients as one differentiable op.
//!
//! Written with tensor ops, NS with 5 steps is about 45 ops forward and three times that
//! in candle's backward, each a fresh buffer; the training graph holds three per layer.
//! This op takes the three, runs them in parallel (each is too small for a parallel
//! GEMM), the forward on the fused kernels and the backward by reverse mode through the
//! iteration, recomputing the iterates (they are small). For one wide matrix (`m <= n`, a
//! tall one is transposed first):
//!
//! - `X_0 = G / s`, `s = |G|_F + 1e-7`; per step `A = X X^T`, `B = bA + cA A`, `X' = aX + B X`.
//! - Reverse step, from `Y = dL/dX'`: `dB = Y X^T`, `dA = b dB + c(dB A + A dB)` (A and B are
//!   symmetric), `dL/dX = aY + B Y + (dA + dA^T) X`.
//! - Through the scaling: `dG = dX_0 / s - G <dX_0, G> / (s^2 |G|_F)`.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use ttt_kernels::{copy_to, gemm, Mat, MatMut, Threads};

use super::{contiguous_f32, gradient_like, host_f32};

use crate::lact::NS_COEFFS;

/// NS(G) for each matrix of three `[nh, r, c]` tensors (float32), differentiable in each.
#[derive(Clone, Copy, Debug)]
pub struct NewtonSchulz {
    /// Iterations.
    pub steps: usize,
}

impl NewtonSchulz {
    /// NS of each of `g`, with a backward through the iteration.
    pub fn apply(self, g: [&Tensor; 3]) -> Result<[Tensor; 3]> {
        let [a, b, c] = g.map(|t| t.contiguous());
        let (a, b, c) = (a?, b?, c?);
        // The op's output is the three results flattened end to end.
        let flat = a.apply_op3(&b, &c, self)?;
        let mut start = 0;
        let mut part = |t: &Tensor| -> Result<Tensor> {
            let n = t.elem_count();
            let out = flat.narrow(0, start, n)?.reshape(t.shape())?;
            start += n;
            Ok(out)
        };
        Ok([part(&a)?, part(&b)?, part(&c)?])
    }
}

/// `[nh, r, c]` of a layout, or an error.
fn dims3(l: &Layout) -> Result<(usize, usize, usize)> {
    match l.dims() {
        &[nh, r, c] => Ok((nh, r, c)),
        d => candle_core::bail!("newton-schulz: expected [heads, rows, cols], got {d:?}"),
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

/// NS of every matrix of one `[nh, r, c]` buffer.
fn forward_all(g: &[f32], (nh, r, c): (usize, usize, usize), steps: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(g.len());
    for h in 0..nh {
        let m = Mat::new(&g[h * r * c..(h + 1) * r * c], r, c);
        out.extend(crate::fused::lact::newton_schulz(m, steps));
    }
    out
}

/// dL/dG of every matrix of one `[nh, r, c]` buffer, from dL/dNS(G) `dy`.
fn backward_all(g: &[f32], dy: &[f32], (nh, r, c): (usize, usize, usize), steps: usize) -> Vec<f32> {
    let (m, n) = (r.min(c), r.max(c));
    let mut dg = Vec::with_capacity(g.len());
    for h in 0..nh {
        let span = h * r * c..(h + 1) * r * c;
        let gw = wide(&g[span.clone()], r, c);
        let yw = wide(&dy[span], r, c);
        unwide(&backward_one(&gw, yw, m, n, steps), r, c, &mut dg);
    }
    dg
}

/// `f` on the three inputs, the first two on rayon's pool beside the third.
fn three<T: Send>(f: impl Fn(usize) -> T + Sync) -> [T; 3] {
    let ((a, b), c) = rayon::join(|| rayon::join(|| f(0), || f(1)), || f(2));
    [a, b, c]
}

impl CustomOp3 for NewtonSchulz {
    fn name(&self) -> &'static str {
        "newton-schulz"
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
        let inputs = [(s1, l1), (s2, l2), (s3, l3)];
        let mut parts = Vec::with_capacity(3);
        for (s, l) in inputs {
            parts.push((contiguous_f32(s, l, "newton-schulz", "a gradient")?, dims3(l)?));
        }
        let outs = three(|i| forward_all(parts[i].0, parts[i].1, self.steps));
        let out: Vec<f32> = outs.concat();
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }

    fn bwd(
        &self,
        a1: &Tensor,
        a2: &Tensor,
        a3: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let args = [a1, a2, a3];
        let dy = host_f32(grad_res, "newton-schulz")?;
        let dy = dy.slice();
        let mut inputs = Vec::with_capacity(3);
        let mut start = 0;
        for a in args {
            let n = a.elem_count();
            inputs.push((host_f32(a, "newton-schulz")?, start..start + n, a.dims3()?));
            start += n;
        }
        let grads = three(|i| {
            let (g, span, dims) = &inputs[i];
            backward_all(g.slice(), &dy[span.clone()], *dims, self.steps)
        });
        let [d1, d2, d3] = grads;
        Ok((gradient_like(d1, a1)?, gradient_like(d2, a2)?, gradient_like(d3, a3)?))
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs;
    use super::*;
    use crate::config::NsPrecision;
    use candle_core::{DType, Device, Var};

    #[test]
    fn values_and_gradients_match_the_composed_iteration() {
        let dev = Device::Cpu;
        // Wide, tall, and two heads: every orientation the fast weights take.
        let shapes = [(1, 6, 10), (1, 10, 6), (2, 7, 7)];
        let g: Vec<Var> =
            shapes.iter().map(|&s| Var::from_tensor(&Tensor::randn(0f32, 1.0, s, &dev).unwrap()).unwrap()).collect();
        let probes: Vec<Tensor> = shapes.iter().map(|&s| Tensor::randn(0f32, 1.0, s, &dev).unwrap()).collect();
        let fused = NewtonSchulz { steps: 5 }.apply([g[0].as_tensor(), g[1].as_tensor(), g[2].as_tensor()]).unwrap();
        let plain: Vec<Tensor> =
            g.iter().map(|v| crate::lact::newton_schulz(v.as_tensor(), 5, NsPrecision::F32).unwrap()).collect();
        let loss = |ys: &[Tensor]| -> Tensor {
            let terms: Vec<Tensor> = ys.iter().zip(&probes).map(|(y, p)| (y * p).unwrap().sum_all().unwrap()).collect();
            Tensor::stack(&terms, 0).unwrap().sum_all().unwrap()
        };
        let gf = loss(&fused).backward().unwrap();
        let gp = loss(&plain).backward().unwrap();
        for (i, s) in shapes.iter().enumerate() {
            let diff = max_abs(&(&fused[i] - &plain[i]).unwrap());
            assert!(diff < 1e-5, "{s:?} forward: {diff}");
            let (a, b) = (gf.get(g[i].as_tensor()).unwrap(), gp.get(g[i].as_tensor()).unwrap());
            let (diff, scale) = (max_abs(&(a - b).unwrap()), max_abs(b));
            assert!(scale > 0.0 && diff < 1e-4 * scale, "{s:?} gradient: {diff} (scale {scale})");
        }
    }

    #[test]
    fn a_zero_matrix_has_a_finite_gradient() {
        let dev = Device::Cpu;
        let z = Var::from_tensor(&Tensor::zeros((1, 4, 6), DType::F32, &dev).unwrap()).unwrap();
        let y = NewtonSchulz { steps: 5 }.apply([z.as_tensor(), z.as_tensor(), z.as_tensor()]).unwrap();
        assert_eq!(max_abs(&y[0]), 0.0);
        let grads = y[0].sum_all().unwrap().backward().unwrap();
        let dg = grads.get(z.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(dg.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn other_ranks_and_dtypes_are_errors() {
        let dev = Device::Cpu;
        let ok = Tensor::zeros((1, 4, 6), DType::F32, &dev).unwrap();
        let flat = Tensor::zeros((4, 6), DType::F32, &dev).unwrap();
        let f64s = Tensor::zeros((1, 4, 6), DType::F64, &dev).unwrap();
        assert!(NewtonSchulz { steps: 5 }.apply([&ok, &flat, &ok]).is_err());
        assert!(NewtonSchulz { steps: 5 }.apply([&ok, &ok, &f64s]).is_err());
    }
}
