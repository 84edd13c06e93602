//! Gaussian parameters as one `[N, 11 + 3K]` float tensor, the layout the
//! differentiable rasterizer takes: mean (3) | log-scale (3) | quaternion
//! w x y z (4) | opacity logit (1) | SH `[coeff][rgb]` (3K).

use candle_core::{Device, Result, Tensor};

use ttt_scene::gaussians::GaussianSet;
use ttt_scene::sh::sh_coeff_count;

/// Columns per Gaussian for an SH degree.
pub fn packed_width(sh_degree: u32) -> usize {
    11 + 3 * sh_coeff_count(sh_degree)
}

/// Row-major packed floats of a set.
pub fn pack_floats(set: &GaussianSet) -> Vec<f32> {
    let k = set.coeffs_per_channel();
    let width = packed_width(set.sh_degree);
    let mut out = vec![0f32; set.len() * width];
    for (i, row) in out.chunks_exact_mut(width).enumerate() {
        row[0..3].copy_from_slice(&set.means[i]);
        row[3..6].copy_from_slice(&set.log_scales[i]);
        row[6..10].copy_from_slice(&set.rotations[i]);
        row[10] = set.opacity_logits[i];
        for (dst, c) in row[11..].chunks_exact_mut(3).zip(&set.sh[i * k..(i + 1) * k]) {
            dst.copy_from_slice(c);
        }
    }
    out
}

/// The set as a `[N, 11 + 3K]` tensor.
pub fn pack(set: &GaussianSet, device: &Device) -> Result<Tensor> {
    Tensor::from_vec(pack_floats(set), (set.len(), packed_width(set.sh_degree)), device)
}

/// A set from packed row-major floats (a trailing partial row is ignored).
pub fn unpack_floats(data: &[f32], sh_degree: u32) -> GaussianSet {
    let width = packed_width(sh_degree);
    let n = data.len() / width;
    // Filled field by field into reserved vectors: the training step unpacks every
    // render's Gaussians twice (forward and backward), tens of thousands of rows each.
    let rows = || data.chunks_exact(width);
    GaussianSet {
        means: rows().map(|r| [r[0], r[1], r[2]]).collect(),
        log_scales: rows().map(|r| [r[3], r[4], r[5]]).collect(),
        rotations: rows().map(|r| [r[6], r[7], r[8], r[9]]).collect(),
        opacity_logits: rows().map(|r| r[10]).collect(),
        sh: {
            let mut sh = Vec::with_capacity(n * (width - 11) / 3);
            sh.extend(rows().flat_map(|r| r[11..].chunks_exact(3).map(|c| [c[0], c[1], c[2]])));
            sh
        },
        sh_degree,
    }
}

/// A set from a `[N, 11 + 3K]` tensor.
pub fn unpack(t: &Tensor, sh_degree: u32) -> Result<GaussianSet> {
    Ok(unpack_floats(&t.flatten_all()?.to_vec1::<f32>()?, sh_degree))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_unpack_is_lossless() {
        let set = ttt_scene::demo::demo_scene(20);
        let t = pack(&set, &Device::Cpu).unwrap();
        assert_eq!(t.dims(), &[20, packed_width(set.sh_degree)]);
        assert_eq!(unpack(&t, set.sh_degree).unwrap(), set);
    }
}
