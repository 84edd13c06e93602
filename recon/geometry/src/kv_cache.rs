//! The streaming caches: per attention layer, one slot per earlier frame
//! (StreamVGGT keeps them all), and IncVGGT's bound on them.
//!
//! IncVGGT (its eqs. 3 and 4): after each step, a slot's relevance is the
//! attention its keys received from that step's queries, summed over queries,
//! heads and the slot's tokens; before the next frame the cache keeps the k
//! most relevant of the older slots and the newest one, k + 1 in all. We keep
//! the top k of the older slots (not of all of them) so the count is exactly
//! k + 1 once the stream is long enough. The camera trunk's cache, one slot
//! per pass (one token), is bounded the same way with its own k (the paper's
//! 20 camera tokens, about five frames of four passes).

use candle_core::Tensor;

/// One frame's keys (after QK-norm and RoPE) and values, `[1, H, P, d]` each.
#[derive(Clone, Debug)]
pub struct KvSlot {
    pub k: Tensor,
    pub v: Tensor,
    /// The frame it came from.
    pub frame: usize,
    /// The attention it received at the last step (IncVGGT's eq. 3).
    pub relevance: f32,
}

/// The cache of one attention layer.
#[derive(Clone, Debug, Default)]
pub struct LayerCache {
    pub slots: Vec<KvSlot>,
}

impl LayerCache {
    /// The cached keys and values, oldest first.
    pub fn pairs(&self) -> Vec<(&Tensor, &Tensor)> {
        self.slots.iter().map(|s| (&s.k, &s.v)).collect()
    }

    /// Bytes held (f32).
    pub fn bytes(&self) -> usize {
        self.slots.iter().map(|s| 4 * (s.k.elem_count() + s.v.elem_count())).sum()
    }

    /// Appends a step's new slot and sets every slot's relevance from the
    /// step's per-key relevance (`relevance`: the old slots' keys, then the new ones).
    pub fn push_scored(&mut self, k: Tensor, v: Tensor, frame: usize, relevance: &[f32]) {
        self.slots.push(KvSlot { k, v, frame, relevance: 0.0 });
        let mut at = 0;
        for slot in &mut self.slots {
            let n = slot.k.dims()[2];
            let end = (at + n).min(relevance.len());
            slot.relevance = relevance[at.min(end)..end].iter().sum();
            at += n;
        }
    }

    /// The frames `policy` keeps of this layer, oldest first.
    pub fn kept(&self, policy: CachePolicy) -> Vec<usize> {
        let n = self.slots.len();
        match policy {
            CachePolicy::Full => (0..n).collect(),
            CachePolicy::Window { k } => (n.saturating_sub(k + 1)..n).collect(),
            CachePolicy::TopK { k } => {
                if n <= k + 1 {
                    return (0..n).collect();
                }
                let mut older: Vec<usize> = (0..n - 1).collect();
                // Highest relevance first; ties keep the newer slot.
                older.sort_by(|&a, &b| self.slots[b].relevance.total_cmp(&self.slots[a].relevance).then(b.cmp(&a)));
                let mut keep: Vec<usize> = older.into_iter().take(k).chain([n - 1]).collect();
                keep.sort_unstable();
                keep
            }
        }
    }

    /// Keeps only the slots at `indices` (ascending).
    pub fn retain(&mut self, indices: &[usize]) {
        let mut i = 0;
        self.slots.retain(|_| {
            let keep = indices.contains(&i);
            i += 1;
            keep
        });
    }
}

/// How a stream bounds its caches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CachePolicy {
    /// Every slot (StreamVGGT).
    Full,
    /// The k most relevant older slots and the newest (IncVGGT).
    TopK { k: usize },
    /// The newest k + 1 slots (the obvious baseline).
    Window { k: usize },
}

/// A stream's memory: the aggregator's policy (per layer or one selection
/// for all layers) and the camera trunk's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CacheBudget {
    pub global: CachePolicy,
    /// Select the same frames in every global layer, by their relevance summed over layers
    /// (off by default: per-layer selection drifted less from the full cache on the longer
    /// stream measured, docs/benchmarks.md).
    pub shared: bool,
    pub camera: CachePolicy,
}

impl CacheBudget {
    /// StreamVGGT: nothing evicted.
    pub const FULL: CacheBudget = CacheBudget { global: CachePolicy::Full, shared: false, camera: CachePolicy::Full };

    /// IncVGGT's: top-k frames (+ the newest) per layer, top-20 camera tokens (+ the newest).
    pub fn incvggt(k: usize) -> Self {
        CacheBudget { global: CachePolicy::TopK { k }, shared: false, camera: CachePolicy::TopK { k: 20 } }
    }

