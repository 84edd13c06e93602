//! The MPI group: one thread owns the communicator, the handle sends it requests.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{channel, Sender};
use std::sync::Mutex;
use std::thread::JoinHandle;

use candle_core::Result;
use mpi::collective::SystemOperation;
use mpi::datatype::PartitionMut;
use mpi::environment::Threading;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use ttt_model::collective::Collective;

/// What the MPI thread is asked to do.
enum Request {
    AllReduce(Vec<f32>, Sender<Vec<f32>>),
    Gather(Vec<f32>, Sender<Option<Vec<Vec<f32>>>>),
    MinMax(u64, Sender<(u64, u64)>),
    AllOk(bool, Sender<bool>),
    AllGather(f64, Sender<Vec<f64>>),
    Abort(i32),
}

/// Why MPI could not start or a call failed.
#[derive(Debug, thiserror::Error)]
pub enum MpiError {
    #[error("MPI could not be initialised (already initialised in this process?)")]
    Init,
    #[error("the MPI thread has stopped")]
    Stopped,
}

impl From<MpiError> for candle_core::Error {
    fn from(e: MpiError) -> Self {
        candle_core::Error::Msg(e.to_string())
    }
}

/// The world communicator of an MPI run, with counters for the benchmark.
pub struct MpiGroup {
    requests: Mutex<Option<Sender<Request>>>,
    thread: Option<JoinHandle<()>>,
    rank: usize,
    size: usize,
    verify: bool,
    reduced_bytes: AtomicU64,
    reductions: AtomicU64,
    verified: AtomicUsize,
}

impl std::fmt::Debug for MpiGroup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MpiGroup").field("rank", &self.rank).field("size", &self.size).finish()
    }
}

impl MpiGroup {
    /// Initialises MPI (once per process) on its own thread. `verify`: check that the fast
    /// weights are bit-identical on every rank after every update.
    pub fn init(verify: bool) -> std::result::Result<Self, MpiError> {
        let (tx, rx) = channel::<Request>();
        let (ready_tx, ready_rx) = channel::<Option<(usize, usize)>>();
        let thread = std::thread::Builder::new()
            .name("mpi".into())
            .spawn(move || {
                let Some((universe, _)) = mpi::initialize_with_threading(Threading::Serialized) else {
                    let _ = ready_tx.send(None);
                    return;
                };
                let world = universe.world();
                let _ = ready_tx.send(Some((world.rank() as usize, world.size() as usize)));
                // Until every handle is dropped; then the universe drops: MPI_Finalize.
                for request in rx {
                    serve(&world, request);
                }
            })
            .map_err(|_| MpiError::Init)?;
        let (rank, size) = ready_rx.recv().ok().flatten().ok_or(MpiError::Init)?;
        Ok(Self {
            requests: Mutex::new(Some(tx)),
            thread: Some(thread),
            rank,
            size,
            verify,
            reduced_bytes: AtomicU64::new(0),
            reductions: AtomicU64::new(0),
            verified: AtomicUsize::new(0),
        })
    }

    /// Bytes this rank has all-reduced (f32 payloads) and in how many calls.
    pub fn reduced(&self) -> (u64, u64) {
        (self.reduced_bytes.load(Ordering::Relaxed), self.reductions.load(Ordering::Relaxed))
    }

    /// Updates whose fast weights were checked identical on every rank.
    pub fn verified(&self) -> usize {
        self.verified.load(Ordering::Relaxed)
    }

    /// Ends every rank of the run with `code` (MPI_Abort): a rank that failed must not
    /// leave the others waiting in a collective.
    pub fn abort(&self, code: i32) -> ! {
        let _ = self.send(Request::Abort(code));
        // MPI_Abort does not return; if the thread is gone, end this rank anyway.
        std::thread::sleep(std::time::Duration::from_secs(30));
        std::process::exit(code)
    }

    /// Whether every rank passed `ok` (a logical AND over the group).
    pub fn all_ok(&self, ok: bool) -> std::result::Result<bool, MpiError> {
        self.ask(|reply| Request::AllOk(ok, reply))
    }

