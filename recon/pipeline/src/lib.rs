//! `ttt-pipeline`: from a posed dataset to Gaussians with the tttLRM engine.
//!
//! [`inputs`] turns prepared views into model inputs, [`streaming`] drives a
//! stream one chunk at a time with settings that may change between chunks,
//! and [`reconstruct`] is the whole path the CLI runs (dataset, preparation,
//! one forward or a stream, pruning, the original world frame).

pub mod composite;
pub mod distributed;
pub mod field;
pub mod inputs;
pub mod poses;
pub mod reconstruct;
pub mod streaming;

pub use inputs::{hwc_tensor, images_tensor, rgb_tensor, ModelInputs};
