//! Volume draws: uniform random points in the box of the cameras and the
//! sparse points, kept where the input views agree on their colour (no
//! occlusion reasoning). They cover what the depth sweep leaves out, the flat
//! regions (a sheet of paper, a painted wall) that match at every depth: a
//! point of the right colour somewhere near them beats no Gaussian at all.

use glam::Vec3;
use rayon::prelude::*;

use ttt_datasets::prepare::PreparedView;
use ttt_scene::demo::SplitMix64;

use super::{patch, pixel_of, Candidates, FillOptions, SIDE};

/// Uniform draws per point asked for (the most colour-consistent are kept).
const VOLUME_DRAWS_PER_POINT: usize = 8;
/// The box drawn in is the bounds of the cameras and the points, scaled by this about its middle.
const BOX_SCALE: f32 = 1.5;
/// Views that must see a draw for it to be scored.
const MIN_VIEWS: usize = 3;

/// A candidate's colour over the views that see it: the mean of its pixel, the variance across
/// views of the patch around it (summed over channels, averaged over the patch) and the view count.
fn observe(p: Vec3, views: &[PreparedView], near: f32) -> Option<([f32; 3], f32, usize)> {
    let (mut sum, mut sq) = ([[0.0f32; 3]; SIDE * SIDE], [0.0f32; SIDE * SIDE]);
    let mut n = 0usize;
    for v in views {
        let Some((u, w)) = pixel_of(v, p, near) else { continue };
        for (j, px) in patch(v, u, w).into_iter().enumerate() {
            for a in 0..3 {
                sum[j][a] += px[a];
                sq[j] += px[a] * px[a];
            }
        }
        n += 1;
    }
    if n == 0 {
        return None;
    }
    let inv = 1.0 / n as f32;
    // The unbiased variance (over n - 1): agreement among few views is worth less.
    let var = (0..SIDE * SIDE)
        .map(|j| (sq[j] * inv - sum[j].iter().map(|s| (s * inv).powi(2)).sum::<f32>()).max(0.0))
        .sum::<f32>()
        / (SIDE * SIDE) as f32
        * n as f32
        / (n.max(2) - 1) as f32;
    let centre = sum[SIDE * SIDE / 2].map(|s| s * inv);
    Some((centre, var, n))
}

/// Candidates (variance, point, mean colour) in the region the `views` see: of
/// `count * VOLUME_DRAWS_PER_POINT` uniform draws in the box `(lo, hi)` scaled by `BOX_SCALE`,
/// those `MIN_VIEWS` views see with a colour spread within `max_std`; none without views.
pub(super) fn volume_points(
    views: &[PreparedView],
    (lo, hi): (Vec3, Vec3),
    count: usize,
    opts: &FillOptions,
) -> Candidates {
    if views.is_empty() || count == 0 {
        return Vec::new();
    }
    let (mid, half) = ((lo + hi) * 0.5, (hi - lo) * 0.5 * BOX_SCALE);
    // A flat box (cameras on one level, no points) keeps a tenth of its widest side.
    let half = half.max(Vec3::splat(0.1 * half.max_element()));
    // Nothing closer to a camera than a twentieth of the box's half-side (it would fill one view's frame).
    let near = 0.05 * half.max_element().max(1e-6);
    // At most 16M draws (192 MiB of candidates), whatever count is asked for.
    let total = count.saturating_mul(VOLUME_DRAWS_PER_POINT).min(1 << 24);
    let mut rng = SplitMix64::new(0xF111_9017);
    let unit = |r: &mut SplitMix64| (r.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0;
    let draws: Vec<Vec3> =
        (0..total).map(|_| mid + half * Vec3::new(unit(&mut rng), unit(&mut rng), unit(&mut rng))).collect();
    let cut = 3.0 * opts.max_std * opts.max_std;
    draws
        .par_iter()
        .filter_map(|&p| {
            let (mean, var, n) = observe(p, views, near)?;
            (n >= MIN_VIEWS && var <= cut).then_some((var, p, mean))
        })
        .collect()
}
