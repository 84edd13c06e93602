//! Model configuration, read from the official YAML configs or the fixtures'
//! `config.json` (both carry the same `model:` tree).

use std::path::{Path, PathBuf};

use serde_json::Value;
use ttt_scene::Resolution;

/// How the fast weights are updated before they are applied.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Schedule {
    /// One update on all input tokens, then apply to every token.
    Full,
    /// Updates on consecutive chunks of `miniupdate_views` input views, then one apply.
    Ar,
}

/// Precision of the Newton-Schulz orthogonalisation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NsPrecision {
    /// Float32 throughout (the tight parity target).
    #[default]
    F32,
    /// Every operation's result rounded to bfloat16, as the official code runs it.
    Bf16,
}

/// Precision of the fast-weight products on the fused inference path: the update's
/// gradient GEMMs and the apply's `silu(q w0) * (q w2)` and `h w1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FastWeightPrecision {
    /// Float32 (as the official code runs them, bf16 or not).
    #[default]
    F32,
    /// Inputs rounded to bfloat16, float32 accumulation, on AMX tiles where the CPU has them
    /// (not in the official code: a speed mode, kept inside the same loose band).
    Bf16,
}

/// The optional selective update (paper appendix): Fisher EMA and elastic anchor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Elastic {
    pub lambda: f32,
    pub fisher_alpha: f32,
    pub anchor_beta: f32,
}

/// Everything the model needs to know about its shape and constants.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelConfig {
    pub d: usize,
    pub n_layer: usize,
    pub patch: usize,
    pub in_channels: usize,
    pub attn_head_dim: usize,
    pub lact_head_dim: usize,
    pub lact_inter_multi: usize,
    pub mlp_inter_multi: usize,
    pub muon_steps: usize,
    pub base_lr: f32,
    pub sh_degree: u32,
    pub schedule: Schedule,
    pub miniupdate_views: usize,
    /// `None` when `elastic_lambda` is 0 (the default).
    pub elastic: Option<Elastic>,
    pub max_dist: f32,
    pub max_scaling: f32,
    pub near_plane: f32,
    /// Fraction of Gaussians kept by opacity ("prune_ratio" in the official configs); 0 = no pruning.
    pub prune_keep: f32,
    /// Share of the rest drawn at random.
    pub prune_random: f32,
    pub ns_precision: NsPrecision,
    /// The fast-weight products' precision (fused inference path only; training is float32).
    pub fast_weight_precision: FastWeightPrecision,
    /// Training image size (height, width), if the config gives one.
    pub image_size: Option<(usize, usize)>,
}

/// A config file could not be used.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct ConfigError {
    pub path: PathBuf,
    pub message: String,
}

/// The image size inference runs at when a config gives none (the bundled model's).
pub const FALLBACK_RESOLUTION: Resolution = Resolution::new(96, 64);

impl ModelConfig {
    /// The config's image size, or `FALLBACK_RESOLUTION` when it gives none.
    pub fn resolution(&self) -> Resolution {
        self.image_size.map_or(FALLBACK_RESOLUTION, Resolution::from_hw)
    }

    /// A config of the given shape with the official code defaults for everything else
    /// (full schedule, SH 0, patch 8, MLP x4, 5 Muon steps, base lr 0.01, 4-view chunks).
    pub fn new(d: usize, n_layer: usize, attn_head_dim: usize, lact_head_dim: usize, lact_inter_multi: usize) -> Self {
        Self {
            d,
            n_layer,
            patch: 8,
            in_channels: 12,
            attn_head_dim,
            lact_head_dim,
            lact_inter_multi,
            mlp_inter_multi: 4,
            muon_steps: 5,
            base_lr: 0.01,
            sh_degree: 0,
            schedule: Schedule::Full,
            miniupdate_views: 4,
            elastic: None,
            max_dist: 500.0,
            max_scaling: -1.2,
            near_plane: 0.1,
            prune_keep: 0.0,
            prune_random: 0.0,
            ns_precision: NsPrecision::F32,
            fast_weight_precision: FastWeightPrecision::F32,
            image_size: None,
        }
    }

    /// Channels per Gaussian: xyz-raw 3, SH 3(sh+1)^2, scale 3, rotation 4, opacity 1.
    pub fn gaussian_channels(&self) -> usize {
        3 + 3 * ttt_scene::sh::sh_coeff_count(self.sh_degree) + 3 + 4 + 1
    }

