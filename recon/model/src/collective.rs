//! Sequence parallelism, as the official code runs it across GPUs: the views
//! (and the virtual views) are sharded over the ranks of a group, window
//! attention and the MLPs stay local, and every LaCT update sums its three
//! gradient matrices over the group before Newton-Schulz, which then runs on
//! every rank, so the fast weights stay identical everywhere. The gradient is
//! a sum over tokens, so the sum of the ranks' partial sums is the one-process
//! gradient up to summation order. At the end each rank decodes its own
//! virtual views and the Gaussians are gathered on rank 0.
//!
//! The engine talks to the group through [`Collective`]; the MPI binding lives
//! in its own crate (`ttt-distributed`), so this crate needs no MPI.

use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Barrier, Mutex};

use candle_core::{Result, Tensor};

use crate::gaussian_head::GaussianTensors;
use crate::tttlrm::TttOp;

/// The operations sequence parallelism needs from a group of processes.
pub trait Collective: Send + Sync + std::fmt::Debug {
    /// This process's rank, `0..size`.
    fn rank(&self) -> usize;
    /// Ranks in the group.
    fn size(&self) -> usize;
    /// `buf <- sum over ranks of buf`, the same result on every rank.
    fn all_reduce_sum(&self, buf: &mut [f32]) -> Result<()>;
    /// Every rank's `local` on rank 0 (in rank order), `None` elsewhere.
    fn gather(&self, local: &[f32]) -> Result<Option<Vec<Vec<f32>>>>;
    /// True on every rank when every rank passed the same `digest`.
    fn all_equal(&self, digest: u64) -> Result<bool>;
    /// Whether updates should check that the fast weights are identical on every rank
    /// (one digest all-reduce per update).
    fn verifies(&self) -> bool {
        false
    }
    /// Counts one verified update (for the report).
    fn note_verified(&self) {}
}

/// The shard of `count` items rank `rank` of `size` holds: contiguous, the first
/// `count % size` ranks one more.
pub fn even_range(count: usize, size: usize, rank: usize) -> Range<usize> {
    let (base, extra) = (count / size.max(1), count % size.max(1));
    let start = rank * base + rank.min(extra);
    start..start + base + usize::from(rank < extra)
}

/// Ranks as threads of one process (for tests, and for checking a sharded pass without
/// MPI): every collective waits for all ranks at a barrier and sums in rank order, so all
/// ranks get bit-identical results.
#[derive(Debug)]
pub struct ThreadGroup {
    rank: usize,
    shared: Arc<GroupShared>,
    verify: bool,
}

#[derive(Debug)]
struct GroupShared {
    size: usize,
    barrier: Barrier,
    slots: Mutex<Vec<Vec<f32>>>,
    digests: Mutex<Vec<u64>>,
    verified: AtomicUsize,
}

impl ThreadGroup {
    /// `size` rank handles, one for each thread; `verify` checks the fast weights after every update.
    pub fn new(size: usize, verify: bool) -> Vec<ThreadGroup> {
        let shared = Arc::new(GroupShared {
            size,
            barrier: Barrier::new(size),
            slots: Mutex::new(vec![Vec::new(); size]),
            digests: Mutex::new(vec![0; size]),
            verified: AtomicUsize::new(0),
        });
        (0..size).map(|rank| ThreadGroup { rank, shared: shared.clone(), verify }).collect()
    }

    /// Updates verified on this rank.
    pub fn verified(&self) -> usize {
        self.shared.verified.load(Ordering::Relaxed) / self.shared.size
    }

    fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
        m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

impl Collective for ThreadGroup {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.shared.size
    }
    fn all_reduce_sum(&self, buf: &mut [f32]) -> Result<()> {
        Self::lock(&self.shared.slots)[self.rank] = buf.to_vec();
        self.shared.barrier.wait();
        {
            let slots = Self::lock(&self.shared.slots);
            buf.copy_from_slice(&slots[0]);
            for s in &slots[1..] {
                buf.iter_mut().zip(s).for_each(|(b, v)| *b += v);
            }
        }
        self.shared.barrier.wait();
        Ok(())
    }
    fn gather(&self, local: &[f32]) -> Result<Option<Vec<Vec<f32>>>> {
        Self::lock(&self.shared.slots)[self.rank] = local.to_vec();
        self.shared.barrier.wait();
        let all = (self.rank == 0).then(|| Self::lock(&self.shared.slots).clone());
        self.shared.barrier.wait();
        Ok(all)
    }
    fn all_equal(&self, digest: u64) -> Result<bool> {
        Self::lock(&self.shared.digests)[self.rank] = digest;
        self.shared.barrier.wait();
        let same = Self::lock(&self.shared.digests).iter().all(|&d| d == digest);
        self.shared.barrier.wait();
        Ok(same)
    }
    fn verifies(&self) -> bool {
        self.verify
    }
    fn note_verified(&self) {
        self.shared.verified.fetch_add(1, Ordering::Relaxed);
    }
}

