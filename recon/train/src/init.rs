//! Starting Gaussians for scenes without a model: one per sparse point
//! (COLMAP `points3D`), coloured by the point, isotropic with the mean
//! distance to its three nearest neighbours as scale (as 3DGS initialises),
//! opacity 0.1, identity rotation.

use std::collections::HashMap;

use rayon::prelude::*;

use ttt_datasets::ScenePoint;
use ttt_scene::gaussians::{logit, GaussianSet};
use ttt_scene::sh::{rgb_to_sh_dc, sh_coeff_count};

/// Gaussians at the points, with SH of `sh_degree` (higher bands zero).
pub fn gaussians_from_points(points: &[ScenePoint], sh_degree: u32) -> GaussianSet {
    let xyz: Vec<[f32; 3]> = points.iter().map(|p| p.xyz.map(|v| v as f32)).collect();
    let dist = mean_knn_distance(&xyz, 3);
    let mut set = GaussianSet::empty(sh_degree);
    let k = sh_coeff_count(sh_degree);
    for (p, (x, d)) in points.iter().zip(xyz.iter().zip(dist)) {
        let mut sh = vec![[0.0f32; 3]; k];
        sh[0] = p.rgb.map(|c| rgb_to_sh_dc(c as f32 / 255.0));
        set.push(*x, [d.max(1e-7).ln(); 3], [1.0, 0.0, 0.0, 0.0], logit(0.1), &sh);
    }
    set
}

/// Mean distance of each point to its `k` nearest others, with a uniform
/// grid so it stays near-linear for large point clouds.
pub fn mean_knn_distance(points: &[[f32; 3]], k: usize) -> Vec<f32> {
    let n = points.len();
    if n < 2 {
        return vec![0.01; n];
    }
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0f32, f32::max).max(1e-6);
    // About two points per occupied cell for a surface-like cloud.
    let cell = extent / (n as f32 / 2.0).sqrt().max(1.0);
    let key = |p: &[f32; 3]| [0, 1, 2].map(|a| ((p[a] - lo[a]) / cell).floor() as i64);
    let mut grid: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        grid.entry(key(p)).or_default().push(i);
    }
    points
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let c = key(p);
            let mut best: Vec<f32> = Vec::new();
            // Grow the searched cube until k neighbours are found and the ring beyond cannot beat them.
            for r in 0i64.. {
                for dx in -r..=r {
                    for dy in -r..=r {
                        for dz in -r..=r {
                            if dx.abs().max(dy.abs()).max(dz.abs()) != r {
                                continue;
                            }
                            if let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                                for &j in list {
                                    if j != i {
                                        let d2: f32 = (0..3).map(|a| (points[j][a] - p[a]).powi(2)).sum();
                                        best.push(d2);
                                    }
                                }
                            }
                        }
                    }
                }
                best.sort_by(f32::total_cmp);
                best.truncate(k);
                let reach = (r as f32 * cell).powi(2);
                if (best.len() == k && best[k - 1] <= reach) || best.len() == n - 1 {
                    break;
                }
            }
            best.iter().map(|d| d.sqrt()).sum::<f32>() / best.len().max(1) as f32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knn_distance_matches_brute_force() {
        let mut r = ttt_scene::demo::SplitMix64::new(4);
        let pts: Vec<[f32; 3]> = (0..300).map(|_| [0, 1, 2].map(|_| (r.next_u64() % 10_000) as f32 / 1000.0)).collect();
        let fast = mean_knn_distance(&pts, 3);
        for (i, p) in pts.iter().enumerate() {
            let mut d: Vec<f32> = pts
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, q)| (0..3).map(|a| (q[a] - p[a]).powi(2)).sum::<f32>().sqrt())
                .collect();
            d.sort_by(f32::total_cmp);
            let brute = (d[0] + d[1] + d[2]) / 3.0;
            assert!((brute - fast[i]).abs() < 1e-5, "point {i}: {brute} vs {}", fast[i]);
        }
    }

    #[test]
    fn points_become_coloured_gaussians() {
        let pts = [ScenePoint { xyz: [0.0; 3], rgb: [255, 0, 128] }, ScenePoint { xyz: [1.0, 0.0, 0.0], rgb: [0; 3] }];
        let set = gaussians_from_points(&pts, 1);
        assert_eq!(set.len(), 2);
        assert!((set.log_scales[0][0] - 0.0).abs() < 1e-6);
        let c = 0.5 + 0.282_094_8 * set.sh[0][0];
        assert!((c - 1.0).abs() < 1e-5);
        assert!((set.opacity(0) - 0.1).abs() < 1e-6);
    }
}
