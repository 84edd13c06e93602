//! The fixtures' tensor layouts as files: forward inputs
//! (`image`, `fxfycxcy`, `c2w`, `virtual_fxfycxcy`, `virtual_c2w`,
//! `virtual_input_indices`, batch first) and the five output tensors.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use super::gaussian_head::GaussianTensors;
use super::rays::ViewCamera;

/// One scene of a forward-inputs file.
pub struct ForwardScene {
    /// `[v, 3, H, W]` in [0, 1].
    pub images: Tensor,
    pub cameras: Vec<ViewCamera>,
    pub virtual_cameras: Vec<ViewCamera>,
    pub virtual_indices: Vec<usize>,
}

fn cams(k: &Tensor, c2w: &Tensor, what: &str) -> Result<Vec<ViewCamera>, String> {
    let k: Vec<Vec<f32>> = k.to_vec2().map_err(|e| format!("{what}fxfycxcy: {e}"))?;
    let m: Vec<Vec<Vec<f32>>> = c2w.to_vec3().map_err(|e| format!("{what}c2w: {e}"))?;
    k.iter()
        .zip(&m)
        .enumerate()
        .map(|(i, (k, m))| {
            if k.iter().any(|v| !v.is_finite()) || k[0] <= 0.0 || k[1] <= 0.0 {
                return Err(format!("{what}fxfycxcy of view {i} is not usable: {k:?}"));
            }
            if m.iter().flatten().any(|v| !v.is_finite()) {
                return Err(format!("{what}c2w of view {i} has non-finite entries"));
            }
            let c2w = [0, 1, 2, 3].map(|r| [m[r][0], m[r][1], m[r][2], m[r][3]]);
            let r = glam::Mat3::from_cols_array_2d(&[
                [c2w[0][0], c2w[1][0], c2w[2][0]],
                [c2w[0][1], c2w[1][1], c2w[2][1]],
                [c2w[0][2], c2w[1][2], c2w[2][2]],
            ]);
            if (r.determinant() - 1.0).abs() > 1e-2 {
                return Err(format!(
                    "{what}c2w of view {i} is not a rigid pose (rotation determinant {:.4})",
                    r.determinant()
                ));
            }
            Ok(ViewCamera { fxfycxcy: [k[0], k[1], k[2], k[3]], c2w })
        })
        .collect()
}

/// Reads a forward-inputs file; every problem names the tensor and what was expected.
pub fn read_forward_inputs(path: &Path, device: &Device) -> Result<Vec<ForwardScene>, String> {
    let t: HashMap<String, Tensor> =
        candle_core::safetensors::load(path, device).map_err(|e| format!("not a readable safetensors file ({e})"))?;
    let get = |name: &str, rank: usize| -> Result<&Tensor, String> {
        let x = t.get(name).ok_or_else(|| format!("missing tensor \"{name}\""))?;
        if x.rank() != rank {
            return Err(format!("tensor \"{name}\" has shape {:?}, expected {rank} dimensions", x.dims()));
        }
        Ok(x)
    };
    let image = get("image", 5)?;
    let (b, v, c, _, _) = image.dims5().map_err(|e| e.to_string())?;
    if c != 3 {
        return Err(format!("tensor \"image\" has shape {:?}, expected [b, v, 3, H, W]", image.dims()));
    }
    let k = get("fxfycxcy", 3)?;
    let c2w = get("c2w", 4)?;
    let vk = get("virtual_fxfycxcy", 3)?;
    let vc2w = get("virtual_c2w", 4)?;
    let vidx = get("virtual_input_indices", 2)?;
    let u = vidx.dims()[1];
    for (name, x, want) in [
        ("fxfycxcy", k, vec![b, v, 4]),
        ("c2w", c2w, vec![b, v, 4, 4]),
        ("virtual_fxfycxcy", vk, vec![b, u, 4]),
        ("virtual_c2w", vc2w, vec![b, u, 4, 4]),
        ("virtual_input_indices", vidx, vec![b, u]),
    ] {
        if x.dims() != want.as_slice() {
            return Err(format!("tensor \"{name}\" has shape {:?}, expected {want:?}", x.dims()));
        }
    }
    let f32s = |x: &Tensor| x.to_dtype(DType::F32).map_err(|e| e.to_string());
    let (image, k, c2w, vk, vc2w) = (f32s(image)?, f32s(k)?, f32s(c2w)?, f32s(vk)?, f32s(vc2w)?);
    let idx_all = vidx.to_dtype(DType::I64).map_err(|e| e.to_string())?;
    (0..b)
        .map(|s| {
            let at = |x: &Tensor| x.get(s).map_err(|e| e.to_string());
            let idx: Vec<i64> = at(&idx_all)?.to_vec1().map_err(|e| e.to_string())?;
            if let Some(bad) = idx.iter().find(|&&i| i < 0 || i as usize >= v) {
                return Err(format!("virtual_input_indices holds {bad}, but there are {v} input views"));
            }
            let images = at(&image)?;
            let (lo, hi) = (
                images.min_all().and_then(|t| t.to_scalar::<f32>()),
                images.max_all().and_then(|t| t.to_scalar::<f32>()),
            );
            match (lo, hi) {
                (Ok(lo), Ok(hi)) if lo.is_finite() && hi.is_finite() => {}
                _ => return Err(format!("image of scene {s} has non-finite values")),
            }
            Ok(ForwardScene {
                images,
                cameras: cams(&at(&k)?, &at(&c2w)?, "")?,
                virtual_cameras: cams(&at(&vk)?, &at(&vc2w)?, "virtual_")?,
                virtual_indices: idx.into_iter().map(|i| i as usize).collect(),
            })
        })
        .collect()
}

/// Writes the five output tensors, batch first, atomically.
pub fn write_outputs(path: &Path, scenes: &[GaussianTensors]) -> Result<(), String> {
    let stack = |f: fn(&GaussianTensors) -> &Tensor| -> Result<Tensor, String> {
        Tensor::stack(&scenes.iter().map(f).collect::<Vec<_>>(), 0).map_err(|e| e.to_string())
    };
    let tensors = HashMap::from([
        ("xyz".to_string(), stack(|g| &g.xyz)?),
        ("features".to_string(), stack(|g| &g.features)?),
        ("scaling".to_string(), stack(|g| &g.scaling)?),
        ("rotation".to_string(), stack(|g| &g.rotation)?),
        ("opacity".to_string(), stack(|g| &g.opacity)?),
    ]);
    ttt_scene::atomic_write::write_atomic_via(path, |tmp| {
        candle_core::safetensors::save(&tensors, tmp).map_err(|e| std::io::Error::other(e.to_string()))
    })
    .map_err(|e| e.to_string())
}