/// One rank's share of a pass: its input views and its virtual views (global indices).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ViewShard {
    pub inputs: Range<usize>,
    pub virtuals: Range<usize>,
}

impl ViewShard {
    /// Views split evenly: `inputs` input views and `virtuals` virtual views over `size` ranks.
    pub fn even(inputs: usize, virtuals: usize, size: usize, rank: usize) -> Self {
        ViewShard { inputs: even_range(inputs, size, rank), virtuals: even_range(virtuals, size, rank) }
    }

    /// The rank's op list from the global one (tokens laid out inputs then virtual views,
    /// `n` a view, `v` input views in all). Locally the rank's own inputs come first, then
    /// its virtual views; an update whose range holds none of its tokens stays in the list
    /// with an empty range, so every rank joins every update's sum.
    pub fn local_ops(&self, ops: &[TttOp], n: usize, v: usize) -> Vec<TttOp> {
        let own_inputs = self.inputs.len();
        let pieces = |op: &TttOp| -> Vec<Range<usize>> {
            let (first, last) = (op.start / n, op.end.div_ceil(n));
            let mut out = Vec::new();
            let inputs = first.max(self.inputs.start)..last.min(self.inputs.end).min(v);
            if inputs.start < inputs.end {
                out.push(inputs.start - self.inputs.start..inputs.end - self.inputs.start);
            }
            let (vs, ve) = (v + self.virtuals.start, v + self.virtuals.end);
            let virtuals = first.max(vs)..last.min(ve);
            if virtuals.start < virtuals.end {
                out.push(own_inputs + virtuals.start - vs..own_inputs + virtuals.end - vs);
            }
            out
        };
        let mut local = Vec::new();
        for op in ops {
            let mut ranges = pieces(op);
            // Two adjacent pieces are one range of this rank's buffer.
            if ranges.len() == 2 && ranges[0].end == ranges[1].start {
                let end = ranges[1].end;
                ranges.truncate(1);
                ranges[0].end = end;
            }
            if op.update && ranges.len() != 1 {
                // Updates cover input tokens only, so at most one piece; none still joins.
                let r = ranges.first().cloned().unwrap_or(0..0);
                local.push(TttOp { start: r.start * n, end: r.end * n, ..*op });
                continue;
            }
            for r in ranges {
                local.push(TttOp { start: r.start * n, end: r.end * n, ..*op });
            }
        }
        local
    }
}

