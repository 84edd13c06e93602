//! `--distributed`: the MPI ranks of a sequence-parallel run, as the commands see them.
//!
//! Failures: what can fail on one rank alone before the model runs (a missing or bad
//! file on one node) is agreed on by every rank ([`Ranks::agree`]): the failing rank
//! prints its error, the others say a rank failed, and all exit cleanly. A failure
//! once the collectives have started ends the whole run with MPI_Abort
//! ([`Ranks::or_abort`]), so no rank waits forever in a collective.

use std::sync::Arc;

use anyhow::Result;
use ttt_model::collective::Collective;

/// An error this rank has already printed (the binary exits non-zero without printing it again).
#[derive(Debug)]
pub struct Reported;

impl std::fmt::Display for Reported {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the error is printed above")
    }
}

impl std::error::Error for Reported {}

/// This process's place in the run.
pub struct Ranks {
    #[cfg(feature = "mpi")]
    group: Arc<ttt_distributed::MpiGroup>,
}

impl Ranks {
    /// Joins the MPI run (`verify`: check the fast weights on every rank after every update).
    #[cfg(feature = "mpi")]
    pub fn start(verify: bool) -> Result<Self> {
        Ok(Self { group: Arc::new(ttt_distributed::MpiGroup::init(verify)?) })
    }

    /// Without MPI support there is no run to join.
    #[cfg(not(feature = "mpi"))]
    pub fn start(_verify: bool) -> Result<Self> {
        anyhow::bail!(
            "--distributed needs a ttt-studio built with MPI: `cargo build --release --features mpi` \
             (Open MPI or MPICH and libclang installed; README, Distributed runs)"
        )
    }

    /// The group, for the engine.
    pub fn collective(&self) -> Arc<dyn Collective> {
        #[cfg(feature = "mpi")]
        return self.group.clone();
        #[cfg(not(feature = "mpi"))]
        unreachable!("Ranks cannot be built without MPI")
    }

    /// This rank.
    pub fn rank(&self) -> usize {
        self.collective().rank()
    }

    /// Ranks in the run.
    pub fn size(&self) -> usize {
        self.collective().size()
    }

    /// Rank 0 writes outputs and logs progress.
    pub fn is_root(&self) -> bool {
        self.rank() == 0
    }

    /// `result` on every rank when it is `Ok` on every rank; otherwise every rank prints its
    /// error (the failing rank's own, or "another rank failed") and returns [`Reported`].
    ///
    /// The printing happens before a barrier: mpirun ends the whole job as soon as one rank
    /// exits non-zero, so a rank that printed only on its way out could be killed first.
    pub fn agree<T>(&self, result: Result<T>) -> Result<T> {
        #[cfg(feature = "mpi")]
        {
            let all = self.group.all_ok(result.is_ok())?;
            let error = match result {
                Ok(v) if all => return Ok(v),
                Err(e) => e.context(format!("rank {} of {}", self.rank(), self.size())),
                Ok(_) => anyhow::anyhow!(
                    "rank {} of {}: another rank failed (its error is printed above)",
                    self.rank(),
                    self.size()
                ),
            };
            eprintln!("error: {error:#}");
            self.group.all_ok(true)?;
            Err(Reported.into())
        }
        #[cfg(not(feature = "mpi"))]
        result
    }

    /// `result`'s value, or the error printed and every rank ended (MPI_Abort).
    pub fn or_abort<T>(&self, result: Result<T>) -> T {
        match result {
            Ok(v) => v,
            Err(e) => {
                eprintln!("error (rank {} of {}): {e:#}", self.rank(), self.size());
                #[cfg(feature = "mpi")]
                self.group.abort(1);
                #[cfg(not(feature = "mpi"))]
                std::process::exit(1)
            }
        }
    }

    /// Every rank's value of `v`, on every rank.
    pub fn all_gather(&self, v: f64) -> Result<Vec<f64>> {
        #[cfg(feature = "mpi")]
        return Ok(self.group.all_gather(v)?);
        #[cfg(not(feature = "mpi"))]
        Ok(vec![v])
    }

    /// Bytes this rank all-reduced and in how many calls; updates verified.
    pub fn traffic(&self) -> (u64, u64, usize) {
        #[cfg(feature = "mpi")]
        {
            let (bytes, calls) = self.group.reduced();
            (bytes, calls, self.group.verified())
        }
        #[cfg(not(feature = "mpi"))]
        (0, 0, 0)
    }
}

/// Peak resident memory of this process in bytes (Linux VmHWM), 0 elsewhere.
pub fn peak_rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}
