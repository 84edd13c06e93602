//! The streaming caches: per attention layer, one slot per earlier frame
//! (StreamVGGT keeps them all; IncVGGT keeps the top-k and the newest).

use candle_core::Tensor;

/// One frame's keys (after QK-norm and RoPE) and values, `[1, H, P, d]` each.
#[derive(Clone, Debug)]
pub struct KvSlot {
    pub k: Tensor,
    pub v: Tensor,
    /// The frame it came from.
    pub frame: usize,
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

    /// Frames seen (the slots of the first global layer).
    pub fn frames(&self) -> usize {
        self.global.first().map_or(0, |l| l.slots.len())
    }

    /// Bytes held by every layer.
    pub fn bytes(&self) -> usize {
        self.global.iter().chain(&self.camera).map(LayerCache::bytes).sum()
    }
}
