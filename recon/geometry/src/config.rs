//! The StreamVGGT configuration: the official defaults (VGGT-1B, StreamVGGT)
//! or the constructor arguments a config file records (the parity fixture's
//! `config.json` layout: `Aggregator`, `patch_embed_dinov2`, `CameraHead`,
//! `depth_head`).

use std::path::Path;

use serde_json::Value;

use crate::GeometryError;

/// Sizes of the whole model.
#[derive(Clone, Debug, PartialEq)]
pub struct VggtConfig {
    /// Training image size: the DINOv2 position-embedding grid is `img_size / patch_size` square.
    pub img_size: usize,
    pub patch_size: usize,
    /// Aggregator width E (the heads read 2E: frame and global outputs side by side).
    pub embed_dim: usize,
    /// Frame/global block pairs.
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_ratio: f64,
    /// Aggregator register tokens (after the camera token).
    pub num_register_tokens: usize,
    pub rope_freq: f32,
    pub dino: DinoConfig,
    pub camera: CameraConfig,
    pub dpt: DptConfig,
}

/// The DINOv2 patch embedder.
#[derive(Clone, Debug, PartialEq)]
pub struct DinoConfig {
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_ratio: f64,
    pub num_register_tokens: usize,
}

/// The iterative camera head.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraConfig {
    pub trunk_depth: usize,
    pub num_heads: usize,
    pub mlp_ratio: f64,
    /// Refinement iterations (the official forward's default, 4).
    pub iterations: usize,
}

/// The depth and point DPT heads.
#[derive(Clone, Debug, PartialEq)]
pub struct DptConfig {
    pub features: usize,
    pub out_channels: [usize; 4],
    /// Aggregator layers the heads read.
    pub layers: [usize; 4],
}

impl VggtConfig {
    /// The published StreamVGGT / VGGT-1B sizes.
    pub fn official() -> Self {
        Self {
            img_size: 518,
            patch_size: 14,
            embed_dim: 1024,
            depth: 24,
            num_heads: 16,
            mlp_ratio: 4.0,
            num_register_tokens: 4,
            rope_freq: 100.0,
            dino: DinoConfig { depth: 24, num_heads: 16, mlp_ratio: 4.0, num_register_tokens: 4 },
            camera: CameraConfig { trunk_depth: 4, num_heads: 16, mlp_ratio: 4.0, iterations: 4 },
            dpt: DptConfig { features: 256, out_channels: [256, 512, 1024, 1024], layers: [4, 11, 17, 23] },
        }
    }

    /// Reads a config file; a missing field takes the official value.
    pub fn from_file(path: &Path) -> Result<Self, GeometryError> {
        let err = |message: String| GeometryError::Config { path: path.display().to_string(), message };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let v: Value = serde_json::from_str(&text).map_err(|e| err(format!("not valid JSON ({e})")))?;
        Self::from_value(&v).map_err(err)
    }

    /// The config from a parsed file.
    pub fn from_value(v: &Value) -> Result<Self, String> {
        let mut c = Self::official();
        let num = |obj: &Value, key: &str, default: f64| -> Result<f64, String> {
            match obj.get(key) {
                None | Some(Value::Null) => Ok(default),
                Some(x) => x.as_f64().ok_or_else(|| format!("\"{key}\" is not a number")),
            }
        };
        let int = |obj: &Value, key: &str, default: usize| -> Result<usize, String> {
            let x = num(obj, key, default as f64)?;
            if x < 0.0 || x.fract() != 0.0 || x > 1e9 {
                return Err(format!("\"{key}\" = {x} is not a count"));
            }
            Ok(x as usize)
        };
        let four = |obj: &Value, key: &str, default: [usize; 4]| -> Result<[usize; 4], String> {
            match obj.get(key) {
                None => Ok(default),
                Some(Value::Array(a)) if a.len() == 4 => {
                    let mut out = [0; 4];
                    for (o, x) in out.iter_mut().zip(a) {
                        *o = x.as_u64().ok_or_else(|| format!("\"{key}\" holds a non-count"))? as usize;
                    }
                    Ok(out)
                }
                Some(_) => Err(format!("\"{key}\" is not a list of 4 counts")),
            }
        };
        let null = Value::Null;
        let agg = v.get("Aggregator").unwrap_or(&null);
        c.img_size = int(agg, "img_size", c.img_size)?;
        c.patch_size = int(agg, "patch_size", c.patch_size)?;
        c.embed_dim = int(agg, "embed_dim", c.embed_dim)?;
        c.depth = int(agg, "depth", c.depth)?;
        c.num_heads = int(agg, "num_heads", c.num_heads)?;
        c.mlp_ratio = num(agg, "mlp_ratio", c.mlp_ratio)?;
        c.num_register_tokens = int(agg, "num_register_tokens", c.num_register_tokens)?;
        c.rope_freq = num(agg, "rope_freq", c.rope_freq as f64)? as f32;
        let dino = v.get("patch_embed_dinov2").unwrap_or(&null);
        c.dino.depth = int(dino, "depth", c.dino.depth)?;
        c.dino.num_heads = int(dino, "num_heads", c.dino.num_heads)?;
        c.dino.mlp_ratio = num(dino, "mlp_ratio", c.dino.mlp_ratio)?;
        c.dino.num_register_tokens = int(dino, "num_register_tokens", c.dino.num_register_tokens)?;
        let cam = v.get("CameraHead").unwrap_or(&null);
        c.camera.trunk_depth = int(cam, "trunk_depth", c.camera.trunk_depth)?;
        c.camera.num_heads = int(cam, "num_heads", c.camera.num_heads)?;
        c.camera.mlp_ratio = num(cam, "mlp_ratio", c.camera.mlp_ratio)?;
        let dpt = v.get("depth_head").unwrap_or(&null);
        c.dpt.features = int(dpt, "features", c.dpt.features)?;
        c.dpt.out_channels = four(dpt, "out_channels", c.dpt.out_channels)?;
        c.dpt.layers = four(dpt, "intermediate_layer_idx", c.dpt.layers)?;
        c.check()?;
        Ok(c)
    }

    /// Refuses sizes the architecture cannot take.
    pub fn check(&self) -> Result<(), String> {
        let e = self.embed_dim;
        if self.num_heads == 0 || !e.is_multiple_of(self.num_heads) || !(e / self.num_heads).is_multiple_of(4) {
            return Err(format!(
                "embed_dim {e} over {} heads: the head size must divide by 4 (2D RoPE)",
                self.num_heads
            ));
        }
        if self.dino.num_heads == 0 || !e.is_multiple_of(self.dino.num_heads) {
            return Err(format!("embed_dim {e} does not split over {} DINOv2 heads", self.dino.num_heads));
        }
        if self.camera.num_heads == 0 || !(2 * e).is_multiple_of(self.camera.num_heads) {
            return Err(format!(
                "the camera head's width {} does not split over {} heads",
                2 * e,
                self.camera.num_heads
            ));
        }
        if self.patch_size == 0 || self.img_size < self.patch_size {
            return Err(format!("img_size {} and patch_size {} make no patch grid", self.img_size, self.patch_size));
        }
        if let Some(l) = self.dpt.layers.iter().find(|&&l| l >= self.depth) {
            return Err(format!("the DPT heads read layer {l}, the aggregator has {}", self.depth));
        }
        Ok(())
    }

    /// Head size of the aggregator's attention.
    pub fn head_dim(&self) -> usize {
        self.embed_dim / self.num_heads
    }

    /// Tokens before the patches in each frame: the camera token and the registers.
    pub fn patch_start(&self) -> usize {
        1 + self.num_register_tokens
    }
}
