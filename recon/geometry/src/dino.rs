//! The DINOv2 patch embedder with registers (ViT-L/14 "reg" in the official
//! model): a 14x14 stride-14 convolution, the cls token, the learned position
//! embedding resized to the image's patch grid, the register tokens after
//! cls, pre-norm blocks (LayerNorm eps 1e-6, no QK-norm, no RoPE) and a final
//! LayerNorm; only the patch tokens go on.

use candle_core::{Result, Tensor};
use ttt_model::StateDict;

use crate::config::VggtConfig;
use crate::layers::{Block, LayerNorm};

/// ImageNet statistics the aggregator normalises its [0, 1] input with.
const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The patch embedder.
#[derive(Clone, Debug)]
pub struct DinoEmbed {
    proj_w: Tensor,
    proj_b: Tensor,
    cls: Tensor,
    pos_embed: Tensor,
    registers: Tensor,
    blocks: Vec<Block>,
    norm: LayerNorm,
    patch: usize,
    grid: usize,
    dim: usize,
}

impl DinoEmbed {
    pub fn load(sd: &StateDict, c: &VggtConfig) -> crate::Result<Self> {
        let (e, p) = (c.embed_dim, c.patch_size);
        let grid = c.img_size / p;
        let pre = "aggregator.patch_embed";
        let blocks = (0..c.dino.depth)
            .map(|i| Block::load(sd, &format!("{pre}.blocks.{i}"), e, c.dino.num_heads, c.dino.mlp_ratio, false, 1e-6))
            .collect::<crate::Result<_>>()?;
        Ok(Self {
            proj_w: sd.get(&format!("{pre}.patch_embed.proj.weight"), &[e, 3, p, p])?,
            proj_b: sd.get(&format!("{pre}.patch_embed.proj.bias"), &[e])?,
            cls: sd.get(&format!("{pre}.cls_token"), &[1, 1, e])?,
            pos_embed: sd.get(&format!("{pre}.pos_embed"), &[1, 1 + grid * grid, e])?,
            registers: sd.get(&format!("{pre}.register_tokens"), &[1, c.dino.num_register_tokens, e])?,
            blocks,
            norm: LayerNorm::load(sd, &format!("{pre}.norm"), e, 1e-6)?,
            patch: p,
            grid,
            dim: e,
        })
    }

    /// The position embedding for an `h x w` patch grid `[1, 1 + h w, E]` (cls entry first).
    pub fn position_embedding(&self, h: usize, w: usize) -> Result<Tensor> {
        if h * w == self.grid * self.grid && h == w {
            return Ok(self.pos_embed.clone());
        }
        let cls = self.pos_embed.narrow(1, 0, 1)?;
        let grid = self.pos_embed.narrow(1, 1, self.grid * self.grid)?.flatten_all()?.to_vec1::<f32>()?;
        let resized = resize_antialiased_bicubic(&grid, self.grid, self.grid, self.dim, h, w);
        let resized = Tensor::from_vec(resized, (1, h * w, self.dim), self.pos_embed.device())?;
        Tensor::cat(&[&cls, &resized], 1)
    }

    /// The DINOv2 sequence before its first block, `[S, 1 + R + h w, E]`: [cls, registers, patches].
    pub fn tokens_in(&self, images: &Tensor) -> Result<Tensor> {
        let (s, _, hh, ww) = images.dims4()?;
        let (h, w) = (hh / self.patch, ww / self.patch);
        let x = normalize(images)?.conv2d(&self.proj_w, 0, self.patch, 1, 1)?;
        let x = x.broadcast_add(&self.proj_b.reshape((1, self.dim, 1, 1))?)?;
        let x = x.flatten_from(2)?.transpose(1, 2)?; // [S, h w, E]
        let cls = self.cls.broadcast_as((s, 1, self.dim))?;
        let x = Tensor::cat(&[&cls, &x], 1)?.broadcast_add(&self.position_embedding(h, w)?)?;
        let regs = self.registers.broadcast_as((s, self.registers.dim(1)?, self.dim))?;
        Tensor::cat(&[&x.narrow(1, 0, 1)?, &regs, &x.narrow(1, 1, h * w)?], 1)
    }

