//! `ttt-formats`: Gaussian scene files, read and written.
//!
//! PLY (INRIA layout in, any layout out), glTF binary with
//! KHR_gaussian_splatting, antimatter15 `.splat`; `scene_file` picks one by
//! extension. Every write is atomic.

pub mod glb;
pub mod ply;
pub mod scene_file;
pub mod splat;
