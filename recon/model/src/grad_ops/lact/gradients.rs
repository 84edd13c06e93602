//! The LaCT update's hand-derived gradients as a candle op, with their own backward.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use ttt_kernels::act::lact_gradient_chain;
use ttt_kernels::{Mat, MatMut};

use super::{blocks, mm, product, scatter, silu_derivatives, sum_into, write_head, Dims, HeadWeights, Tokens};
use crate::grad_ops::{contiguous_f32, gradient_like, host_f32};

/// The update's gradients of the fast weights, from the tokens' k and v (columns `k_col`,
/// `v_col`) and the three learning rates side by side (`[nh, T, 3]`); out in the flat weight
/// layout.
#[derive(Clone, Copy, Debug)]
pub(super) struct LactGradients {
    pub(super) dims: Dims,
    pub(super) tokens: Tokens,
    pub(super) k_col: usize,
    pub(super) v_col: usize,
}

impl CustomOp3 for LactGradients {
    fn name(&self) -> &'static str {
        "lact-gradients"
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
        let (d, op) = (self.dims, self.name());
        let w = contiguous_f32(s1, l1, op, "the fast weights")?;
        d.check_weights(w, op)?;
        let kv = contiguous_f32(s2, l2, op, "k and v")?;
        let lr = contiguous_f32(s3, l3, op, "the learning rates")?;
        let tk = self.tokens;
        let t = tk.check(l2, d, op, "k and v")?;
        let lr_rows = Tokens { width: 3, ..tk };
        if lr_rows.check(l3, d, op, "the learning rates")? != t {
            candle_core::bail!("{op}: {t} tokens of k and v but {:?} learning rates", l3.dims());
        }
        let heads: Vec<HeadWeights> = (0..d.nh).map(|h| HeadWeights::of(w, d, h)).collect();
        let all = blocks(d.nh, tk.len);
        let parts: Vec<(Vec<f32>, Vec<f32>)> = all
            .par_iter()
            .map(|&(h, r0, r1)| {
                let (c, hw, dh) = (r1 - r0, &heads[h], d.dh);
                let rows = tk.rows(kv, t, h, r0, r1);
                let (kb, vb) = (rows.block(0, c, self.k_col, d.hd), rows.block(0, c, self.v_col, d.hd));
                let rates: Vec<[f32; 3]> =
                    lr_rows.slice(lr, t, h, r0, r1).chunks_exact(3).map(|l| [l[0], l[1], l[2]]).collect();
                let mut ga = product(c, 2 * dh, kb, hw.w02(d));
                let mut e = product(c, dh, vb, hw.w1(d).t());
                // ga <- [u0 | u2], e <- u1.
                lact_gradient_chain(&mut ga, &mut e, &rates, dh);
                let g02 = product(d.hd, 2 * dh, kb.t(), Mat::new(&ga, c, 2 * dh));
                let g1 = product(dh, d.hd, Mat::new(&e, c, dh).t(), vb);
                (g02, g1)
            })
            .collect();
        let mut out = vec![0f32; w.len()];
        for h in 0..d.nh {
            let (mut g02, mut g1) = (vec![0f32; 2 * d.per_head()], vec![0f32; d.per_head()]);
            for (p02, p1) in all.iter().zip(&parts).filter(|(b, _)| b.0 == h).map(|(_, p)| p) {
                sum_into(&mut g02, p02);
                sum_into(&mut g1, p1);
            }
            write_head(&mut out, d, h, &g02, &g1);
        }
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }

    fn bwd(
        &self,
        w: &Tensor,
        kv: &Tensor,
        lr: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (d, op) = (self.dims, self.name());
        let (wh, kvh, lrh, dgh) = (host_f32(w, op)?, host_f32(kv, op)?, host_f32(lr, op)?, host_f32(grad, op)?);
        let (wv, kvv, lrv, dgv) = (wh.slice(), kvh.slice(), lrh.slice(), dgh.slice());
        let tk = self.tokens;
        let t = tk.check(kv.layout(), d, op, "k and v")?;
        let lr_rows = Tokens { width: 3, ..tk };
        let heads: Vec<HeadWeights> = (0..d.nh).map(|h| HeadWeights::of(wv, d, h)).collect();
        // The incoming gradients per head in the same arrangement: [dG0 | dG2] and dG1.
        let dheads: Vec<HeadWeights> = (0..d.nh).map(|h| HeadWeights::of(dgv, d, h)).collect();
        let all = blocks(d.nh, tk.len);
        // Per block: dk, dv and dlr rows, partial [dW0 | dW2] and dW1.
        type Part = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>);
        let parts: Vec<Part> = all
            .par_iter()
            .map(|&(h, r0, r1)| {
                let (c, hw, dgw, dh, hd) = (r1 - r0, &heads[h], &dheads[h], d.dh, d.hd);
                let rows = tk.rows(kvv, t, h, r0, r1);
                let (kb, vb) = (rows.block(0, c, self.k_col, hd), rows.block(0, c, self.v_col, hd));
                let rates = lr_rows.slice(lrv, t, h, r0, r1);
                let ga = product(c, 2 * dh, kb, hw.w02(d));
                let e = product(c, dh, vb, hw.w1(d).t());
                let du02 = product(c, 2 * dh, kb, dgw.w02(d));
                let du1 = product(c, dh, vb, dgw.w1(d).t());
                let mut u02 = vec![0f32; c * 2 * dh];
                let mut u1 = vec![0f32; c * dh];
                let mut de = vec![0f32; c * dh];
                let mut dga = vec![0f32; c * 2 * dh];
                let mut dlr = vec![0f32; c * 3];
                for r in 0..c {
                    let (l0, l1, l2) = (rates[3 * r], rates[3 * r + 1], rates[3 * r + 2]);
                    let (mut s0, mut s1, mut s2) = (0f32, 0f32, 0f32);
                    for j in 0..dh {
                        let (gi, ai, hi) = (r * 2 * dh + j, r * 2 * dh + dh + j, r * dh + j);
                        let (g, a, ev) = (ga[gi], ga[ai], e[hi]);
                        let (p, p1, p2) = silu_derivatives(g);
                        let (y0, y2, y1) = (ev * a * p1, ev * p, p * a);
                        u02[gi] = l0 * y0;
                        u02[ai] = l2 * y2;
                        u1[hi] = l1 * y1;
                        let (d0, d2, d1) = (du02[gi], du02[ai], du1[hi]);
                        s0 += d0 * y0;
                        s2 += d2 * y2;
                        s1 += d1 * y1;
                        let (x0, x2, x1) = (l0 * d0, l2 * d2, l1 * d1);
                        de[hi] = x0 * a * p1 + x2 * p;
                        dga[ai] = x0 * ev * p1 + x1 * p;
                        dga[gi] = (x2 * ev + x1 * a) * p1 + x0 * ev * a * p2;
                    }
                    dlr[3 * r..3 * r + 3].copy_from_slice(&[s0, s1, s2]);
                }
                let (dgam, dem) = (Mat::new(&dga, c, 2 * dh), Mat::new(&de, c, dh));
                let mut dk = product(c, hd, Mat::new(&u02, c, 2 * dh), dgw.w02(d).t());
                mm(MatMut::new(&mut dk, c, hd), dgam, hw.w02(d).t(), true);
                let mut dv = product(c, hd, Mat::new(&u1, c, dh), dgw.w1(d));
                mm(MatMut::new(&mut dv, c, hd), dem, hw.w1(d), true);
                let dw1 = product(dh, hd, dem.t(), vb);
                let dw02 = product(hd, 2 * dh, kb.t(), dgam);
                (dk, dv, dlr, dw02, dw1)
            })
            .collect();
        let mut dw = vec![0f32; wv.len()];
        for h in 0..d.nh {
            let (mut dw02, mut dw1) = (vec![0f32; 2 * d.per_head()], vec![0f32; d.per_head()]);
            for (_, _, _, p02, p1) in all.iter().zip(&parts).filter(|(b, _)| b.0 == h).map(|(_, p)| p) {
                sum_into(&mut dw02, p02);
                sum_into(&mut dw1, p1);
            }
            write_head(&mut dw, d, h, &dw02, &dw1);
        }
        let mut dkv = vec![0f32; kv.elem_count()];
        let mut dlr = vec![0f32; lr.elem_count()];
        for (&(h, r0, r1), (dk, dv, dl, _, _)) in all.iter().zip(&parts) {
            scatter(&mut dkv, tk, t, h, r0, r1, self.k_col, dk, d.hd);
            scatter(&mut dkv, tk, t, h, r0, r1, self.v_col, dv, d.hd);
            scatter(&mut dlr, lr_rows, t, h, r0, r1, 0, dl, 3);
        }
        Ok((gradient_like(dw, w)?, gradient_like(dkv, kv)?, gradient_like(dlr, lr)?))
    }
}
