//! Binary glTF 2.0 (.glb) with KHR_gaussian_splatting, as its Release
//! Candidate text specifies it (not yet ratified; checked against the
//! KhronosGroup/glTF text of July 2026): a POINTS primitive with `kernel`
//! "ellipse" and `colorSpace` "srgb_rec709_display", whose attributes are
//! POSITION, KHR_gaussian_splatting:ROTATION (unit quaternion, x y z w),
//! :SCALE (linear), :OPACITY (0..1) and the SH coefficients one attribute per
//! coefficient (:SH_DEGREE_l_COEF_n, the DC term too), plus COLOR_0 as the
//! point-cloud fallback: the diffuse colour clamped to [0, 1] and decoded from
//! sRGB to linear (glTF's COLOR_0 is linear), with opacity as alpha.
//!
//! Frames: glTF is +Y up; our scenes keep the PLY/COLMAP convention (+Y
//! down). Export turns the data by half a turn about Z, the turn PlayCanvas's
//! tools (SuperSplat, splat-transform) apply to PLY-convention data, so the
//! file opens upright there; import applies every node's transform down to
//! the primitive and then turns back. Means, rotations and SH are all turned.
//!
//! Reading takes every Gaussian primitive of the default scene (or of all
//! root nodes), accepts the accessor component types the extension allows
//! (normalized i8/i16 rotations, renormalised; u8/u16 scales normalized or
//! not; normalized u8/u16 opacity; COLOR_0 VEC3 or VEC4) and rejects others,
//! other kernels and colour spaces, non-POINTS modes and required extensions
//! it does not know, each with a message naming what was found.
//!
//! gltf-json 1.4.1 has no semantic for `prefix:NAME` attributes, so the
//! document is built with its types and those attributes are added to the
//! serialised JSON; the container is written and read with `gltf::binary::Glb`.

mod read;
mod write;

pub use read::parse_glb;
pub(crate) use write::{container, single_mesh_document};
pub use write::{encode_glb, write_glb};

use glam::DQuat;
use ttt_scene::similarity::Similarity;

/// The extension's name.
pub const EXTENSION: &str = "KHR_gaussian_splatting";
const SH_C0: f32 = 0.282_094_8;

/// A .glb problem (the caller adds the path).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct GlbProblem(pub String);

fn problem(m: impl Into<String>) -> GlbProblem {
    GlbProblem(m.into())
}

/// The attribute name of SH coefficient `k` (0-based over all bands).
pub fn sh_attribute(k: usize) -> String {
    let l = (k as f64).sqrt() as usize;
    format!("{EXTENSION}:SH_DEGREE_{l}_COEF_{}", k - l * l)
}

/// Half a turn about Z: our +Y-down scene frame to glTF's +Y up.
pub fn to_gltf_frame() -> Similarity {
    Similarity::rotation(DQuat::from_rotation_z(std::f64::consts::PI))
}

/// Back from glTF's frame: the inverse turn, so a round trip gives every quaternion back with its sign.
pub fn from_gltf_frame() -> Similarity {
    Similarity::rotation(DQuat::from_rotation_z(-std::f64::consts::PI))
}

/// sRGB transfer function, encoded value to linear (IEC 61966-2-1).
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear to sRGB-encoded.
pub fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

#[cfg(test)]
mod tests;