    /// Multiply-adds x2 of one full-schedule forward pass over `views` input and `virtual_views`
    /// virtual views of `n` tokens each (matmuls only; norms and activations are small), as
    /// `(total, newton_schulz)`: the Newton-Schulz part is the same whatever the token count
    /// (and runs on every rank of a sharded pass).
    pub fn forward_flops(&self, views: usize, virtual_views: usize, n: usize) -> (f64, f64) {
        let (d, t, ti) = (self.d as f64, ((views + virtual_views) * n) as f64, (views * n) as f64);
        let (hd, dh) = (self.lact_head_dim as f64, self.lact_hidden() as f64);
        let heads = self.lact_heads() as f64;
        // Per step on the wide [m, n] orientation: A = X X^T (2 m^2 n), A A (2 m^3), B X (2 m^2 n).
        let ns =
            heads * 3.0 * self.muon_steps as f64 * (4.0 * hd.min(dh).powi(2) * hd.max(dh) + 2.0 * hd.min(dh).powi(3));
        let per_block = t * (2.0 * d * 3.0 * d + 2.0 * d * d) // attention projections
            + t * 4.0 * n as f64 * d // scores and weighted sum inside each view
            + t * (2.0 * d * 3.0 * d + 2.0 * d * 3.0 * heads + 2.0 * d * d) // LaCT projections
            + heads * ti * 12.0 * hd * dh // update: forward of the fast net and the three gradients
            + heads * t * 6.0 * hd * dh // apply
            + ns
            + t * 2.0 * 2.0 * d * self.mlp_inter_multi as f64 * d; // MLP
        let p2 = (self.patch * self.patch) as f64;
        let total = self.n_layer as f64 * per_block
            + t * 2.0 * 12.0 * p2 * d
            + (virtual_views * n) as f64 * 2.0 * d * self.gaussian_channels() as f64 * p2;
        (total, self.n_layer as f64 * ns)
    }

    /// Bytes of one LaCT update's gradients (the three matrices of every head, f32): what a
    /// sharded pass all-reduces per update.
    pub fn update_gradient_bytes(&self) -> usize {
        4 * 3 * self.lact_heads() * self.lact_head_dim * self.lact_hidden()
    }

    /// LaCT heads.
    pub fn lact_heads(&self) -> usize {
        self.d / self.lact_head_dim
    }

    /// Fast-weight hidden width.
    pub fn lact_hidden(&self) -> usize {
        self.lact_head_dim * self.lact_inter_multi
    }

    /// Attention heads.
    pub fn attn_heads(&self) -> usize {
        self.d / self.attn_head_dim
    }

    /// The config in the fixtures' `config.json` layout (which `from_file` reads back).
    pub fn to_json(&self) -> Value {
        let (h, w) = self.image_size.unwrap_or((0, 0));
        serde_json::json!({"model_config_passed_to_tttLRM": {"model": {
            "class_name": "model.model.tttLRM",
            "image_size": h, "image_size_x": w, "patch_size": self.patch, "in_channels": self.in_channels,
            "transformer": {"d": self.d, "n_layer": self.n_layer, "d_head": self.attn_head_dim},
            "ttt_scan": match self.schedule { Schedule::Full => "full", Schedule::Ar => "ar" },
            "miniupdate_views": self.miniupdate_views,
            "block_config": [
                {"type": "model.block.SelfAttention", "params": {"head_dim": self.attn_head_dim, "causal": false, "use_qk_norm": true}},
                {"type": "model.lact_ttt.FastWeightGluMLPMultihead", "params": {"head_dim": self.lact_head_dim, "inter_multi": self.lact_inter_multi,
                    "use_o_norm": true, "muon_update_steps": self.muon_steps, "base_lr": self.base_lr}},
                {"type": "model.block.MLP", "params": {"inter_multi": self.mlp_inter_multi}},
            ],
            "gaussians": {"sh_degree": self.sh_degree, "prune_ratio": self.prune_keep, "random_ratio": self.prune_random},
            "max_dist": self.max_dist, "max_scaling": self.max_scaling, "near_plane": self.near_plane,
        }}})
    }

