//! `ttt-distributed`: [`ttt_model::collective::Collective`] over MPI, so one
//! reconstruction runs as `mpirun -np N ttt-studio ... --distributed`.
//!
//! MPI handles may not move between threads (the `mpi` crate's communicators
//! are neither `Send` nor `Sync`), while the engine's state is shared with
//! worker threads. So one thread of its own initialises MPI, owns the
//! communicator and makes every MPI call (MPI's "serialized" threading); the
//! group's handle sends it requests over a channel and waits for the answer.
//! A call costs one buffer copy and a thread hand-off, nothing next to a
//! LaCT update.
//!
//! Everything here is behind the `mpi` feature (which the app's own `mpi` feature turns
//! on), so a plain workspace build needs no MPI library.

#[cfg(feature = "mpi")]
mod group;
#[cfg(feature = "mpi")]
pub use group::{MpiError, MpiGroup};
