//! `ttt-geometry`: StreamVGGT (a causal, streaming VGGT) on candle, CPU, f32.
//!
//! Per frame it predicts a camera (pose encoding), and its DPT heads a depth
//! and a point map; the streaming mode keeps each global layer's keys and
//! values per frame (`KvCache`), which IncVGGT bounds. The conventions follow
//! the official code exactly (the parity fixtures' README is the reference):
//! ImageNet normalisation, DINOv2 patch embedding with registers and an
//! antialiased bicubic resize of its position embedding, alternating frame and
//! global attention with QK-norm and 2D RoPE, block-causal global attention,
//! the iterative camera head with its own cache. Batch size 1: one sequence.

pub mod aggregator;
pub mod camera_head;
pub mod config;
pub mod dino;
pub mod dpt;
pub mod flops;
pub mod kv_cache;
pub mod layers;
pub mod pose;
pub mod rope;
pub mod vggt;

pub use config::VggtConfig;
pub use kv_cache::{CacheBudget, CachePolicy, KvCache};
pub use vggt::{StreamVggt, VggtOutput, VggtStream};

/// Why the geometry model could not be built or run.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    #[error(transparent)]
    Tensor(#[from] candle_core::Error),
    #[error(transparent)]
    Weights(#[from] ttt_model::weights::WeightsError),
    #[error("{path}: {message}")]
    Config { path: String, message: String },
    #[error("images are {height}x{width}: both must be multiples of the patch size {patch}")]
    ImageSize { height: usize, width: usize, patch: usize },
}

/// Results of loading and running the model.
pub type Result<T> = std::result::Result<T, GeometryError>;