    /// Reads a `.yaml`/`.yml` (official) or `.json` (fixture) config.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let err = |message: String| ConfigError { path: path.to_path_buf(), message };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        let value: Value = if ext == "yaml" || ext == "yml" {
            let yaml: serde_yaml::Value =
                serde_yaml::from_str(&text).map_err(|e| err(format!("not valid YAML ({e})")))?;
            serde_json::to_value(yaml).map_err(|e| err(e.to_string()))?
        } else {
            serde_json::from_str(&text).map_err(|e| err(format!("not valid JSON ({e})")))?
        };
        Self::from_value(&value).map_err(err)
    }

    /// Reads the config tree: the root, or `model_config_passed_to_tttLRM`, holding `model:`.
    /// OmegaConf references such as `near_plane: ${model.z_near}` are resolved.
    pub fn from_value(root: &Value) -> Result<Self, String> {
        let root = root.get("model_config_passed_to_tttLRM").unwrap_or(root);
        let root = &resolve_references(root, root, 0)?;
        let m = root.get("model").ok_or("no \"model\" section")?;
        let num = |v: Option<&Value>, what: &str| -> Result<Option<f64>, String> {
            match v {
                None | Some(Value::Null) => Ok(None),
                Some(v) => v.as_f64().map(Some).ok_or_else(|| format!("\"{what}\" must be a number, found {v}")),
            }
        };
        let need = |v: Option<&Value>, what: &str| -> Result<f64, String> {
            num(v, what)?.ok_or_else(|| format!("missing \"{what}\""))
        };
        let t = m.get("transformer").ok_or("missing \"model.transformer\"")?;
        let d = need(t.get("d"), "model.transformer.d")? as usize;
        let n_layer = need(t.get("n_layer"), "model.transformer.n_layer")? as usize;
        let blocks = m.get("block_config").and_then(Value::as_array).ok_or("missing \"model.block_config\"")?;
        let find = |suffix: &str| {
            blocks.iter().find(|b| b.get("type").and_then(Value::as_str).is_some_and(|t| t.ends_with(suffix)))
        };
        let attn = find("SelfAttention").ok_or("block_config has no SelfAttention")?;
        let lact = find("FastWeightGluMLPMultihead").ok_or("block_config has no FastWeightGluMLPMultihead")?;
        let mlp = find("MLP");
        let order: Vec<&str> = blocks.iter().filter_map(|b| b.get("type").and_then(Value::as_str)).collect();
        let expected = ["SelfAttention", "FastWeightGluMLPMultihead", "MLP"];
        if order.len() != 3 || !order.iter().zip(expected).all(|(t, e)| t.ends_with(e)) {
            return Err(format!(
                "block_config must be [SelfAttention, FastWeightGluMLPMultihead, MLP], found {order:?}"
            ));
        }
        let ap = attn.get("params").cloned().unwrap_or(Value::Null);
        let lp = lact.get("params").cloned().unwrap_or(Value::Null);
        let mp = mlp.and_then(|b| b.get("params")).cloned().unwrap_or(Value::Null);
        let attn_head_dim = num(ap.get("head_dim"), "SelfAttention.head_dim")?
            .or(num(t.get("d_head"), "transformer.d_head")?)
            .ok_or("missing attention head_dim")? as usize;
        let lact_head_dim = num(lp.get("head_dim"), "FastWeightGluMLPMultihead.head_dim")?.unwrap_or(d as f64) as usize;
        let lambda = num(lp.get("elastic_lambda"), "elastic_lambda")?.unwrap_or(0.0) as f32;
        let elastic = (lambda > 0.0).then_some(Elastic {
            lambda,
            fisher_alpha: num(lp.get("fisher_alpha"), "fisher_alpha")?.unwrap_or(0.5) as f32,
            anchor_beta: num(lp.get("anchor_beta"), "anchor_beta")?.unwrap_or(0.8) as f32,
        });
        let schedule = match m.get("ttt_scan").and_then(Value::as_str).unwrap_or("full") {
            "full" => Schedule::Full,
            "ar" => Schedule::Ar,
            other => return Err(format!("unknown ttt_scan \"{other}\" (expected full or ar)")),
        };
        let g = m.get("gaussians").cloned().unwrap_or(Value::Null);
        let image_size = match (num(m.get("image_size"), "image_size")?, num(m.get("image_size_x"), "image_size_x")?) {
            (Some(h), Some(w)) => Some((h as usize, w as usize)),
            (Some(h), None) => Some((h as usize, h as usize)),
            _ => None,
        };
        let cfg = Self {
            d,
            n_layer,
            patch: need(m.get("patch_size"), "model.patch_size")? as usize,
            in_channels: num(m.get("in_channels"), "in_channels")?.unwrap_or(12.0) as usize,
            attn_head_dim,
            lact_head_dim,
            lact_inter_multi: num(lp.get("inter_multi"), "FastWeightGluMLPMultihead.inter_multi")?.unwrap_or(1.0)
                as usize,
            mlp_inter_multi: num(mp.get("inter_multi"), "MLP.inter_multi")?.unwrap_or(4.0) as usize,
            muon_steps: num(lp.get("muon_update_steps"), "muon_update_steps")?.unwrap_or(5.0) as usize,
            base_lr: num(lp.get("base_lr"), "base_lr")?.unwrap_or(0.01) as f32,
            sh_degree: num(g.get("sh_degree"), "gaussians.sh_degree")?.unwrap_or(0.0) as u32,
            schedule,
            miniupdate_views: num(m.get("miniupdate_views"), "miniupdate_views")?.unwrap_or(4.0) as usize,
            elastic,
            max_dist: num(m.get("max_dist"), "max_dist")?.unwrap_or(500.0) as f32,
            max_scaling: num(m.get("max_scaling"), "max_scaling")?.unwrap_or(-1.2) as f32,
            near_plane: num(m.get("near_plane"), "near_plane")?.unwrap_or(0.1) as f32,
            prune_keep: num(g.get("prune_ratio"), "gaussians.prune_ratio")?.unwrap_or(0.0) as f32,
            prune_random: num(g.get("random_ratio"), "gaussians.random_ratio")?.unwrap_or(0.0) as f32,
            ns_precision: NsPrecision::F32,
            fast_weight_precision: FastWeightPrecision::F32,
            image_size,
        };
        cfg.check()?;
        Ok(cfg)
    }

    /// Checks that the sizes fit together.
    pub fn check(&self) -> Result<(), String> {
        let pos = |v: usize, what: &str| if v == 0 { Err(format!("{what} must be positive")) } else { Ok(()) };
        pos(self.d, "d")?;
        pos(self.n_layer, "n_layer")?;
        pos(self.patch, "patch_size")?;
        pos(self.attn_head_dim, "attention head_dim")?;
        pos(self.lact_head_dim, "LaCT head_dim")?;
        pos(self.lact_inter_multi, "LaCT inter_multi")?;
        pos(self.miniupdate_views, "miniupdate_views")?;
        if !self.d.is_multiple_of(self.attn_head_dim) {
            return Err(format!("d = {} is not a multiple of the attention head_dim {}", self.d, self.attn_head_dim));
        }
        if !self.d.is_multiple_of(self.lact_head_dim) {
            return Err(format!("d = {} is not a multiple of the LaCT head_dim {}", self.d, self.lact_head_dim));
        }
        if self.sh_degree > 3 {
            return Err(format!("sh_degree {} is not supported (0..=3)", self.sh_degree));
        }
        if self.in_channels != 12 {
            return Err(format!(
                "in_channels {} is not supported (the Plucker+RGB tokenizer has 12)",
                self.in_channels
            ));
        }
        Ok(())
    }
}

