//! Element-wise activations with a vectorisable exp and erf, and the fused element-wise
//! chains of the LaCT layer. Accuracy: exp within 4e-7 relative on the range used, erf within
//! 5e-7 absolute (Abramowitz-Stegun 7.1.26, 1.5e-7, plus f32 rounding), so the engine's outputs stay inside the
//! official-code parity bound (1e-4 relative) with a wide margin.

use rayon::prelude::*;

/// e^x for f32 (within 4e-7 relative), by Cody-Waite reduction to |r| <= ln2/2 and a
/// degree-7 Taylor polynomial;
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
    // 2^n from the bits of n + 127 + 2^23 (n + 127 in [1, 254] lands in the low mantissa
    // bits); no float-to-int conversion, which would keep LLVM from vectorising.
    p * f32::from_bits((n + (127.0 + 8_388_608.0)).to_bits() << 23)
}

/// erf(x) by Abramowitz-Stegun 7.1.26 (absolute error <= 1.5e-7, 5e-7 in f32).
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t * (0.254_829_6 + t * (-0.284_496_74 + t * (1.421_413_8 + t * (-1.453_152 + t * 1.061_405_4))));
    (1.0 - poly * exp(-a * a)).copysign(x)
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

dispatch! {
    fn silu_grad_chunk(x: &[f32], dy: &mut [f32]) {
        for (g, &v) in dy.iter_mut().zip(x) {
            let s = sigmoid(v);
            *g *= s * (1.0 + v * (1.0 - s));
        }
    }
}

dispatch! {
    fn gelu_grad_chunk(x: &[f32], dy: &mut [f32]) {
        // 1 / sqrt(2 pi): the standard normal density's constant.
        const INV_SQRT_2PI: f32 = 0.398_942_3;
        for (g, &v) in dy.iter_mut().zip(x) {
            let cdf = 0.5 * (1.0 + erf(v * std::f32::consts::FRAC_1_SQRT_2));
            *g *= cdf + v * INV_SQRT_2PI * exp(-0.5 * v * v);
        }
    }
}

/// SiLU's backward in place: `dy *= sigmoid(x) (1 + x (1 - sigmoid(x)))`.
pub fn silu_backward(x: &[f32], dy: &mut [f32]) {
    assert_eq!(x.len(), dy.len(), "silu_backward: lengths");
    dy.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(g, v)| silu_grad_chunk(v, g));
}

/// GELU's (exact erf) backward in place: `dy *= Phi(x) + x phi(x)`.
pub fn gelu_erf_backward(x: &[f32], dy: &mut [f32]) {
    assert_eq!(x.len(), dy.len(), "gelu_erf_backward: lengths");
    dy.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(g, v)| gelu_grad_chunk(v, g));
}

/// `x += y`.
pub fn add_assign(x: &mut [f32], y: &[f32]) {
    assert_eq!(x.len(), y.len(), "add_assign: lengths");
    x.par_chunks_mut(CHUNK).zip(y.par_chunks(CHUNK)).for_each(|(a, b)| add_chunk(a, b));
}

dispatch! {
    fn swiglu_rows(ga: &mut [f32], width: usize) {
        for r in ga.chunks_exact_mut(2 * width) {
            let (g, a) = r.split_at_mut(width);
            for (gv, av) in g.iter_mut().zip(a.iter()) {
                *gv = *gv * sigmoid(*gv) * *av;
            }
        }
    }
}

/// The fast network's hidden activation in place on rows laid out `[g | a]` (each of
/// `width`): `g <- silu(g) * a`.
pub fn swiglu(ga: &mut [f32], width: usize) {
    assert!(width > 0 && ga.len().is_multiple_of(2 * width), "swiglu: shapes");
    let step = (CHUNK / width).max(1) * 2 * width;
    ga.par_chunks_mut(step).for_each(|c| swiglu_rows(c, width));
}

dispatch! {
    fn lact_chain_rows(ga: &mut [f32], e: &mut [f32], lr: &[[f32; 3]], width: usize) {
        for (r, l) in lr.iter().enumerate() {
            let (g, a) = ga[2 * r * width..2 * (r + 1) * width].split_at_mut(width);
            let er = &mut e[r * width..(r + 1) * width];
            for j in 0..width {
                let (gv, av, ev) = (g[j], a[j], er[j]);
                let sig = sigmoid(gv);
                let silu = gv * sig;
                // d silu(g)/dg = sig * (1 + g * (1 - sig))
                let dsilu = sig * (gv * (1.0 - sig) + 1.0);
                g[j] = l[0] * (ev * av * dsilu);
                a[j] = l[2] * (ev * silu);
                er[j] = l[1] * (silu * av);
            }
        }
    }
}

