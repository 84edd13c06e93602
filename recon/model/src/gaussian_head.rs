//! The Gaussian head's post-processing: one Gaussian per pixel of each
//! virtual view, placed along the pixel's ray.

use candle_core::{Device, Result, Tensor, D};

use super::config::ModelConfig;
use super::grad_ops::gaussian_decode::PackedDecode;
use super::layers::{sigmoid, tracked_f32};
use super::rays::ViewCamera;
use ttt_scene::gaussians::GaussianSet;

/// Shift applied to the raw log-scales.
const SCALING_OFFSET: f64 = -2.3;
/// Shift applied to the raw opacity logits.
const OPACITY_OFFSET: f64 = -2.0;

/// The five Gaussian tensors as the official forward returns them (batch dropped):
/// `xyz [G, 3]`, `features [G, K, 3]`, `scaling [G, 3]`, `rotation [G, 4]`, `opacity [G, 1]`.
/// Order: virtual view, patch row, patch column, pixel row in patch, pixel column in patch.
#[derive(Clone, Debug)]
pub struct GaussianTensors {
    pub xyz: Tensor,
    pub features: Tensor,
    pub scaling: Tensor,
    pub rotation: Tensor,
    pub opacity: Tensor,
    /// The same five as one `[G, 11 + 3K]` tensor in the rasterizer's packed layout, where
    /// the decoder made them that way (the training path, `grad_ops::gaussian_decode`); the fields are views
    /// of it. `None` for any set built or changed otherwise.
    pub packed: Option<Tensor>,
}

/// Ray origins and directions `[G, 3]` in patch-major order.
fn patch_major_rays(cams: &[ViewCamera], h: usize, w: usize, p: usize, device: &Device) -> Result<(Tensor, Tensor)> {
    let mut o = Vec::with_capacity(cams.len() * h * w * 3);
    let mut d = Vec::with_capacity(cams.len() * h * w * 3);
    for cam in cams {
        for pr in 0..h / p {
            for pc in 0..w / p {
                for i in 0..p {
                    for j in 0..p {
                        let (ro, rd) = cam.ray(pr * p + i, pc * p + j);
                        o.extend_from_slice(&ro.to_array());
                        d.extend_from_slice(&rd.to_array());
                    }
                }
            }
        }
    }
    let g = o.len() / 3;
    Ok((Tensor::from_vec(o, (g, 3), device)?, Tensor::from_vec(d, (g, 3), device)?))
}

/// Splits the decoder output `[u*N, C*p*p]` into Gaussians and applies the official post-processing.
pub fn decode_gaussians(
    out: &Tensor,
    cams: &[ViewCamera],
    h: usize,
    w: usize,
    cfg: &ModelConfig,
) -> Result<GaussianTensors> {
    let c = cfg.gaussian_channels();
    let k = ttt_scene::sh::sh_coeff_count(cfg.sh_degree);
    let g = out.dims2()?.0 * cfg.patch * cfg.patch;
    let raw = out.reshape((g, c))?;
    let (origins, dirs) = patch_major_rays(cams, h, w, cfg.patch, out.device())?;
    if tracked_f32(&[&raw]) {
        return decode_packed(&raw, &origins, &dirs, k, cfg);
    }
    decode_composed(&raw, &origins, &dirs, k, cfg)
}

/// The post-processing op by op, on raw channels `[G, C]` (inference, and the definition).
fn decode_composed(
    raw: &Tensor,
    origins: &Tensor,
    dirs: &Tensor,
    k: usize,
    cfg: &ModelConfig,
) -> Result<GaussianTensors> {
    let g = raw.dim(0)?;
    let xyz_raw = raw.narrow(1, 0, 3)?;
    let features = raw.narrow(1, 3, 3 * k)?.reshape((g, k, 3))?;
    let scale_raw = raw.narrow(1, 3 + 3 * k, 3)?;
    let rotation = raw.narrow(1, 6 + 3 * k, 4)?;
    let opacity_raw = raw.narrow(1, 10 + 3 * k, 1)?;
    let distance = (sigmoid(&xyz_raw.mean_keepdim(D::Minus1)?)? * cfg.max_dist as f64)?;
    let xyz = (origins + dirs.broadcast_mul(&distance)?)?;
    let scaling = (scale_raw + SCALING_OFFSET)?.minimum(cfg.max_scaling as f64)?;
    let opacity = (opacity_raw + OPACITY_OFFSET)?;
    Ok(GaussianTensors {
        xyz,
        features: features.contiguous()?,
        scaling,
        rotation: rotation.contiguous()?,
        opacity,
        packed: None,
    })
}

