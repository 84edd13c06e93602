//! Image losses on `[H, W, 3]` tensors, differentiable through candle's
//! autograd: L1, L2 and SSIM (the standard 11x11 Gaussian window, sigma 1.5,
//! zero padding, as `metrics::ssim`), combinable with weights.
//!
//! SSIM's Gaussian blur is a small candle op (separable 11 taps) whose
//! backward is the same blur: the zero-padded symmetric filter is a symmetric
//! linear map.
//! A VGG perceptual loss is not offered: its pretrained weights are not
//! available from a package registry.

use candle_core::{DType, Result, Tensor};

/// Weights of the loss terms: `l1 * L1 + l2 * L2 + ssim * (1 - SSIM)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    pub l1: f32,
    pub l2: f32,
    pub ssim: f32,
    /// Weight of the point loss against known scene geometry (training on
    /// procedural scenes; see `lrm::point_loss`); 0 turns it off.
    pub points: f32,
}

impl Default for LossWeights {
    /// 3DGS's choice: 0.8 L1 + 0.2 D-SSIM.
    fn default() -> Self {
        Self { l1: 0.8, l2: 0.0, ssim: 0.2, points: 0.0 }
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

/// The SSIM window over each of the `c` planes of `[C, H, W]` floats (in parallel).
fn blur_planes(x: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    use rayon::prelude::*;
    x.par_chunks(h * w)
        .take(c)
        .flat_map_iter(|plane| {
            let p: Vec<f64> = plane.iter().map(|&v| v as f64).collect();
            ttt_scene::metrics::gaussian_blur(&p, w, h).into_iter().map(|v| v as f32)
        })
        .collect()
}

/// The Gaussian blur as a candle op. The zero-padded filter with a symmetric
/// kernel is a symmetric linear map, so its backward is the same blur.
struct GaussianBlur;

impl candle_core::CustomOp1 for GaussianBlur {
    fn name(&self) -> &'static str {
        "ssim-gaussian-blur"
    }

    fn cpu_fwd(
        &self,
        storage: &candle_core::CpuStorage,
        layout: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let (c, h, w) = layout.shape().dims3()?;
        let data = match storage {
            candle_core::CpuStorage::F32(v) => v,
            _ => candle_core::bail!("blur expects float32"),
        };
        let Some((a, b)) = layout.contiguous_offsets() else { candle_core::bail!("blur expects a contiguous tensor") };
        Ok((candle_core::CpuStorage::F32(blur_planes(&data[a..b], c, h, w)), layout.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op1(GaussianBlur)?))
    }
}

fn blur(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(GaussianBlur)
}

/// Mean SSIM of two `[H, W, 3]` images in [0, 1].
pub fn ssim(a: &Tensor, b: &Tensor) -> Result<Tensor> {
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
    use candle_core::{Device, Var};

    fn image(w: usize, h: usize, f: impl Fn(usize) -> f32) -> Vec<f32> {
        (0..w * h * 3).map(f).collect()
    }

    #[test]
    fn ssim_matches_the_metric_and_has_gradients() {
        let (w, h) = (24, 16);
        let a = image(w, h, |i| (0.5 + 0.4 * (0.37 * i as f64).sin()) as f32);
        let b: Vec<f32> = a
            .iter()
            .enumerate()
            .map(|(i, &x)| (x as f64 + 0.15 * (1.3 * i as f64).cos()).clamp(0.0, 1.0) as f32)
            .collect();
        let dev = Device::Cpu;
        let ta = Var::from_vec(a.clone(), (h, w, 3), &dev).unwrap();
        let tb = Tensor::from_vec(b.clone(), (h, w, 3), &dev).unwrap();
        let s = ssim(ta.as_tensor(), &tb).unwrap().to_scalar::<f32>().unwrap() as f64;
        assert!((s - ttt_scene::metrics::ssim(&a, &b, w, h)).abs() < 1e-5, "{s}");
        // Gradient by central differences on a few pixels.
        let loss = weighted(ta.as_tensor(), &tb, &LossWeights { l1: 0.3, l2: 0.5, ssim: 0.2, points: 0.0 }).unwrap();
        let grads = loss.backward().unwrap();
        let g: Vec<f32> = grads.get(&ta).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let f = |v: &[f32]| {
            let t = Tensor::from_vec(v.to_vec(), (h, w, 3), &dev).unwrap();
            weighted(&t, &tb, &LossWeights { l1: 0.3, l2: 0.5, ssim: 0.2, points: 0.0 })
                .unwrap()
                .to_scalar::<f32>()
                .unwrap() as f64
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
