//! `ttt-formats`: Gaussian scene files, read and written.
//!
//! PLY (any common layout in, INRIA out; PlayCanvas's compressed PLY both
//! ways), glTF binary with KHR_gaussian_splatting, antimatter15 `.splat`,
//! Niantic's SPZ; `scene_file` picks one by extension. Every write is atomic.

#[cfg(test)]
mod arbitrary;
pub mod field_file;
pub mod glb;
pub mod mesh_file;
pub mod ply;
pub mod scene_file;
pub mod splat;
pub mod spz;
