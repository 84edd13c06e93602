//! `ttt-studio`: the desktop workbench (eframe) and its command line.

pub mod app;
pub mod bundled;
pub mod cli;
pub mod commands;
pub mod pipeline_commands;
pub mod held_out;
pub mod model_eval;
pub mod models;
pub mod refine_commands;
pub mod stream_worker;
pub mod train_command;
pub mod train_data;
pub mod workbench;
mod workbench_panels;
pub mod worker;

pub use app::{StudioApp, StudioOptions};
