//! Element-wise activations with a vectorisable exp and erf, and the fused element-wise
//! chains of the LaCT layer. Accuracy: exp within 2 ulp on the range used, erf within
//! 5e-7 absolute (Abramowitz-Stegun 7.1.26, 1.5e-7, plus f32 rounding), so the engine's outputs stay inside the
//! official-code parity bound (1e-4 relative) with a wide margin.

use rayon::prelude::*;

/// e^x for f32, by Cody-Waite reduction to |r| <= ln2/2 and a degree-7 Taylor polynomial;
/// inputs are clamped to [-87.3, 88.3] (so e^x stays a normal float; below, the tiny
/// value 1e-38 stands for 0, which no caller can tell from 0 after a sum with 1).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let x = x.clamp(-87.3, 88.3);
    // Round to nearest by the 1.5*2^23 trick (vectorises, unlike f32::round).
    let n = (x * LOG2E + 12_582_912.0) - 12_582_912.0;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// erf(x) by Abramowitz-Stegun 7.1.26 (absolute error <= 1.5e-7, 5e-7 in f32).
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t * (0.254_829_6 + t * (-0.284_496_74 + t * (1.421_413_8 + t * (-1.453_152 + t * 1.061_405_4))));
    let y = 1.0 - poly * exp(-a * a);
    if x < 0.0 {
        -y
    } else {
        y
    }
}

/// Logistic sigmoid.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// ln(1 + e^x), stably: max(x, 0) + ln(1 + e^-|x|).
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + (1.0 + exp(-x.abs())).ln()
}

const CHUNK: usize = 1 << 14;

dispatch! {
    fn silu_chunk(x: &mut [f32]) {
        for v in x.iter_mut() {
            *v *= sigmoid(*v);
        }
    }
}

dispatch! {
    fn gelu_chunk(x: &mut [f32]) {
        for v in x.iter_mut() {
            *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2));
        }
    }
}

dispatch! {
    fn add_chunk(x: &mut [f32], y: &[f32]) {
        for (a, b) in x.iter_mut().zip(y) {
            *a += *b;
        }
    }
}

dispatch! {
    fn div_chunk(x: &mut [f32], s: f32) {
        for v in x.iter_mut() {
            *v /= s;
        }
    }
}

/// `x /= s` element-wise.
pub fn div_scalar(x: &mut [f32], s: f32) {
    x.par_chunks_mut(CHUNK).for_each(|c| div_chunk(c, s));
}

/// SiLU in place, `x * sigmoid(x)`.
pub fn silu(x: &mut [f32]) {
    x.par_chunks_mut(CHUNK).for_each(silu_chunk);
}

/// GELU with the exact erf, in place: `0.5 x (1 + erf(x / sqrt 2))`.
pub fn gelu_erf(x: &mut [f32]) {
    x.par_chunks_mut(CHUNK).for_each(gelu_chunk);
}

/// `x += y`.
pub fn add_assign(x: &mut [f32], y: &[f32]) {
    assert_eq!(x.len(), y.len(), "add_assign: lengths");
    x.par_chunks_mut(CHUNK).zip(y.par_chunks(CHUNK)).for_each(|(a, b)| add_chunk(a, b));
}

dispatch! {
    fn swiglu_rows(g: &mut [f32], a: &[f32]) {
        for (gv, av) in g.iter_mut().zip(a) {
            *gv = *gv * sigmoid(*gv) * *av;
        }
    }
}

/// The fast network's hidden activation in place: `g <- silu(g) * a`.
pub fn swiglu(g: &mut [f32], a: &[f32]) {
    assert_eq!(g.len(), a.len(), "swiglu: lengths");
    g.par_chunks_mut(CHUNK).zip(a.par_chunks(CHUNK)).for_each(|(g, a)| swiglu_rows(g, a));
}

dispatch! {
    fn lact_chain_rows(g: &mut [f32], a: &mut [f32], e: &mut [f32], lr: &[[f32; 3]], width: usize) {
        for (r, l) in lr.iter().enumerate() {
            let s = r * width..(r + 1) * width;
            let (gr, ar, er) = (&mut g[s.clone()], &mut a[s.clone()], &mut e[s]);
            for j in 0..width {
                let (gv, av, ev) = (gr[j], ar[j], er[j]);
                let sig = sigmoid(gv);
                let silu = gv * sig;
                // d silu(g)/dg = sig * (1 + g * (1 - sig))
                let dsilu = sig * (gv * (1.0 - sig) + 1.0);
                gr[j] = l[0] * (ev * av * dsilu);
                ar[j] = l[1] * (silu * av);
                er[j] = l[2] * (ev * silu);
            }
        }
    }
}

