//! Random weights with the official initialisation (Linear N(0, 0.02), biases
//! 0, norm weights 1, fast weights N(0, 1) * sqrt(2 / fan_in)), deterministic
//! from a seed: for tests, benchmarks and as the start of training.

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Result, Tensor};

use super::config::ModelConfig;
use super::weights::StateDict;
use ttt_scene::demo::SplitMix64;

/// `n` draws of N(0, std^2) from `rng` (Box-Muller).
pub(crate) fn normal(rng: &mut SplitMix64, n: usize, std: f32) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let u1 = rng.uniform().max(1e-7);
            let u2 = rng.uniform();
            std * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
        })
        .collect()
}

/// A state dict with the official key names and the official initialisation.
pub fn random_state_dict(cfg: &ModelConfig, seed: u64, device: &Device) -> Result<StateDict> {
    let mut rng = SplitMix64::new(seed);
    let mut t = HashMap::new();
    // std None: ones (norm weights); Some(s): N(0, s^2) (Some(0) gives zeros, for biases).
    let mut add = |name: String, shape: &[usize], std: Option<f32>, rng: &mut SplitMix64| -> Result<()> {
        let n: usize = shape.iter().product();
        let data = match std {
            Some(s) => normal(rng, n, s),
            None => vec![1.0; n],
        };
        t.insert(name, Tensor::from_vec(data, shape, device)?);
        Ok(())
    };
    let (d, p) = (cfg.d, cfg.patch);
    let (nh, hd, dh) = (cfg.lact_heads(), cfg.lact_head_dim, cfg.lact_hidden());
    add("tokenizer.1.weight".into(), &[d, 12 * p * p], Some(0.02), &mut rng)?;
    add("input_layernorm.weight".into(), &[d], None, &mut rng)?;
    add("decoder.0.weight".into(), &[d], None, &mut rng)?;
    add("decoder.1.weight".into(), &[cfg.gaussian_channels() * p * p, d], Some(0.02), &mut rng)?;
    for i in 0..cfg.n_layer {
        let k = |s: &str| format!("blocks.{i}.module_list.{s}");
        for j in 0..3 {
            add(k(&format!("{j}.ln.weight")), &[d], None, &mut rng)?;
        }
        add(k("0.f.to_qkv.weight"), &[3 * d, d], Some(0.02), &mut rng)?;
        add(k("0.f.c_proj.weight"), &[d, d], Some(0.02), &mut rng)?;
        add(k("0.f.q_norm.weight"), &[cfg.attn_head_dim], None, &mut rng)?;
        add(k("0.f.k_norm.weight"), &[cfg.attn_head_dim], None, &mut rng)?;
        add(k("1.f.w0"), &[nh, hd, dh], Some((2.0 / hd as f32).sqrt()), &mut rng)?;
        add(k("1.f.w1"), &[nh, dh, hd], Some((2.0 / dh as f32).sqrt()), &mut rng)?;
        add(k("1.f.w2"), &[nh, hd, dh], Some((2.0 / hd as f32).sqrt()), &mut rng)?;
        add(k("1.f.to_qkv.weight"), &[3 * d, d], Some(0.02), &mut rng)?;
        add(k("1.f.c_proj.weight"), &[d, d], Some(0.02), &mut rng)?;
        add(k("1.f.lr_fc.weight"), &[3 * nh, d], Some(0.02), &mut rng)?;
        add(k("1.f.lr_fc.bias"), &[3 * nh], Some(0.0), &mut rng)?;
        add(k("1.f.o_norm.weight"), &[d], None, &mut rng)?;
        add(k("2.f.c_fc.weight"), &[cfg.mlp_inter_multi * d, d], Some(0.02), &mut rng)?;
        add(k("2.f.c_proj.weight"), &[d, cfg.mlp_inter_multi * d], Some(0.02), &mut rng)?;
    }
    // The novel-view head from a stream of its own, so that the official tensors
    // above are the same with or without it.
    let mut head_rng = SplitMix64::new(seed ^ 0x4e56_5348_4541_4400);
    add(super::novel_view::NORM_KEY.into(), &[d], None, &mut head_rng)?;
    add(super::novel_view::PROJ_KEY.into(), &[3 * p * p, d], Some(0.02), &mut head_rng)?;
    Ok(StateDict::from_tensors(PathBuf::from(format!("<random seed {seed}>")), t))
}
