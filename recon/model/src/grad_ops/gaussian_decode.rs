//! The Gaussian head's post-processing as one differentiable op, straight into the
//! rasterizer's packed layout (training).
//!
//! Written with tensor ops, the post-processing narrows the decoder output `[G, C]` five
//! ways; candle's backward of each narrow pads its gradient back to `[G, C]` with zeros and
//! adds it in, and every field passes through a few more ops on its way into the packed
//! tensor. With one Gaussian per input pixel that is tens of full passes over a `[G, C]`
//! buffer a step. This op maps a row of raw channels
//! `xyz_raw (3) | SH (3K) | scale_raw (3) | rotation (4) | opacity_raw (1)` to the packed row
//! `xyz (3) | log-scale (3) | rotation (4) | opacity logit (1) | SH (3K)`, where
//!
//! - `xyz = o + d * max_dist * sigmoid(mean(xyz_raw))` on the pixel's ray (o, d),
//! - `log-scale = min(scale_raw + SCALING_OFFSET, max_scaling)`, `opacity = opacity_raw + OPACITY_OFFSET`,
//!
//! and its backward is the same map's Jacobian, row by row. The ray tensors are constants.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{contiguous_f32, gradient_like, host_f32};

/// The op's name, in its errors too.
const OP: &str = "gaussian-decode";

/// Rows per rayon task.
const ROWS_PER_TASK: usize = 1024;

/// The post-processing of `[G, 11 + 3K]` raw channels into packed Gaussians.
#[derive(Clone, Copy, Debug)]
pub struct PackedDecode {
    /// SH coefficients per colour channel.
    pub coeffs: usize,
    /// The farthest a Gaussian sits along its ray.
    pub max_dist: f32,
    /// The largest log-scale.
    pub max_scaling: f32,
    /// Added to the raw log-scales.
    pub scaling_offset: f32,
    /// Added to the raw opacity logits.
    pub opacity_offset: f32,
}

impl PackedDecode {
    /// Packed Gaussians from raw channels `[G, 11 + 3K]` and the rays' origins and directions `[G, 3]`.
    pub fn apply(self, raw: &Tensor, origins: &Tensor, dirs: &Tensor) -> Result<Tensor> {
        raw.contiguous()?.apply_op3(&origins.contiguous()?, &dirs.contiguous()?, self)
    }

    fn width(&self) -> usize {
        11 + 3 * self.coeffs
    }

    /// The sigmoid of a row's mean xyz channel.
    fn depth_sigmoid(raw: &[f32]) -> f32 {
        ttt_kernels::act::sigmoid((raw[0] + raw[1] + raw[2]) / 3.0)
    }

    /// One packed row from one raw row and its ray.
    fn forward_row(&self, raw: &[f32], o: &[f32], d: &[f32], out: &mut [f32]) {
        let s3 = 3 * self.coeffs;
        let dist = self.max_dist * Self::depth_sigmoid(raw);
        for j in 0..3 {
            out[j] = o[j] + d[j] * dist;
            out[3 + j] = (raw[3 + s3 + j] + self.scaling_offset).min(self.max_scaling);
        }
        out[6..10].copy_from_slice(&raw[6 + s3..10 + s3]);
        out[10] = raw[10 + s3] + self.opacity_offset;
        out[11..].copy_from_slice(&raw[3..3 + s3]);
    }

    /// dL/draw for one row, from dL/dpacked `g`.
    fn backward_row(&self, raw: &[f32], d: &[f32], g: &[f32], out: &mut [f32]) {
        let s3 = 3 * self.coeffs;
        let s = Self::depth_sigmoid(raw);
        let along: f32 = (0..3).map(|j| g[j] * d[j]).sum();
        // d xyz / d xyz_raw_j = d * max_dist * s (1 - s) / 3, the same for each of the three.
        let dm = along * self.max_dist * s * (1.0 - s) / 3.0;
        out[..3].fill(dm);
        out[3..3 + s3].copy_from_slice(&g[11..]);
        for j in 0..3 {
            // min passes the gradient where the shifted value is the smaller (both at a tie, as candle's).
            let kept = raw[3 + s3 + j] + self.scaling_offset <= self.max_scaling;
            out[3 + s3 + j] = if kept { g[3 + j] } else { 0.0 };
        }
        out[6 + s3..10 + s3].copy_from_slice(&g[6..10]);
        out[10 + s3] = g[10];
    }
}

impl CustomOp3 for PackedDecode {
    fn name(&self) -> &'static str {
        OP
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let c = self.width();
        let g = match l1.dims() {
            &[g, w] if w == c => g,
            d => candle_core::bail!("gaussian decode: raw channels must be [G, {c}], got {d:?}"),
        };
        if l2.dims() != [g, 3] || l3.dims() != [g, 3] {
            candle_core::bail!("gaussian decode: rays must be [{g}, 3], got {:?} and {:?}", l2.dims(), l3.dims());
        }
        let (raw, o, d) = (
            contiguous_f32(s1, l1, OP, "raw")?,
            contiguous_f32(s2, l2, OP, "origins")?,
            contiguous_f32(s3, l3, OP, "dirs")?,
        );
        let mut out = vec![0f32; g * c];
        let step = ROWS_PER_TASK;
        out.par_chunks_mut(c * step).enumerate().for_each(|(t, chunk)| {
            for (i, row) in chunk.chunks_exact_mut(c).enumerate() {
                let r = t * step + i;
                self.forward_row(&raw[r * c..(r + 1) * c], &o[3 * r..3 * r + 3], &d[3 * r..3 * r + 3], row);
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((g, c))))
    }

    fn bwd(
        &self,
        raw: &Tensor,
        _origins: &Tensor,
        dirs: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let c = self.width();
        let (x, d, g) = (host_f32(raw, OP)?, host_f32(dirs, OP)?, host_f32(grad_res, OP)?);
        let (x, d, g) = (x.slice(), d.slice(), g.slice());
        let mut dx = vec![0f32; x.len()];
        let step = ROWS_PER_TASK;
        dx.par_chunks_mut(c * step).enumerate().for_each(|(t, chunk)| {
            for (i, row) in chunk.chunks_exact_mut(c).enumerate() {
                let r = t * step + i;
                self.backward_row(&x[r * c..(r + 1) * c], &d[3 * r..3 * r + 3], &g[r * c..(r + 1) * c], row);
            }
        });
        // The rays are constants of the cameras: no gradient to them.
        Ok((gradient_like(dx, raw)?, None, None))
    }
}
