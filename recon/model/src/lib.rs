//! The tttLRM model (official layout and numerics) on candle, CPU by default;
//! the code takes a `Device` everywhere so a GPU backend can be added.

pub mod attention;
pub mod collective;
pub mod config;
mod fused;
pub mod gaussian_head;
pub mod grad_ops;
pub mod io;
pub mod lact;
pub mod layers;
pub mod novel_view;
pub mod prune;
pub mod pt_check;
pub mod random_init;
pub mod rays;
pub mod sequence_parallel;
pub mod stream;
pub mod threads;
pub mod triplane;
pub mod tttlrm;
pub mod weights;

pub use config::{FastWeightPrecision, ModelConfig, NsPrecision, Schedule};
pub use gaussian_head::GaussianTensors;
pub use rays::ViewCamera;
pub use stream::{MergePolicy, StreamBudget, StreamSession};
pub use tttlrm::{SceneViews, TttLrm, ViewOutputs};
pub use weights::StateDict;

#[cfg(test)]
mod tests;
