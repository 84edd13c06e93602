//! CPU kernels for the engine's inference path.
//!
//! - [`matmul`]: strided f32 GEMM through the `gemm` crate with its AVX-512 kernels on,
//!   behind a bounds-checked matrix view, so transposes and column blocks cost no copy.
//! - [`rows`]: LayerNorm, RMSNorm, L2 normalisation and softmax over rows, fused into one
//!   pass each and compiled per SIMD level ([`simd`] picks at run time).
//! - [`act`]: element-wise activations (SiLU, exact-erf GELU, softplus, sigmoid) with a
//!   vectorisable exp/erf, and the two fused element-wise chains of the LaCT layer.
//! - [`flops`]: a count of the GEMMs' floating-point operations, for benchmarks.
//! - [`amx`]: bf16 GEMM on the AMX tile units, with a runtime check and a portable fallback.
//! - [`malloc`]: glibc allocator settings that keep freed tensor buffers in the process.
//!
//! The engine crates see only safe functions on slices; the unsafe code is here.

#[macro_use]
pub mod simd;
pub mod act;
pub mod amx;
pub mod flops;
pub mod malloc;
pub mod matmul;
pub mod rows;

pub use matmul::{copy_to, gemm, Mat, MatMut, Threads};
