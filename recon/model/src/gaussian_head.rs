//! The Gaussian head's post-processing: one Gaussian per pixel of each
//! virtual view, placed along the pixel's ray.

use candle_core::{Device, Result, Tensor, D};

use super::config::ModelConfig;
use super::layers::sigmoid;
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
    let xyz_raw = raw.narrow(1, 0, 3)?;
    let features = raw.narrow(1, 3, 3 * k)?.reshape((g, k, 3))?;
    let scale_raw = raw.narrow(1, 3 + 3 * k, 3)?;
    let rotation = raw.narrow(1, 6 + 3 * k, 4)?;
    let opacity_raw = raw.narrow(1, 10 + 3 * k, 1)?;
    let (origins, dirs) = patch_major_rays(cams, h, w, cfg.patch, out.device())?;
    let distance = (sigmoid(&xyz_raw.mean_keepdim(D::Minus1)?)? * cfg.max_dist as f64)?;
    let xyz = (origins + dirs.broadcast_mul(&distance)?)?;
    let scaling = (scale_raw + SCALING_OFFSET)?.minimum(cfg.max_scaling as f64)?;
    let opacity = (opacity_raw + OPACITY_OFFSET)?;
    Ok(GaussianTensors { xyz, features: features.contiguous()?, scaling, rotation: rotation.contiguous()?, opacity })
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
