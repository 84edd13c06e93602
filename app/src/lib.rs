//! `ttt-studio`: the desktop workbench (eframe) and its command line.

pub mod app;
pub mod cli;
pub mod commands;
pub mod field_view;
mod novel_view;
pub mod workbench;
mod workbench_panels;
pub mod worker;

pub use app::{StudioApp, StudioOptions};
