//! Choosing representative cameras: k-means over camera centre and forward axis
//! (the inputs of a dataset, the virtual views a bounded stream keeps).

use glam::DVec3;

use crate::camera::Camera;
use crate::demo::SplitMix64;

/// Pose features for clustering: centre (relative to the mean, scaled so the
/// farthest is at distance 1) and the unit forward axis, weighted equally.
pub fn pose_features(cameras: &[Camera]) -> Vec<[f64; 6]> {
    let poses: Vec<(DVec3, DVec3)> =
        cameras.iter().map(|c| (c.center().as_dvec3(), c.c2w().z_axis.truncate().as_dvec3())).collect();
    pose_features_of(&poses)
}

/// `pose_features` from (centre, forward axis) pairs.
pub fn pose_features_of(poses: &[(DVec3, DVec3)]) -> Vec<[f64; 6]> {
    let centers: Vec<DVec3> = poses.iter().map(|p| p.0).collect();
    let mean = centers.iter().sum::<DVec3>() / centers.len().max(1) as f64;
    let radius = centers.iter().map(|c| (*c - mean).length()).fold(0.0f64, f64::max);
    let radius = if radius > 1e-12 { radius } else { 1.0 };
    poses
        .iter()
        .zip(&centers)
        .map(|(pose, c)| {
            let p = (*c - mean) / radius;
            let f = pose.1.normalize_or_zero();
            [p.x, p.y, p.z, f.x, f.y, f.z]
        })
        .collect()
}

fn dist2(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// `k` representatives of `features`: k-means (k-means++ seeding, Lloyd
/// iterations), then the nearest not-yet-chosen point to each centroid.
/// Returns sorted indices; all of them when `k >= len`.
pub fn kmeans_select(features: &[[f64; 6]], k: usize, seed: u64) -> Vec<usize> {
    let n = features.len();
    if k >= n {
        return (0..n).collect();
    }
    if k == 0 {
        return Vec::new();
    }
    let mut rng = SplitMix64::new(seed);
    let uniform = |rng: &mut SplitMix64| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    // k-means++: first centre uniform, then proportional to squared distance.
    let mut centers = vec![features[(rng.next_u64() % n as u64) as usize]];
    while centers.len() < k {
        let d: Vec<f64> =
            features.iter().map(|f| centers.iter().map(|c| dist2(f, c)).fold(f64::MAX, f64::min)).collect();
        let total: f64 = d.iter().sum();
        let pick = if total <= 0.0 {
            (rng.next_u64() % n as u64) as usize
        } else {
            let mut r = uniform(&mut rng) * total;
            d.iter()
                .position(|&v| {
                    r -= v;
                    r <= 0.0
                })
                .unwrap_or(n - 1)
        };
        centers.push(features[pick]);
    }
    let mut assign = vec![usize::MAX; n];
    for _ in 0..100 {
        let new: Vec<usize> = features
            .iter()
            .map(|f| (0..k).min_by(|&a, &b| dist2(f, &centers[a]).total_cmp(&dist2(f, &centers[b]))).unwrap_or(0))
            .collect();
        if new == assign {
            break;
        }
        assign = new;
        for (c, centre) in centers.iter_mut().enumerate() {
            let members: Vec<&[f64; 6]> =
                features.iter().zip(&assign).filter(|(_, &a)| a == c).map(|(f, _)| f).collect();
            if !members.is_empty() {
                for (d, v) in centre.iter_mut().enumerate() {
                    *v = members.iter().map(|m| m[d]).sum::<f64>() / members.len() as f64;
                }
            }
        }
    }
    let mut chosen: Vec<usize> = Vec::with_capacity(k);
    for centre in &centers {
        let best = (0..n)
            .filter(|i| !chosen.contains(i))
            .min_by(|&a, &b| dist2(&features[a], centre).total_cmp(&dist2(&features[b], centre)).then(a.cmp(&b)));
        if let Some(b) = best {
            chosen.push(b);
        }
    }
    chosen.sort_unstable();
    chosen
}
