//! 2D rotary position embedding (base 100): the first half of each head's
//! channels turns with the token's row, the second half with its column;
//! within a half of size D, channel i pairs with i + D/2 ("rotate half") at
//! the angle pos * base^(-2i/D). Patches sit at (row + 1, col + 1), the
//! camera and register tokens at (0, 0), the identity.

use candle_core::{Device, Result, Tensor, D};

/// The cos/sin tables for a fixed list of token positions.
#[derive(Clone, Debug)]
pub struct Rope {
    /// `[N, d]` each: the angle of every channel of every token.
    cos: Tensor,
    sin: Tensor,
}

impl Rope {
    /// Tables for `positions` (row, col) and head size `head_dim` (a multiple of 4).
    pub fn new(positions: &[(u32, u32)], head_dim: usize, base: f32, device: &Device) -> Result<Self> {
        let half = head_dim / 2;
        let quarter = half / 2;
        // As the reference computes them, in f32: base^(-k/half) for k = 0, 2, 4, ...
        let inv_freq: Vec<f32> = (0..quarter).map(|i| 1.0 / base.powf((2 * i) as f32 / half as f32)).collect();
        let n = positions.len();
        let (mut cos, mut sin) = (Vec::with_capacity(n * head_dim), Vec::with_capacity(n * head_dim));
        for &(row, col) in positions {
            for pos in [row, col] {
                // The frequencies twice: channel i and i + D/2 share an angle.
                for _ in 0..2 {
                    for &f in &inv_freq {
                        let a = pos as f32 * f;
                        cos.push(a.cos());
                        sin.push(a.sin());
                    }
                }
            }
        }
        Ok(Self {
            cos: Tensor::from_vec(cos, (n, head_dim), device)?,
            sin: Tensor::from_vec(sin, (n, head_dim), device)?,
        })
    }

    /// The tables repeated `times` (every frame of a sequence has the same positions).
    pub fn repeat(&self, times: usize) -> Result<Self> {
        Ok(Self { cos: self.cos.repeat((times, 1))?, sin: self.sin.repeat((times, 1))? })
    }

    /// Turns `x` `[B, H, N, d]`.
    pub fn apply(&self, x: &Tensor) -> Result<Tensor> {
        let d = x.dim(D::Minus1)?;
        let (half, quarter) = (d / 2, d / 4);
        // rotate_half within each half: (a, b) -> (-b, a).
        let mut parts = Vec::with_capacity(4);
        for h in 0..2 {
            let a = x.narrow(D::Minus1, h * half, quarter)?;
            let b = x.narrow(D::Minus1, h * half + quarter, quarter)?;
            parts.push(b.neg()?);
            parts.push(a);
        }
        let rotated = Tensor::cat(&parts, D::Minus1)?;
        x.broadcast_mul(&self.cos)? + rotated.broadcast_mul(&self.sin)?
    }
}

/// Token positions of one frame: the special tokens at (0, 0), then the patch grid row-major from (1, 1).
pub fn frame_positions(special: usize, h: usize, w: usize) -> Vec<(u32, u32)> {
    let mut p = vec![(0, 0); special];
    for r in 0..h {
        for c in 0..w {
            p.push((r as u32 + 1, c as u32 + 1));
        }
    }
    p
}
