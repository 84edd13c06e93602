//! `ttt-process`: reconstruction as a process, free of any UI.
//!
//! [`stream`] is the streaming worker (a thread per opened image set, driven by
//! `StreamCommand`s, answering `StreamMsg`s tagged with their run) and
//! [`client`] the state that decides which replies still count. [`models`]
//! chooses the model (the bundled default or a checkpoint); [`bundled`] holds
//! the assets compiled into the program. The GUI and the tests drive the same
//! channels, as Brush keeps its process crate free of UI.

pub mod bundled;
pub mod client;
pub mod composite;
pub mod geometry;
pub mod models;
pub mod refine;
pub mod stream;

pub use client::StreamClient;
pub use composite::{CompositeCard, CompositeSummary};
pub use geometry::{GeometryChoice, GeometryMemory, GeometrySummary};
pub use refine::{RefineRequest, RefineSnapshot, RefineStart};
pub use stream::{spawn_stream, Refined, StreamCommand, StreamMsg, StreamOutcome, StreamScene, StreamWorker};

/// Runs `work` on a new named thread.
pub fn spawn_worker(name: &str, work: impl FnOnce() + Send + 'static) {
    std::thread::Builder::new().name(name.into()).spawn(work).expect("spawning a thread");
}