    /// One value per rank, on every rank (for the per-rank report).
    pub fn all_gather(&self, value: f64) -> std::result::Result<Vec<f64>, MpiError> {
        self.ask(|reply| Request::AllGather(value, reply))
    }

    fn send(&self, request: Request) -> std::result::Result<(), MpiError> {
        let guard = self.requests.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        guard.as_ref().ok_or(MpiError::Stopped)?.send(request).map_err(|_| MpiError::Stopped)
    }

    fn ask<T>(&self, request: impl FnOnce(Sender<T>) -> Request) -> std::result::Result<T, MpiError> {
        let (tx, rx) = channel();
        self.send(request(tx))?;
        rx.recv().map_err(|_| MpiError::Stopped)
    }
}

impl Drop for MpiGroup {
    fn drop(&mut self) {
        // Closing the channel ends the MPI thread, which finalises MPI.
        self.requests.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One request, on the MPI thread.
fn serve(world: &SimpleCommunicator, request: Request) {
    match request {
        Request::AllReduce(send, reply) => {
            let mut out = vec![0f32; send.len()];
            world.all_reduce_into(&send[..], &mut out[..], SystemOperation::sum());
            let _ = reply.send(out);
        }
        Request::Gather(local, reply) => {
            let _ = reply.send(gather(world, &local));
        }
        Request::MinMax(digest, reply) => {
            let (mut lo, mut hi) = (0u64, 0u64);
            world.all_reduce_into(&digest, &mut lo, SystemOperation::min());
            world.all_reduce_into(&digest, &mut hi, SystemOperation::max());
            let _ = reply.send((lo, hi));
        }
        Request::AllOk(ok, reply) => {
            let mut failed = 0i32;
            world.all_reduce_into(&i32::from(!ok), &mut failed, SystemOperation::sum());
            let _ = reply.send(failed == 0);
        }
        Request::AllGather(value, reply) => {
            let mut out = vec![0f64; world.size() as usize];
            world.all_gather_into(&value, &mut out[..]);
            let _ = reply.send(out);
        }
        Request::Abort(code) => world.abort(code),
    }
}

/// Variable-length gather on rank 0: the counts first, then the values.
fn gather(world: &SimpleCommunicator, local: &[f32]) -> Option<Vec<Vec<f32>>> {
    let root = world.process_at_rank(0);
    let count = local.len() as i32;
    if world.rank() != 0 {
        root.gather_into(&count);
        root.gather_varcount_into(local);
        return None;
    }
    let mut counts = vec![0i32; world.size() as usize];
    root.gather_into_root(&count, &mut counts[..]);
    let displs: Vec<i32> = counts.iter().scan(0, |at, &c| Some(std::mem::replace(at, *at + c))).collect();
    let mut all = vec![0f32; counts.iter().map(|&c| c as usize).sum()];
    {
        let mut partition = PartitionMut::new(&mut all[..], &counts[..], &displs[..]);
        root.gather_varcount_into_root(local, &mut partition);
    }
    Some(counts.iter().zip(&displs).map(|(&c, &d)| all[d as usize..(d + c) as usize].to_vec()).collect())
}

impl Collective for MpiGroup {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn all_reduce_sum(&self, buf: &mut [f32]) -> Result<()> {
        let out = self.ask(|reply| Request::AllReduce(buf.to_vec(), reply))?;
        buf.copy_from_slice(&out);
        self.reduced_bytes.fetch_add(4 * buf.len() as u64, Ordering::Relaxed);
        self.reductions.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
    fn gather(&self, local: &[f32]) -> Result<Option<Vec<Vec<f32>>>> {
        Ok(self.ask(|reply| Request::Gather(local.to_vec(), reply))?)
    }
    fn all_equal(&self, digest: u64) -> Result<bool> {
        let (lo, hi) = self.ask(|reply| Request::MinMax(digest, reply))?;
        Ok(lo == hi)
    }
    fn verifies(&self) -> bool {
        self.verify
    }
    fn note_verified(&self) {
        self.verified.fetch_add(1, Ordering::Relaxed);
    }
}