/// The element-wise part of the LaCT gradient, in place. In: rows `ga = [k w0 | k w2]`
/// (`[rows, 2 width]`), `e = v w1^T` (`[rows, width]`), per-row learning rates `lr`.
/// Out: `ga <- [lr0 e a silu'(g) | lr2 e silu(g)]`, `e <- lr1 silu(g) a` (the hidden state),
/// so that `[G0 | G2] = k^T ga` and `G1 = e^T v`.
pub fn lact_gradient_chain(ga: &mut [f32], e: &mut [f32], lr: &[[f32; 3]], width: usize) {
    let rows = lr.len();
    assert!(ga.len() == 2 * rows * width && e.len() == rows * width, "lact chain: shapes");
    let step = (CHUNK / width.max(1)).max(1);
    ga.par_chunks_mut(2 * step * width)
        .zip(e.par_chunks_mut(step * width))
        .zip(lr.par_chunks(step))
        .for_each(|((ga, e), l)| lact_chain_rows(ga, e, l, width));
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
        let mut ga: Vec<f32> =
            (0..rows).flat_map(|r| g0[r * w..(r + 1) * w].iter().chain(&a0[r * w..(r + 1) * w])).copied().collect();
        let mut e = e0.clone();
        lact_gradient_chain(&mut ga, &mut e, &lr, w);
        for i in 0..rows * w {
            let l = lr[i / w];
            let (gv, av, ev) = (g0[i] as f64, a0[i] as f64, e0[i] as f64);
            let s = 1.0 / (1.0 + (-gv).exp());
            let ds = s * (1.0 + gv * (1.0 - s));
            let (r, j) = (i / w, i % w);
            assert!((ga[2 * r * w + j] as f64 - l[0] as f64 * ev * av * ds).abs() < 1e-6);
            assert!((ga[2 * r * w + w + j] as f64 - l[2] as f64 * ev * gv * s).abs() < 1e-6);
            assert!((e[i] as f64 - l[1] as f64 * gv * s * av).abs() < 1e-6);
        }
        let mut ga = vec![-3.0f32, 1.0, 2.0, 3.0];
        swiglu(&mut ga, 2);
        assert!((ga[0] + 3.0 * 0.047_425_87 * 2.0).abs() < 1e-6 && (ga[1] - 0.731_058_6 * 3.0).abs() < 1e-6);
        let mut x = vec![-3.0f32, 0.0, 2.5];
        gelu_erf(&mut x);
        assert!((x[2] - 2.484_467).abs() < 1e-5 && x[1] == 0.0 && (x[0] + 0.004_049_7).abs() < 1e-6);
        let mut x = vec![-3.0f32, 0.0, 2.5];
        silu(&mut x);
        assert!((x[0] + 0.142_277_2).abs() < 1e-6 && (x[2] - 2.310_355).abs() < 1e-5);
        assert!(softplus(-30.0) < 1e-12 && (softplus(30.0) - 30.0).abs() < 1e-6);
    }

    #[test]
    fn activation_derivatives_match_their_closed_forms() {
        // |x| <= 4: where erf64's series is exact in f64 (x / sqrt 2 <= 2.9).
        let x: Vec<f32> = (0..2000).map(|i| (i as f32 * 0.017).sin() * 4.0).collect();
        let (mut ds, mut dg) = (vec![1.5f32; x.len()], vec![1.5f32; x.len()]);
        silu_backward(&x, &mut ds);
        gelu_erf_backward(&x, &mut dg);
        for ((&v, &a), &b) in x.iter().zip(&ds).zip(&dg) {
            let v = v as f64;
            let s = 1.0 / (1.0 + (-v).exp());
            let silu = 1.5 * s * (1.0 + v * (1.0 - s));
            let h = 1e-4;
            let gelu = |u: f64| 0.5 * u * (1.0 + erf64(u / std::f64::consts::SQRT_2));
            let gelu_d = 1.5 * (gelu(v + h) - gelu(v - h)) / (2.0 * h);
            assert!((a as f64 - silu).abs() < 2e-6, "silu' at {v}: {a} vs {silu}");
            assert!((b as f64 - gelu_d).abs() < 2e-5, "gelu' at {v}: {b} vs {gelu_d}");
        }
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
