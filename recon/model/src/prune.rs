//! Pruning Gaussians by opacity, as the official code does before rendering,
//! and opacity-threshold filtering for export.

use ttt_scene::demo::SplitMix64;
use ttt_scene::gaussians::{sigmoid, GaussianSet};

/// Keeps the Gaussians at `indices` (in that order).
pub fn select(set: &GaussianSet, indices: &[usize]) -> GaussianSet {
    let mut out = GaussianSet::empty(set.sh_degree);
    for &i in indices {
        out.push(set.means[i], set.log_scales[i], set.rotations[i], set.opacity_logits[i], set.sh_of(i));
    }
    out
}

/// The official pruning: keep the most opaque `keep` fraction, plus
/// `random * (1 - keep)` of all Gaussians drawn (seeded) from the rest.
/// `keep` >= 1 or <= 0 keeps everything. Kept Gaussians stay in their original order.
pub fn prune_by_opacity(set: &GaussianSet, keep: f32, random: f32, seed: u64) -> GaussianSet {
    let n = set.len();
    if !(keep > 0.0 && keep < 1.0) || n == 0 {
        return set.clone();
    }
    let mut order: Vec<usize> = (0..n).collect();
    // Most opaque first; ties by index, so the result is deterministic.
    order.sort_by(|&a, &b| set.opacity_logits[b].total_cmp(&set.opacity_logits[a]).then(a.cmp(&b)));
    let n_keep = ((n as f64) * keep as f64).round() as usize;
    let n_random =
        (((n as f64) * (random.clamp(0.0, 1.0) as f64) * (1.0 - keep as f64)).round() as usize).min(n - n_keep);
    let (top, rest) = order.split_at_mut(n_keep);
    // Partial Fisher-Yates over the rest.
    let mut rng = SplitMix64::new(seed);
    for i in 0..n_random {
        let j = i + (rng.next_u64() % (rest.len() - i) as u64) as usize;
        rest.swap(i, j);
    }
    let mut chosen: Vec<usize> = top.iter().chain(&rest[..n_random]).copied().collect();
    chosen.sort_unstable();
    select(set, &chosen)
}

/// The `max` most opaque Gaussians of a decoded set (ties by index), in their original order.
pub fn most_opaque(set: &crate::GaussianTensors, max: usize) -> candle_core::Result<crate::GaussianTensors> {
    let n = set.len();
    if n <= max {
        return Ok(set.clone());
    }
    let opacity: Vec<f32> = set.opacity.flatten_all()?.to_vec1()?;
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.sort_by(|&a, &b| opacity[b as usize].total_cmp(&opacity[a as usize]).then(a.cmp(&b)));
    order.truncate(max);
    order.sort_unstable();
    let idx = candle_core::Tensor::from_vec(order, max, set.opacity.device())?;
    let pick = |t: &candle_core::Tensor| t.index_select(&idx, 0);
    Ok(crate::GaussianTensors {
        xyz: pick(&set.xyz)?,
        features: pick(&set.features)?,
        scaling: pick(&set.scaling)?,
        rotation: pick(&set.rotation)?,
        opacity: pick(&set.opacity)?,
        packed: None,
    })
}

/// Drops Gaussians whose activated opacity is below `threshold`.
pub fn filter_opacity(set: &GaussianSet, threshold: f32) -> GaussianSet {
    let keep: Vec<usize> = (0..set.len()).filter(|&i| sigmoid(set.opacity_logits[i]) >= threshold).collect();
    select(set, &keep)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ttt_scene::demo::random_scene;

    #[test]
    fn keeps_the_most_opaque_plus_a_seeded_random_share() {
        let set = random_scene(1000, 1, 3);
        let pruned = prune_by_opacity(&set, 0.4, 0.1, 7);
        assert_eq!(pruned.len(), 400 + 60);
        let mut sorted = set.opacity_logits.clone();
        sorted.sort_by(|a, b| b.total_cmp(a));
        let cut = sorted[399];
        let above = pruned.opacity_logits.iter().filter(|&&o| o >= cut).count();
        assert!(above >= 400, "all of the top 40% are kept");
        assert_eq!(pruned, prune_by_opacity(&set, 0.4, 0.1, 7), "seeded");
        assert_ne!(pruned, prune_by_opacity(&set, 0.4, 0.1, 8));
        assert_eq!(prune_by_opacity(&set, 0.0, 0.1, 7), set, "0 means no pruning");
        pruned.validate().unwrap();
    }

    #[test]
    fn filter_by_threshold() {
        let set = random_scene(500, 0, 4);
        let f = filter_opacity(&set, 0.5);
        assert!(f.opacity_logits.iter().all(|&o| o >= 0.0));
        assert_eq!(f.len(), set.opacity_logits.iter().filter(|&&o| sigmoid(o) >= 0.5).count());
    }
}