/// A digest of a tensor's exact bits (FNV-1a over the f32 values).
pub fn bit_digest(tensors: &[&Tensor]) -> Result<u64> {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for t in tensors {
        for v in t.flatten_all()?.to_vec1::<f32>()? {
            for b in v.to_bits().to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    Ok(h)
}

/// The five Gaussian tensors as one buffer: per tensor its rank, dims, then values.
fn to_flat(g: &GaussianTensors) -> Result<Vec<f32>> {
    let mut out = Vec::new();
    for t in [&g.xyz, &g.features, &g.scaling, &g.rotation, &g.opacity] {
        out.push(t.rank() as f32);
        out.extend(t.dims().iter().map(|&d| d as f32));
        out.extend(t.flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(out)
}

/// The inverse of [`to_flat`].
fn from_flat(buf: &[f32], device: &candle_core::Device) -> Result<GaussianTensors> {
    let mut at = 0;
    let mut next = || -> Result<Tensor> {
        let rank = *buf.get(at).ok_or_else(|| candle_core::Error::Msg("short Gaussian buffer".into()))? as usize;
        let dims: Vec<usize> = buf[at + 1..at + 1 + rank].iter().map(|&d| d as usize).collect();
        let len: usize = dims.iter().product();
        let values = &buf[at + 1 + rank..at + 1 + rank + len];
        at += 1 + rank + len;
        Tensor::from_slice(values, dims, device)
    };
    Ok(GaussianTensors {
        xyz: next()?,
        features: next()?,
        scaling: next()?,
        rotation: next()?,
        opacity: next()?,
        packed: None,
    })
}

/// Gathers each rank's Gaussians (`None` where a rank decoded none) on rank 0, each rank's
/// blocks in the order `order` gives: `local` is this rank's list of (global virtual view,
/// its Gaussians); rank 0 gets every view's Gaussians concatenated by global view index.
pub fn gather_gaussians(
    comm: &dyn Collective,
    local: &[(usize, GaussianTensors)],
    device: &candle_core::Device,
) -> Result<Option<GaussianTensors>> {
    let mut buf = vec![local.len() as f32];
    for (view, g) in local {
        let flat = to_flat(g)?;
        buf.push(*view as f32);
        buf.push(flat.len() as f32);
        buf.extend(flat);
    }
    let Some(all) = comm.gather(&buf)? else { return Ok(None) };
    let mut views: Vec<(usize, GaussianTensors)> = Vec::new();
    for rank_buf in &all {
        let count = rank_buf.first().copied().unwrap_or(0.0) as usize;
        let mut at = 1;
        for _ in 0..count {
            let (view, len) = (rank_buf[at] as usize, rank_buf[at + 1] as usize);
            views.push((view, from_flat(&rank_buf[at + 2..at + 2 + len], device)?));
            at += 2 + len;
        }
    }
    views.sort_by_key(|(v, _)| *v);
    let mut it = views.into_iter().map(|(_, g)| g);
    let Some(first) = it.next() else { return Ok(None) };
    it.try_fold(first, |acc, g| acc.concat(&g)).map(Some)
}

/// The Gaussians of `g` split into per-view blocks of `per_view` Gaussians, tagged with
/// their global virtual view indices `views` (one per block, in order).
pub fn per_view(g: &GaussianTensors, per_view: usize, views: &[usize]) -> Result<Vec<(usize, GaussianTensors)>> {
    if g.len() != per_view * views.len() {
        candle_core::bail!("{} Gaussians are not {} views of {per_view}", g.len(), views.len());
    }
    views
        .iter()
        .enumerate()
        .map(|(i, &view)| {
            let part = |t: &Tensor| t.narrow(0, i * per_view, per_view);
            Ok((
                view,
                GaussianTensors {
                    xyz: part(&g.xyz)?,
                    features: part(&g.features)?,
                    scaling: part(&g.scaling)?,
                    rotation: part(&g.rotation)?,
                    opacity: part(&g.opacity)?,
                    packed: None,
                },
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn even_ranges_cover_every_item_once_first_ranks_taking_the_remainder() {
        let ranges: Vec<_> = (0..3).map(|r| even_range(7, 3, r)).collect();
        assert_eq!(ranges, [0..3, 3..5, 5..7]);
        assert_eq!(even_range(2, 3, 2), 2..2);
        assert_eq!(even_range(5, 1, 0), 0..5);
    }

    #[test]
    fn local_ops_keep_every_update_and_map_applies_onto_the_rank_buffer() {
        let n = 4;
        // Global: 5 input views, 3 virtual; ar with chunks of 2 views, then one apply over all.
        let ops = crate::tttlrm::schedule_ops(crate::Schedule::Ar, 5 * n, 8 * n, n, 2);
        assert_eq!(ops.len(), 4);
        let shard = ViewShard::even(5, 3, 2, 1); // inputs 3..5, virtual 2..3
        let local = shard.local_ops(&ops, n, 5);
        let t = |start: usize, end: usize, update: bool, apply: bool| TttOp { start, end, update, apply };
        assert_eq!(
            local,
            [
                t(0, 0, true, false),     // chunk 0..2: none of this rank's views, still joins
                t(0, n, true, false),     // chunk 2..4: view 3
                t(n, 2 * n, true, false), // chunk 4..5: view 4
                t(0, 3 * n, false, true), // everything this rank holds
            ]
        );
        // Full schedule, the rank with the first views.
        let ops = crate::tttlrm::schedule_ops(crate::Schedule::Full, 5 * n, 8 * n, n, 1);
        let local = ViewShard::even(5, 3, 2, 0).local_ops(&ops, n, 5);
        assert_eq!(local, [t(0, 3 * n, true, false), t(0, 3 * n, false, true), t(3 * n, 5 * n, false, true)]);
    }

    #[test]
    fn gaussians_round_trip_through_the_flat_buffer() {
        let dev = candle_core::Device::Cpu;
        let g = GaussianTensors {
            xyz: Tensor::arange(0f32, 6.0, &dev).unwrap().reshape((2, 3)).unwrap(),
            features: Tensor::arange(0f32, 6.0, &dev).unwrap().reshape((2, 1, 3)).unwrap(),
            scaling: Tensor::ones((2, 3), candle_core::DType::F32, &dev).unwrap(),
            rotation: Tensor::ones((2, 4), candle_core::DType::F32, &dev).unwrap(),
            opacity: Tensor::zeros((2, 1), candle_core::DType::F32, &dev).unwrap(),
            packed: None,
        };
        let back = from_flat(&to_flat(&g).unwrap(), &dev).unwrap();
        assert_eq!(back.features.dims(), [2, 1, 3]);
        assert_eq!(bit_digest(&[&back.xyz, &back.features]).unwrap(), bit_digest(&[&g.xyz, &g.features]).unwrap());
    }
}
