//! Image losses on `[H, W, 3]` tensors, differentiable through candle's
//! autograd: L1, L2 and SSIM (the standard 11x11 Gaussian window, sigma 1.5,
//! zero padding, as `metrics::ssim`), combinable with weights.
//!
//! SSIM's Gaussian blur is written as two matrix products with banded
//! matrices (`G_h X G_w^T`), which autograd differentiates without a custom op.
//! A VGG perceptual loss is not offered: its pretrained weights are not
//! available from a package registry.

use candle_core::{DType, Device, Result, Tensor};

/// Weights of the loss terms: `l1 * L1 + l2 * L2 + ssim * (1 - SSIM)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    pub l1: f32,
    pub l2: f32,
    pub ssim: f32,
}

impl Default for LossWeights {
    /// 3DGS's choice: 0.8 L1 + 0.2 D-SSIM.
    fn default() -> Self {
        Self { l1: 0.8, l2: 0.0, ssim: 0.2 }
    }
}

/// Mean absolute error.
pub fn l1(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    (a - b)?.abs()?.mean_all()
}

/// Mean squared error.
pub fn l2(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    (a - b)?.sqr()?.mean_all()
}

/// The `[n, n]` matrix of a zero-padded 11-tap Gaussian filter along one axis.
fn blur_matrix(n: usize, device: &Device) -> Result<Tensor> {
    let sigma = 1.5f64;
    let taps: Vec<f64> = (0..11).map(|i| (-((i as f64 - 5.0).powi(2)) / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f64 = taps.iter().sum();
    let mut m = vec![0.0f32; n * n];
    for i in 0..n {
        for (t, w) in taps.iter().enumerate() {
            let j = i as isize + t as isize - 5;
            if j >= 0 && (j as usize) < n {
                m[i * n + j as usize] = (w / sum) as f32;
            }
        }
    }
    Tensor::from_vec(m, (n, n), device)
}

/// Mean SSIM of two `[H, W, 3]` images in [0, 1].
pub fn ssim(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let (h, w, c) = a.dims3()?;
    let gh = blur_matrix(h, a.device())?.broadcast_left(c)?.contiguous()?;
    let gwt = blur_matrix(w, a.device())?.t()?.broadcast_left(c)?.contiguous()?;
    let blur = |x: &Tensor| -> Result<Tensor> { gh.matmul(x)?.matmul(&gwt) };
    let x = a.permute((2, 0, 1))?.contiguous()?;
    let y = b.permute((2, 0, 1))?.contiguous()?;
    let (mx, my) = (blur(&x)?, blur(&y)?);
    let (mx2, my2, mxy) = (mx.sqr()?, my.sqr()?, (&mx * &my)?);
    let vx = (blur(&x.sqr()?)? - &mx2)?;
    let vy = (blur(&y.sqr()?)? - &my2)?;
    let cov = (blur(&(&x * &y)?)? - &mxy)?;
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let num = ((mxy * 2.0)? + c1)?.mul(&((cov * 2.0)? + c2)?)?;
    let den = ((mx2 + my2)? + c1)?.mul(&((vx + vy)? + c2)?)?;
    (num / den)?.mean_all()
}

/// The weighted loss of a render against its target.
pub fn weighted(render: &Tensor, target: &Tensor, w: &LossWeights) -> Result<Tensor> {
    let mut total = Tensor::zeros((), DType::F32, render.device())?;
    if w.l1 != 0.0 {
        total = (total + (l1(render, target)? * w.l1 as f64)?)?;
    }
    if w.l2 != 0.0 {
        total = (total + (l2(render, target)? * w.l2 as f64)?)?;
    }
    if w.ssim != 0.0 {
        total = (total + ((1.0 - ssim(render, target)?)? * w.ssim as f64)?)?;
    }
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn image(w: usize, h: usize, f: impl Fn(usize) -> f32) -> Vec<f32> {
        (0..w * h * 3).map(f).collect()
    }

    #[test]
    fn ssim_matches_the_metric_and_has_gradients() {
        let (w, h) = (24, 16);
        let a = image(w, h, |i| (0.5 + 0.4 * (0.37 * i as f64).sin()) as f32);
        let b: Vec<f32> = a.iter().enumerate().map(|(i, &x)| (x as f64 + 0.15 * (1.3 * i as f64).cos()).clamp(0.0, 1.0) as f32).collect();
        let dev = Device::Cpu;
        let ta = Var::from_vec(a.clone(), (h, w, 3), &dev).unwrap();
        let tb = Tensor::from_vec(b.clone(), (h, w, 3), &dev).unwrap();
        let s = ssim(ta.as_tensor(), &tb).unwrap().to_scalar::<f32>().unwrap() as f64;
        assert!((s - crate::metrics::ssim(&a, &b, w, h)).abs() < 1e-5, "{s}");
        // Gradient by central differences on a few pixels.
        let loss = weighted(ta.as_tensor(), &tb, &LossWeights { l1: 0.3, l2: 0.5, ssim: 0.2 }).unwrap();
        let grads = loss.backward().unwrap();
        let g: Vec<f32> = grads.get(&ta).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let f = |v: &[f32]| {
            let t = Tensor::from_vec(v.to_vec(), (h, w, 3), &dev).unwrap();
            weighted(&t, &tb, &LossWeights { l1: 0.3, l2: 0.5, ssim: 0.2 }).unwrap().to_scalar::<f32>().unwrap() as f64
        };
        for p in [0usize, 100, 517, 1000] {
            let mut up = a.clone();
            let mut dn = a.clone();
            up[p] += 1e-2;
            dn[p] -= 1e-2;
            let fd = (f(&up) - f(&dn)) / 2e-2;
            assert!((fd - g[p] as f64).abs() < 0.05 * fd.abs() + 2e-5, "pixel {p}: {fd} vs {}", g[p]);
        }
    }
}
