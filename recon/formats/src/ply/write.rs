//! Writing the INRIA 3DGS PLY layout.

use std::io::Write;
use std::path::Path;

use super::{PlyError, PlyProblem};
use ttt_scene::atomic_write::write_atomic;
use ttt_scene::gaussians::GaussianSet;

/// Encodes `set` as an INRIA-layout binary little-endian PLY.
/// Normals are written as zeros; `f_rest` is channel-major.
pub fn encode_ply(set: &GaussianSet, w: &mut impl Write) -> std::io::Result<()> {
    let k = set.coeffs_per_channel();
    let mut header = String::from("ply\nformat binary_little_endian 1.0\ncomment written by ttt-studio\n");
    header += &format!("element vertex {}\n", set.len());
    for name in ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] {
        header += &format!("property float {name}\n");
    }
    for i in 0..3 * (k - 1) {
        header += &format!("property float f_rest_{i}\n");
    }
    for name in ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"] {
        header += &format!("property float {name}\n");
    }
    header += "end_header\n";
    w.write_all(header.as_bytes())?;
    let mut rec: Vec<f32> = Vec::with_capacity(17 + 3 * k);
    for i in 0..set.len() {
        rec.clear();
        rec.extend_from_slice(&set.means[i]);
        rec.extend_from_slice(&[0.0; 3]);
        let sh = set.sh_of(i);
        rec.extend_from_slice(&sh[0]);
        for c in 0..3 {
            rec.extend(sh[1..].iter().map(|coeff| coeff[c]));
        }
        rec.push(set.opacity_logits[i]);
        rec.extend_from_slice(&set.log_scales[i]);
        rec.extend_from_slice(&set.rotations[i]);
        for v in &rec {
            w.write_all(&v.to_le_bytes())?;
        }
    }
    Ok(())
}

/// Writes `set` to `path` atomically (temporary file, then rename).
pub fn write_ply(path: &Path, set: &GaussianSet) -> Result<(), PlyError> {
    let _span = tracing::info_span!("write_ply", path = %path.display(), gaussians = set.len()).entered();
    set.validate().map_err(|e| PlyError::new(path, PlyProblem::Invalid(e.to_string())))?;
    write_atomic(path, |w| encode_ply(set, w)).map_err(|e| PlyError::new(path, e))
}

/// Writes `set` to `path` as a compressed PLY, atomically.
pub fn write_compressed_ply(path: &Path, set: &GaussianSet) -> Result<(), PlyError> {
    let _span = tracing::info_span!("write_compressed_ply", path = %path.display(), gaussians = set.len()).entered();
    set.validate().map_err(|e| PlyError::new(path, PlyProblem::Invalid(e.to_string())))?;
    let bytes = super::compressed::encode(set);
    write_atomic(path, |w| w.write_all(&bytes)).map_err(|e| PlyError::new(path, e))
}