/// Replaces every string value of the form `${a.b.c}` by the value at that path of `root`.
fn resolve_references(v: &Value, root: &Value, depth: usize) -> Result<Value, String> {
    if depth > 16 {
        return Err("config references nest too deeply (a cycle?)".into());
    }
    Ok(match v {
        Value::String(s) if s.starts_with("${") && s.ends_with('}') => {
            let path = &s[2..s.len() - 1];
            let target = path
                .split('.')
                .try_fold(root, |node, key| node.get(key))
                .ok_or_else(|| format!("the reference {s} points to nothing"))?;
            resolve_references(target, root, depth + 1)?
        }
        Value::Array(a) => {
            Value::Array(a.iter().map(|x| resolve_references(x, root, depth)).collect::<Result<_, _>>()?)
        }
        Value::Object(o) => Value::Object(
            o.iter()
                .map(|(k, x)| Ok((k.clone(), resolve_references(x, root, depth)?)))
                .collect::<Result<_, String>>()?,
        ),
        other => other.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_round_trip() {
        let mut c = ModelConfig::new(96, 3, 32, 48, 2);
        c.image_size = Some((64, 96));
        c.schedule = Schedule::Ar;
        c.miniupdate_views = 2;
        c.sh_degree = 1;
        let back = ModelConfig::from_value(&c.to_json()).unwrap();
        assert_eq!(back, c);
    }
}