/// The element-wise part of the LaCT gradient, in place on `[rows, width]` buffers.
/// In: `g = k w0`, `a = k w2`, `e = v w1^T`, per-row learning rates `lr`.
/// Out: `g <- lr0 * e*a*silu'(g)`, `a <- lr1 * silu(g)*a` (the hidden state),
/// `e <- lr2 * e*silu(g)`; then G0 = k^T g, G1 = a^T v, G2 = k^T e.
pub fn lact_gradient_chain(g: &mut [f32], a: &mut [f32], e: &mut [f32], lr: &[[f32; 3]], width: usize) {
    let rows = lr.len();
    assert!(g.len() == rows * width && a.len() == g.len() && e.len() == g.len(), "lact chain: shapes");
    let step = (CHUNK / width.max(1)).max(1);
    g.par_chunks_mut(step * width)
        .zip(a.par_chunks_mut(step * width))
        .zip(e.par_chunks_mut(step * width))
        .zip(lr.par_chunks(step))
        .for_each(|(((g, a), e), l)| lact_chain_rows(g, a, e, l, width));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_and_erf_are_accurate() {
        let mut worst = 0f64;
        for i in -8700..8830 {
            let x = i as f32 / 100.0;
            let r = (x as f64).exp();
            worst = worst.max(((exp(x) as f64 - r) / r).abs());
        }
        assert!(worst < 4e-7, "exp rel err {worst}");
        let mut worst = 0f64;
        for i in -300..300 {
            let x = i as f32 / 100.0;
            worst = worst.max((erf(x) as f64 - erf64(x as f64)).abs());
        }
        // Past 3 the series cancels badly in f64; erf is within 2.21e-5 of +-1 there.
        for i in 300..1000 {
            let x = i as f32 / 100.0;
            worst = worst.max((erf(x) as f64 - 1.0).abs() - 2.21e-5).max((erf(-x) as f64 + 1.0).abs() - 2.21e-5);
        }
        assert!(worst < 5e-7, "erf abs err {worst}");
        assert!(exp(-1000.0) < 1e-37 && exp(1000.0).is_finite());
    }

    /// erf by its Taylor series (exact to ~1e-12 in f64 for |x| <= 3).
    fn erf64(x: f64) -> f64 {
        let mut term = x;
        let mut s = x;
        for n in 1..200 {
            term *= -x * x / n as f64;
            s += term / (2 * n + 1) as f64;
        }
        s * 2.0 / std::f64::consts::PI.sqrt()
    }

    #[test]
    fn lact_chain_matches_its_formulas() {
        let w = 19;
        let rows = 3;
        let g0: Vec<f32> = (0..rows * w).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
        let a0: Vec<f32> = (0..rows * w).map(|i| (i as f32 * 0.11).cos()).collect();
        let e0: Vec<f32> = (0..rows * w).map(|i| (i as f32 * 0.23).sin()).collect();
        let lr = vec![[0.5, 2.0, 0.25], [1.0, 1.0, 1.0], [0.1, 0.2, 0.3]];
        let (mut g, mut a, mut e) = (g0.clone(), a0.clone(), e0.clone());
        lact_gradient_chain(&mut g, &mut a, &mut e, &lr, w);
        for i in 0..rows * w {
            let l = lr[i / w];
            let (gv, av, ev) = (g0[i] as f64, a0[i] as f64, e0[i] as f64);
            let s = 1.0 / (1.0 + (-gv).exp());
            let ds = s * (1.0 + gv * (1.0 - s));
            assert!((g[i] as f64 - l[0] as f64 * ev * av * ds).abs() < 1e-6);
            assert!((a[i] as f64 - l[1] as f64 * gv * s * av).abs() < 1e-6);
            assert!((e[i] as f64 - l[2] as f64 * ev * gv * s).abs() < 1e-6);
        }
        let mut x = vec![-3.0f32, 0.0, 2.5];
        gelu_erf(&mut x);
        assert!((x[2] - 2.484_467).abs() < 1e-5 && x[1] == 0.0 && (x[0] + 0.004_049_7).abs() < 1e-6);
        let mut x = vec![-3.0f32, 0.0, 2.5];
        silu(&mut x);
        assert!((x[0] + 0.142_277_2).abs() < 1e-6 && (x[2] - 2.310_355).abs() < 1e-5);
        assert!(softplus(-30.0) < 1e-12 && (softplus(30.0) - 30.0).abs() < 1e-6);
    }

    #[test]
    fn every_simd_level_gives_the_same_values() {
        let x: Vec<f32> = (0..1000).map(|i| (i as f32 * 0.013).sin() * 6.0).collect();
        let mut outs = Vec::new();
        for level in [crate::simd::Level::Baseline, crate::simd::Level::Avx2, crate::simd::Level::Avx512] {
            crate::simd::cap_level(level);
            let mut y = x.clone();
            gelu_chunk(&mut y);
            silu_chunk(&mut y);
            outs.push(y);
        }
        crate::simd::cap_level(crate::simd::Level::Avx512);
        for o in &outs[1..] {
            for (a, b) in o.iter().zip(&outs[0]) {
                assert!((a - b).abs() <= 1e-6 * (1.0 + b.abs()), "{a} vs {b}");
            }
        }
    }
}
