//! The client side of a streaming worker, without any UI: which worker is
//! current, which run, and which replies still count. The GUI's workbench
//! holds one; tests drive one over the same channels.
//!
//! Run ids grow by one with every open and every restart, so a worker's
//! messages carry ids at or above the id it was opened with. Messages about
//! opening (progress, opened, failed to open) count when they come from the
//! current worker, whatever restarts happened meanwhile; every other message
//! counts only for the current run.

use std::path::PathBuf;
use std::sync::mpsc::Sender;

use ttt_pipeline::streaming::StreamSettings;

use crate::geometry::GeometryChoice;
use crate::models::ModelChoice;
use crate::stream::{spawn_stream, StreamCommand, StreamMsg, StreamWorker};

/// The current worker and run of one streaming view.
#[derive(Debug)]
pub struct StreamClient<M> {
    tx: Sender<M>,
    worker: Option<StreamWorker>,
    /// The run id the current worker was opened with.
    opened_as: u64,
    run: u64,
}

impl<M: From<StreamMsg> + Send + 'static> StreamClient<M> {
    /// No worker yet; workers will answer into `tx`.
    pub fn new(tx: Sender<M>) -> Self {
        Self { tx, worker: None, opened_as: 0, run: 0 }
    }

    /// Opens `input` on a new worker; the previous one is dropped (its preparation cancelled).
    pub fn open(
        &mut self,
        input: PathBuf,
        model: ModelChoice,
        geometry: Option<GeometryChoice>,
        settings: StreamSettings,
    ) -> u64 {
        self.close();
        self.run += 1;
        self.opened_as = self.run;
        self.worker = Some(spawn_stream(input, model, geometry, settings, self.run, self.tx.clone()));
        self.run
    }

    /// Drops the worker (its preparation is cancelled; later replies no longer count).
    pub fn close(&mut self) {
        self.worker = None;
        // A new id, so nothing the old worker still sends matches.
        self.run += 1;
        self.opened_as = self.run;
    }

    /// Starts a new run on the current worker, which answers `Restarted`.
    pub fn restart(&mut self, settings: StreamSettings) -> u64 {
        self.run += 1;
        self.send(StreamCommand::Restart { run: self.run, settings });
        self.run
    }

    /// Starts a new run on the raw frames or on their composites; the worker answers `InputsChanged`.
    pub fn set_inputs(&mut self, settings: StreamSettings, composite: bool) -> u64 {
        self.run += 1;
        self.send(StreamCommand::SetInputs { run: self.run, settings, composite });
        self.run
    }

    /// Sends a command to the current worker; false when there is none (or it has ended).
    pub fn send(&mut self, cmd: StreamCommand) -> bool {
        let sent = self.worker.as_ref().is_some_and(|w| w.send(cmd));
        if !sent {
            self.worker = None;
        }
        sent
    }

    /// True while a worker is running.
    pub fn has_worker(&self) -> bool {
        self.worker.is_some()
    }

    /// True when `msg` is a reply that still counts: about opening, from the
    /// current worker; anything else, from the current run.
    pub fn is_current(&self, msg: &StreamMsg) -> bool {
        if self.worker.is_none() {
            return false;
        }
        if msg.is_about_opening() {
            msg.run() >= self.opened_as
        } else {
            msg.run() == self.run
        }
    }

    /// Folds in `msg`; returns it when it still counts. A failed open ends the worker.
    pub fn accept(&mut self, msg: StreamMsg) -> Option<StreamMsg> {
        if !self.is_current(&msg) {
            return None;
        }
        if matches!(msg, StreamMsg::OpenFailed { .. }) {
            self.worker = None;
        }
        Some(msg)
    }
}
