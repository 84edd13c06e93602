//! The depth sweep, plane-sweep stereo at its plainest: for pixels on a grid
//! over every input view, the depth along the pixel's ray where its 3x3 patch
//! best matches the nearest other views. Each point is the first surface its own
//! view sees (nothing lands inside an object), and a neighbour occluded there
//! does not veto it: the cost is the best `min_views` of the `neighbours`
//! compared. Flat regions match at every depth and are left out.

use glam::Vec3;
use rayon::prelude::*;

use ttt_datasets::prepare::PreparedView;
use ttt_scene::camera::pixel_direction;

use super::{patch, pixel_of, Candidates, FillOptions, Patch, SIDE};

/// Mean squared difference per channel between `reference` and the patch where `view` sees `p`;
/// `None` behind the camera or outside its image.
fn patch_cost(p: Vec3, view: &PreparedView, reference: &Patch) -> Option<f32> {
    let (u, w) = pixel_of(view, p, 0.0)?;
    let other = patch(view, u, w);
    let ssd: f32 = reference.iter().zip(&other).flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).powi(2))).sum();
    Some(ssd / (3 * SIDE * SIDE) as f32)
}

/// One swept pixel: its cost at each depth hypothesis (`INFINITY` where too few neighbours see
/// it), and its ray (centre, direction): hypothesis k is `centre + direction / inverse_depths[k]`.
fn sweep_costs(
    view: &PreparedView,
    (centre, neighbours): (Vec3, &[&PreparedView]),
    (x, y): (i64, i64),
    inverse_depths: &[f32],
    min_views: usize,
) -> (Vec<f32>, Vec3) {
    let reference = patch(view, x, y);
    let dir = view.camera.rotation().transpose() * pixel_direction(view.camera.intrinsics, y as f32, x as f32);
    let mut costs = Vec::with_capacity(inverse_depths.len());
    let mut seen = Vec::with_capacity(neighbours.len());
    for &inv in inverse_depths {
        let p = centre + dir / inv;
        seen.clear();
        seen.extend(neighbours.iter().filter_map(|n| patch_cost(p, n, &reference)));
        let cost = if seen.len() >= min_views {
            seen.sort_by(f32::total_cmp);
            seen[..min_views].iter().sum::<f32>() / min_views as f32
        } else {
            f32::INFINITY
        };
        costs.push(cost);
    }
    (costs, dir)
}

/// Candidates (cost, point, colour) where the `views` agree: for pixels on a grid over each view
/// (about `count * candidates_per_point` in all), the best-matching depth of a sweep against its
/// nearest views, where that match is within `max_std` and distinct; none with too few views.
pub(super) fn sweep_points(
    views: &[PreparedView],
    (lo, hi): (Vec3, Vec3),
    count: usize,
    opts: &FillOptions,
) -> Candidates {
    let min_views = opts.min_views.max(1);
    if views.len() <= min_views || count == 0 || opts.depths < 2 {
        return Vec::new();
    }
    let (mid, radius) = ((lo + hi) * 0.5, ((hi - lo) * 0.5).length().max(1e-6));
    // A regular grid of pixels in every view.
    let wanted = count.saturating_mul(opts.candidates_per_point.max(1)).min(1 << 24) as f64;
    let pixels: f64 = views.iter().map(|v| v.rgb.width() as f64 * v.rgb.height() as f64).sum();
    let stride = ((pixels / wanted).sqrt().floor() as i64).max(1);
    let tasks: Vec<(usize, i64, i64)> = views
        .iter()
        .enumerate()
        .flat_map(|(i, v)| {
            let (w, h) = (v.rgb.width() as i64, v.rgb.height() as i64);
            (0..h / stride)
                .flat_map(move |r| (0..w / stride).map(move |c| (i, c * stride + stride / 2, r * stride + stride / 2)))
        })
        .collect();
    // Each view's centre, its nearest others by camera centre, and its depth range.
    let setup: Vec<(Vec3, Vec<&PreparedView>, Vec<f32>)> = views
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let c = v.camera.center();
            let mut others: Vec<(f32, &PreparedView)> = views
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, o)| (o.camera.center().distance(c), o))
                .collect();
            others.sort_by(|a, b| a.0.total_cmp(&b.0));
            let near: Vec<&PreparedView> =
                others.into_iter().take(opts.neighbours.max(min_views)).map(|(_, o)| o).collect();
            let reach = c.distance(mid) + radius;
            let (inv_near, inv_far) = (1.0 / (0.1 * reach), 1.0 / (4.0 * reach));
            let steps = opts.depths - 1;
            let inverse = (0..opts.depths).map(|k| inv_near + (inv_far - inv_near) * k as f32 / steps as f32).collect();
            (c, near, inverse)
        })
        .collect();
    let cut = opts.max_std * opts.max_std;
    tasks
        .par_iter()
        .filter_map(|&(i, x, y)| {
            let view = &views[i];
            let (centre, neighbours, inverse) = &setup[i];
            let (costs, dir) = sweep_costs(view, (*centre, neighbours), (x, y), inverse, min_views);
            let (best, &cost) = costs.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
            if cost > cut {
                return None;
            }
            // A flat region matches at every depth: its best is no better than the rest, and its
            // point would land anywhere along the ray (a floater in the other views).
            let mut seen: Vec<f32> = costs.iter().copied().filter(|c| c.is_finite()).collect();
            let half = seen.len() / 2;
            let median = *seen.select_nth_unstable_by(half, f32::total_cmp).1;
            if !(cost < opts.max_cost_ratio * median) {
                return None;
            }
            let p = refine_minimum(&costs, |k| *centre + dir / inverse[k], best);
            Some((cost, p, view.rgb.get_pixel(x as u32, y as u32).0))
        })
        .collect()
}

/// The point at the minimum of a parabola through the cost at `best` and its two neighbours
/// (interpolated between their points, so within half a step of `best`); `best`'s own at the ends.
fn refine_minimum(costs: &[f32], point: impl Fn(usize) -> Vec3, best: usize) -> Vec3 {
    if best == 0 || best + 1 >= costs.len() {
        return point(best);
    }
    let (a, b, c) = (costs[best - 1], costs[best], costs[best + 1]);
    let curve = a - 2.0 * b + c;
    if !(curve.is_finite() && curve > 1e-12) {
        return point(best);
    }
    let t = (0.5 * (a - c) / curve).clamp(-0.5, 0.5);
    // Linear in the point between the hypotheses: they are uniform in inverse depth, so this is
    // approximate by the depth step's curvature, well under the step itself.
    if t >= 0.0 {
        point(best).lerp(point(best + 1), t)
    } else {
        point(best).lerp(point(best - 1), -t)
    }
}