    /// Patch tokens after the blocks and the final norm, `[S, h w, E]`.
    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        let mut x = self.tokens_in(images)?;
        for b in &self.blocks {
            x = b.forward(&x, None, None)?;
        }
        let x = self.norm.forward(&x)?;
        let skip = 1 + self.registers.dim(1)?;
        let n = x.dim(1)? - skip;
        x.narrow(1, skip, n)
    }
}

/// `(x - mean) / std` per channel of `[S, 3, H, W]`.
fn normalize(images: &Tensor) -> Result<Tensor> {
    let dev = images.device();
    let mean = Tensor::new(&MEAN, dev)?.reshape((1, 3, 1, 1))?;
    let std = Tensor::new(&STD, dev)?.reshape((1, 3, 1, 1))?;
    images.broadcast_sub(&mean)?.broadcast_div(&std)
}

/// Resizes a row-major `[in_h, in_w, C]` grid to `[out_h, out_w, C]` as torch's
/// `bicubic` with `antialias=True` does: a separable filter with a = -0.5
/// whose support widens with the downscale, taps centred at `(i + 0.5) in/out`,
/// clipped to the input and renormalised (for upsampling too). Not ordinary
/// bicubic (a = -0.75, clamped indices): the two differ by O(1).
pub fn resize_antialiased_bicubic(
    x: &[f32],
    in_h: usize,
    in_w: usize,
    c: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<f32> {
    // Width first, then height (a linear map either way; float order differs below 1e-7).
    let wx = aa_weights(in_w, out_w);
    let mut tmp = vec![0.0f64; in_h * out_w * c];
    for y in 0..in_h {
        for (ox, (start, taps)) in wx.iter().enumerate() {
            for (t, &wt) in taps.iter().enumerate() {
                let src = (y * in_w + start + t) * c;
                let dst = (y * out_w + ox) * c;
                for ch in 0..c {
                    tmp[dst + ch] += wt * x[src + ch] as f64;
                }
            }
        }
    }
    let wy = aa_weights(in_h, out_h);
    let mut out = vec![0.0f64; out_h * out_w * c];
    for (oy, (start, taps)) in wy.iter().enumerate() {
        for (t, &wt) in taps.iter().enumerate() {
            for ox in 0..out_w {
                let src = ((start + t) * out_w + ox) * c;
                let dst = (oy * out_w + ox) * c;
                for ch in 0..c {
                    out[dst + ch] += wt * tmp[src + ch];
                }
            }
        }
    }
    out.into_iter().map(|v| v as f32).collect()
}

/// Per output index: the first input tap and the normalised weights.
fn aa_weights(input: usize, output: usize) -> Vec<(usize, Vec<f64>)> {
    let scale = input as f64 / output as f64;
    let support = if scale >= 1.0 { 2.0 * scale } else { 2.0 };
    let inv = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    (0..output)
        .map(|i| {
            let center = scale * (i as f64 + 0.5);
            // Truncation toward zero, as the reference's int() cast.
            let lo = ((center - support + 0.5) as i64).max(0) as usize;
            let hi = ((center + support + 0.5) as i64).min(input as i64) as usize;
            let mut w: Vec<f64> = (lo..hi).map(|j| cubic_aa((j as f64 - center + 0.5) * inv)).collect();
            let total: f64 = w.iter().sum();
            if total != 0.0 {
                w.iter_mut().for_each(|v| *v /= total);
            }
            (lo, w)
        })
        .collect()
}

/// The bicubic kernel with a = -0.5 (the antialiasing filter's).
fn cubic_aa(x: f64) -> f64 {
    let a = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * a
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resizing_to_the_same_size_is_the_identity_and_weights_sum_to_one() {
        let x: Vec<f32> = (0..4 * 5 * 2).map(|i| i as f32 * 0.1).collect();
        let y = resize_antialiased_bicubic(&x, 4, 5, 2, 4, 5);
        assert!(x.iter().zip(&y).all(|(a, b)| (a - b).abs() < 1e-6));
        for (i, o) in [(8, 7), (8, 11), (37, 28)] {
            for (_, w) in aa_weights(i, o) {
                assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            }
        }
        // A constant stays constant either way.
        let c = vec![2.5f32; 8 * 8];
        assert!(resize_antialiased_bicubic(&c, 8, 8, 1, 7, 11).iter().all(|v| (v - 2.5).abs() < 1e-6));
    }
}
