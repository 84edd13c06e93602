//! The fast network's apply `f(x) = (silu(x W0) * (x W2)) W1` as a candle op.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use ttt_kernels::act::swiglu;
use ttt_kernels::Mat;

use super::{blocks, product, scatter, silu_derivatives, sum_into, write_head, Dims, HeadWeights, Tokens};
use crate::grad_ops::{contiguous_f32, gradient_like, host_f32};

/// `f(x) = (silu(x W0) * (x W2)) W1` per head of the tokens' columns `col..col + hd`.
#[derive(Clone, Copy, Debug)]
pub(super) struct LactApply {
    pub(super) dims: Dims,
    pub(super) tokens: Tokens,
    pub(super) col: usize,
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
                        let (p, p1, _) = silu_derivatives(g);
                        hidden[r * dh + j] = p * a;
                        dga[r * 2 * dh + j] = dhv * a * p1;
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
        Ok((gradient_like(dw, w)?, gradient_like(dx, x)?))
    }
}
