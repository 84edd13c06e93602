//! Image quality metrics: PSNR and the standard SSIM (11x11 Gaussian window,
//! sigma 1.5, K1 = 0.01, K2 = 0.03, data range 1), as in the 3DGS / LRM
//! evaluation code. Images are interleaved RGB floats in [0, 1].
//!
//! LPIPS is not offered: it needs pretrained VGG/AlexNet weights, and no
//! well-kept Rust crate ships them.

/// Mean squared error over all channels.
pub fn mse(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "images of different sizes");
    a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>() / a.len().max(1) as f64
}

/// PSNR in dB for data range 1 (`-10 log10(mse)`); capped at 100 dB for identical images.
pub fn psnr(a: &[f32], b: &[f32]) -> f64 {
    let m = mse(a, b);
    if m <= 1e-10 {
        100.0
    } else {
        -10.0 * m.log10()
    }
}

const WINDOW: usize = 11;
const SIGMA: f64 = 1.5;

fn gaussian_window() -> [f64; WINDOW] {
    let mut g = [0.0; WINDOW];
    let c = (WINDOW / 2) as f64;
    for (i, v) in g.iter_mut().enumerate() {
        *v = (-((i as f64 - c).powi(2)) / (2.0 * SIGMA * SIGMA)).exp();
    }
    let s: f64 = g.iter().sum();
    g.map(|v| v / s)
}

/// One 1D pass of the window with zero padding: `n` outputs, input sample
/// `i` read through `at(i)`.
fn pass<'a>(n: usize, g: &'a [f64; WINDOW], at: impl Fn(usize) -> f64 + 'a) -> impl Iterator<Item = f64> + 'a {
    let r = (WINDOW / 2) as isize;
    (0..n).map(move |i| {
        g.iter()
            .enumerate()
            .filter_map(|(k, gk)| {
                let s = i as isize + k as isize - r;
                (s >= 0 && (s as usize) < n).then(|| gk * at(s as usize))
            })
            .sum()
    })
}

/// The SSIM window (11x11 Gaussian, sigma 1.5) applied to a `w` x `h` plane,
/// separably, with zero padding ("same" size), as the usual
/// `conv2d(..., padding=window//2)`. The training loss uses it too.
pub fn gaussian_blur(x: &[f64], w: usize, h: usize) -> Vec<f64> {
    let g = gaussian_window();
    let mut tmp = Vec::with_capacity(w * h);
    for y in 0..h {
        tmp.extend(pass(w, &g, |i| x[y * w + i]));
    }
    let mut out = vec![0.0; w * h];
    for xx in 0..w {
        for (y, v) in pass(h, &g, |i| tmp[i * w + xx]).enumerate() {
            out[y * w + xx] = v;
        }
    }
    out
}

/// Mean SSIM over all pixels and the three channels.
pub fn ssim(a: &[f32], b: &[f32], width: usize, height: usize) -> f64 {
    assert_eq!(a.len(), width * height * 3, "image a is not {width}x{height} RGB");
    assert_eq!(b.len(), a.len(), "images of different sizes");
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let mut total = 0.0;
    for ch in 0..3 {
        let x: Vec<f64> = a.iter().skip(ch).step_by(3).map(|&v| v as f64).collect();
        let y: Vec<f64> = b.iter().skip(ch).step_by(3).map(|&v| v as f64).collect();
        let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
        let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
        let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
        let blur = |p: &[f64]| gaussian_blur(p, width, height);
        let (mx, my) = (blur(&x), blur(&y));
        let (sxx, syy, sxy) = (blur(&xx), blur(&yy), blur(&xy));
        for i in 0..width * height {
            let (vx, vy, cov) = (sxx[i] - mx[i] * mx[i], syy[i] - my[i] * my[i], sxy[i] - mx[i] * my[i]);
            total += ((2.0 * mx[i] * my[i] + c1) * (2.0 * cov + c2))
                / ((mx[i] * mx[i] + my[i] * my[i] + c1) * (vx + vy + c2));
        }
    }
    total / (3 * width * height) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut r = crate::demo::SplitMix64::new(seed);
        (0..n).map(|_| (r.next_u64() >> 40) as f32 / (1u64 << 24) as f32).collect()
    }

    /// Reference values from an independent NumPy implementation (direct 11x11
    /// 2D window, zero padding, as the 3DGS `ssim`) on the same inputs.
    #[test]
    fn matches_an_independent_implementation() {
        let (w, h) = (24, 16);
        let a: Vec<f32> = (0..w * h * 3).map(|i| (0.5 + 0.4 * (0.37 * i as f64).sin()) as f32).collect();
        let b: Vec<f32> = a
            .iter()
            .enumerate()
            .map(|(i, &x)| (x as f64 + 0.15 * (1.3 * i as f64).cos()).clamp(0.0, 1.0) as f32)
            .collect();
        assert!((ssim(&a, &b, w, h) - 0.948_266_002_969_410_7).abs() < 1e-6, "{}", ssim(&a, &b, w, h));
        assert!((psnr(&a, &b) - 19.649_859_336_173_265).abs() < 1e-4, "{}", psnr(&a, &b));
    }

    #[test]
    fn psnr_of_a_known_error() {
        let a = vec![0.5f32; 300];
        let b = vec![0.6f32; 300];
        assert!((psnr(&a, &b) - 20.0).abs() < 1e-4);
        assert_eq!(psnr(&a, &a), 100.0);
    }

    #[test]
    fn ssim_is_one_for_identical_and_drops_with_noise() {
        let (w, h) = (24, 16);
        let a = noise(w * h * 3, 1);
        assert!((ssim(&a, &a, w, h) - 1.0).abs() < 1e-9);
        let b: Vec<f32> =
            a.iter().zip(noise(w * h * 3, 2)).map(|(x, n)| (x + 0.2 * (n - 0.5)).clamp(0.0, 1.0)).collect();
        let s = ssim(&a, &b, w, h);
        assert!(s < 0.999 && s > 0.3, "{s}");
        assert!((s - ssim(&b, &a, w, h)).abs() < 1e-12, "SSIM is symmetric");
        let c: Vec<f32> =
            a.iter().zip(noise(w * h * 3, 2)).map(|(x, n)| (x + 0.4 * (n - 0.5)).clamp(0.0, 1.0)).collect();
        assert!(ssim(&a, &c, w, h) < s, "more noise, lower SSIM");
    }
}

/// A colour channel in [0, 1] as 8 bits: clamped, then rounded (every PNG
/// and texture the project writes from float images goes through this).
pub fn unit_to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

#[cfg(test)]
mod unit_to_u8_tests {
    #[test]
    fn clamps_and_rounds() {
        assert_eq!([-1.0, 0.0, 0.5, 1.0, 2.0, f32::NAN].map(super::unit_to_u8), [0, 0, 128, 255, 255, 0]);
    }
}
