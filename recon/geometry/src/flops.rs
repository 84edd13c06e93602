//! The GEMM work of one streaming step, counted from the shapes (2 flops per
//! multiply-add): the DINOv2 embedder, the aggregator's frame and global
//! blocks (global attention against what the cache holds) and the camera
//! head's passes. The DPT heads' convolutions are left out: they cost the
//! same for every frame whatever the cache holds.

use crate::config::VggtConfig;
use crate::kv_cache::KvCache;

/// Flops of a pre-norm block over `n` query tokens attending to `m` keys, width `c`, MLP `hidden`.
fn block(n: f64, m: f64, c: f64, hidden: f64) -> f64 {
    let linear = 2.0 * n * c * (3.0 * c) + 2.0 * n * c * c + 2.0 * 2.0 * n * c * hidden;
    let attention = 2.0 * 2.0 * n * m * c; // q k^T and the weighted values, all heads together
    linear + attention
}

/// Flops of one frame on an `h x w` grid, with `cache` as it was before the frame.
pub fn step_flops(c: &VggtConfig, grid: (usize, usize), cache: &KvCache) -> f64 {
    let (h, w) = grid;
    let e = c.embed_dim as f64;
    let patches = (h * w) as f64;
    let dino_tokens = patches + 1.0 + c.dino.num_register_tokens as f64;
    let p = patches + c.patch_start() as f64;
    let embed = 2.0 * patches * e * (3 * c.patch_size * c.patch_size) as f64;
    let dino = c.dino.depth as f64 * block(dino_tokens, dino_tokens, e, e * c.dino.mlp_ratio);
    let frame = c.depth as f64 * block(p, p, e, e * c.mlp_ratio);
    let global: f64 = (0..c.depth)
        .map(|l| {
            let cached: usize = cache.global.get(l).map_or(0, |lc| lc.slots.iter().map(|s| s.k.dims()[2]).sum());
            block(p, cached as f64 + p, e, e * c.mlp_ratio)
        })
        .sum();
    let d = 2.0 * e;
    let camera: f64 = (0..c.camera.iterations)
        .map(|it| {
            (0..c.camera.trunk_depth)
                .map(|b| {
                    let cached = cache.camera.get(b).map_or(0, |lc| lc.slots.len()) + it + 1;
                    block(1.0, cached as f64, d, d * c.camera.mlp_ratio)
                })
                .sum::<f64>()
                + 2.0 * d * 3.0 * d
                + 2.0 * d * e
        })
        .sum();
    embed + dino + frame + global + camera
}