    /// The fixed window of the last k + 1 frames (and of the last 4 (k + 1) camera passes).
    pub fn window(k: usize) -> Self {
        CacheBudget {
            global: CachePolicy::Window { k },
            shared: false,
            camera: CachePolicy::Window { k: 4 * (k + 1) - 1 },
        }
    }
}

/// Every layer's cache: the aggregator's global blocks and the camera trunk.
#[derive(Clone, Debug, Default)]
pub struct KvCache {
    pub global: Vec<LayerCache>,
    pub camera: Vec<LayerCache>,
}

impl KvCache {
    /// Empty caches for `global` aggregator layers and `camera` trunk blocks.
    pub fn new(global: usize, camera: usize) -> Self {
        Self { global: vec![LayerCache::default(); global], camera: vec![LayerCache::default(); camera] }
    }

    /// Frames held (the slots of the first global layer).
    pub fn frames(&self) -> usize {
        self.global.first().map_or(0, |l| l.slots.len())
    }

    /// Bytes held by every layer.
    pub fn bytes(&self) -> usize {
        self.global.iter().chain(&self.camera).map(LayerCache::bytes).sum()
    }

    /// Applies `budget` (after a step, before the next frame).
    pub fn prune(&mut self, budget: CacheBudget) {
        if budget.shared && !self.global.is_empty() {
            // One selection by the relevance summed over layers.
            let mut total = self.global[0].clone();
            for (i, slot) in total.slots.iter_mut().enumerate() {
                slot.relevance = self.global.iter().map(|l| l.slots.get(i).map_or(0.0, |s| s.relevance)).sum();
            }
            let keep = total.kept(budget.global);
            self.global.iter_mut().for_each(|l| l.retain(&keep));
        } else {
            for l in &mut self.global {
                let keep = l.kept(budget.global);
                l.retain(&keep);
            }
        }
        for l in &mut self.camera {
            let keep = l.kept(budget.camera);
            l.retain(&keep);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    fn layer(relevance: &[f32]) -> LayerCache {
        let t = Tensor::zeros((1, 1, 2, 4), DType::F32, &Device::Cpu).unwrap();
        LayerCache {
            slots: relevance
                .iter()
                .enumerate()
                .map(|(frame, &relevance)| KvSlot { k: t.clone(), v: t.clone(), frame, relevance })
                .collect(),
        }
    }

    #[test]
    fn top_k_keeps_the_most_relevant_older_slots_and_the_newest() {
        let l = layer(&[0.9, 0.1, 0.5, 0.7, 0.2, 0.05]);
        // k = 2: the two most relevant of frames 0..4 (0 and 3) and the newest (5), whatever its score.
        assert_eq!(l.kept(CachePolicy::TopK { k: 2 }), [0, 3, 5]);
        assert_eq!(l.kept(CachePolicy::Window { k: 2 }), [3, 4, 5]);
        assert_eq!(l.kept(CachePolicy::Full), [0, 1, 2, 3, 4, 5]);
        assert_eq!(layer(&[0.1, 0.2]).kept(CachePolicy::TopK { k: 5 }), [0, 1]);
        let mut l = l;
        l.retain(&[0, 3, 5]);
        assert_eq!(l.slots.iter().map(|s| s.frame).collect::<Vec<_>>(), [0, 3, 5]);
    }

    #[test]
    fn relevance_sums_each_slots_tokens() {
        let mut l = layer(&[0.0, 0.0]);
        let t = Tensor::zeros((1, 1, 2, 4), DType::F32, &Device::Cpu).unwrap();
        // Keys: 2 per slot, three slots after the push.
        l.push_scored(t.clone(), t, 2, &[1.0, 2.0, 0.5, 0.5, 3.0, 4.0]);
        let r: Vec<f32> = l.slots.iter().map(|s| s.relevance).collect();
        assert_eq!(r, [3.0, 1.0, 7.0]);
    }

    #[test]
    fn a_shared_selection_keeps_the_same_frames_in_every_layer() {
        let mut c =
            KvCache { global: vec![layer(&[0.9, 0.1, 0.2, 0.0]), layer(&[0.0, 0.8, 0.6, 0.0])], camera: vec![] };
        let budget = CacheBudget { global: CachePolicy::TopK { k: 1 }, shared: true, camera: CachePolicy::Full };
        c.prune(budget);
        // Summed: 0.9, 0.9, 0.8: a tie between 0 and 1 keeps the newer (1).
        for l in &c.global {
            assert_eq!(l.slots.iter().map(|s| s.frame).collect::<Vec<_>>(), [1, 3]);
        }
    }
}