/// The same post-processing as one differentiable op into the packed layout (training);
/// the five fields are views of the packed tensor.
fn decode_packed(
    raw: &Tensor,
    origins: &Tensor,
    dirs: &Tensor,
    k: usize,
    cfg: &ModelConfig,
) -> Result<GaussianTensors> {
    let g = raw.dim(0)?;
    let op = PackedDecode {
        coeffs: k,
        max_dist: cfg.max_dist,
        max_scaling: cfg.max_scaling,
        scaling_offset: SCALING_OFFSET as f32,
        opacity_offset: OPACITY_OFFSET as f32,
    };
    let packed = op.apply(raw, origins, dirs)?;
    Ok(GaussianTensors {
        xyz: packed.narrow(1, 0, 3)?,
        scaling: packed.narrow(1, 3, 3)?,
        rotation: packed.narrow(1, 6, 4)?,
        opacity: packed.narrow(1, 10, 1)?,
        features: packed.narrow(1, 11, 3 * k)?.reshape((g, k, 3))?,
        packed: Some(packed),
    })
}

impl GaussianTensors {
    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.xyz.dims().first().copied().unwrap_or(0)
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Concatenates two sets (Predict&Merge).
    pub fn concat(&self, other: &Self) -> Result<Self> {
        Ok(Self {
            xyz: Tensor::cat(&[&self.xyz, &other.xyz], 0)?,
            features: Tensor::cat(&[&self.features, &other.features], 0)?,
            scaling: Tensor::cat(&[&self.scaling, &other.scaling], 0)?,
            rotation: Tensor::cat(&[&self.rotation, &other.rotation], 0)?,
            opacity: Tensor::cat(&[&self.opacity, &other.opacity], 0)?,
            packed: None,
        })
    }

    /// As a `GaussianSet` (raw parameters, as the PLY stores them).
    pub fn to_gaussian_set(&self) -> Result<GaussianSet> {
        let k = self.features.dims3()?.1;
        let degree = ttt_scene::sh::sh_degree_for_coeffs(k)
            .ok_or_else(|| candle_core::Error::Msg(format!("{k} SH coefficients")))?;
        let rows3 = |t: &Tensor| -> Result<Vec<[f32; 3]>> {
            Ok(t.to_vec2::<f32>()?.into_iter().map(|r| [r[0], r[1], r[2]]).collect())
        };
        let mut set = GaussianSet::empty(degree);
        set.means = rows3(&self.xyz)?;
        set.log_scales = rows3(&self.scaling)?;
        set.rotations = self.rotation.to_vec2::<f32>()?.into_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect();
        set.opacity_logits = self.opacity.flatten_all()?.to_vec1()?;
        set.sh = self.features.flatten_all()?.to_vec1::<f32>()?.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        Ok(set)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grad_ops::max_abs;
    use candle_core::Var;

    /// The five fields in the packed layout, as the trainer concatenates them.
    fn packed_of(g: &GaussianTensors) -> Tensor {
        let n = g.xyz.dim(0).unwrap();
        let f = g.features.reshape((n, ())).unwrap();
        Tensor::cat(&[&g.xyz, &g.scaling, &g.rotation, &g.opacity, &f], 1).unwrap()
    }

    #[test]
    fn the_packed_op_matches_the_composed_post_processing() {
        let dev = Device::Cpu;
        let cfg = ModelConfig { sh_degree: 1, ..ModelConfig::new(64, 1, 32, 64, 2) };
        let k = ttt_scene::sh::sh_coeff_count(cfg.sh_degree);
        let (g, c) = (2500, 11 + 3 * k);
        // Scales around the clamp, so both sides of `min` are exercised.
        let raw0 = (Tensor::randn(0f32, 1.0, (g, c), &dev).unwrap() * 2.0).unwrap();
        let origins = Tensor::randn(0f32, 1.0, (g, 3), &dev).unwrap();
        let dirs = Tensor::randn(0f32, 1.0, (g, 3), &dev).unwrap();
        let probe = Tensor::randn(0f32, 1.0, (g, c), &dev).unwrap();
        let raw = Var::from_tensor(&raw0).unwrap();
        let fused = decode_packed(raw.as_tensor(), &origins, &dirs, k, &cfg).unwrap();
        let plain = decode_composed(raw.as_tensor(), &origins, &dirs, k, &cfg).unwrap();
        let (pf, pp) = (fused.packed.clone().unwrap(), packed_of(&plain));
        // Relative to the largest value (xyz reaches hundreds: max_dist is 500).
        let diff = max_abs(&(&pf - &pp).unwrap());
        assert!(diff < 1e-6 * max_abs(&pp), "forward: {diff} of {}", max_abs(&pp));
        // The fields are views of the packed tensor, in the same layout.
        assert!(max_abs(&(packed_of(&fused) - &pf).unwrap()) == 0.0);
        let gf = (&pf * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (&pp * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let (a, b) = (gf.get(raw.as_tensor()).unwrap(), gp.get(raw.as_tensor()).unwrap());
        let diff = max_abs(&(a - b).unwrap());
        assert!(diff < 1e-4 * max_abs(b), "gradient: {diff} of {}", max_abs(b));
    }
}
