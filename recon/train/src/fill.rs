//! Fill points for a sparse start: COLMAP's points cover the well-textured
//! middle of a capture, not the floor, the table or the walls around it, so a
//! refine from them alone leaves the background to a few stretched Gaussians
//! (the held-out error on the real capture sits there). These are extra
//! starting points drawn at random in the region the cameras see, kept where
//! the input views agree on their colour (a crude photo-consistency test, no
//! occlusion reasoning: it only has to beat "no Gaussian at all" and leave the
//! rest to refinement), and coloured by the views' mean.

use glam::Vec3;
use rayon::prelude::*;

use ttt_datasets::prepare::PreparedView;
use ttt_datasets::ScenePoint;
use ttt_scene::demo::SplitMix64;
use ttt_scene::GaussianSet;

use crate::init::gaussians_from_points;

/// The SH degree of a refine from sparse points (the CLI's default and the workbench's): on the
/// real capture degree 3 overfit the view-dependent colour of 20 views (2000 steps at 256 px:
/// 18.42 dB held out, degree 1 19.44).
pub const POINTS_SH_DEGREE: u32 = 1;

/// How many fill points to draw and where.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FillOptions {
    /// Points to keep.
    pub count: usize,
    /// Candidates drawn per kept point (the most photo-consistent `count` are kept).
    pub candidates_per_point: usize,
    /// Largest colour spread across views (standard deviation per channel, in [0, 1]) a kept point may have.
    pub max_std: f32,
    /// The sampled box is the bounds of the camera centres and the sparse points, scaled by this about its middle.
    pub box_scale: f32,
    /// Views that must see a candidate for it to be scored.
    pub min_views: usize,
    pub seed: u64,
}

impl Default for FillOptions {
    fn default() -> Self {
        Self { count: 20_000, candidates_per_point: 8, max_std: 0.05, box_scale: 1.5, min_views: 3, seed: 0 }
    }
}

/// Half-width in pixels of the patch compared across views (3x3: one pixel agrees by chance
/// far more often than nine, on flat or two-tone texture).
const PATCH: i64 = 1;

/// A candidate's colour over the views that see it: the mean of its pixel, the variance across
/// views of the patch around it (summed over channels, averaged over the patch) and the view count.
fn observe(p: Vec3, views: &[PreparedView], near: f32) -> Option<([f32; 3], f32, usize)> {
    const SIDE: usize = (2 * PATCH + 1) as usize;
    let (mut sum, mut sq) = ([[0.0f32; 3]; SIDE * SIDE], [0.0f32; SIDE * SIDE]);
    let mut n = 0usize;
    for v in views {
        let c = v.camera.to_camera(p);
        if c.z <= near {
            continue;
        }
        let k = v.camera.intrinsics;
        let (u, w) = (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy);
        let (width, height) = v.rgb.dimensions();
        if !(u >= 0.0 && w >= 0.0 && u < width as f32 && w < height as f32) {
            continue;
        }
        let (u, w) = (u as i64, w as i64);
        for (j, (dy, dx)) in (-PATCH..=PATCH).flat_map(|dy| (-PATCH..=PATCH).map(move |dx| (dy, dx))).enumerate() {
            let x = (u + dx).clamp(0, width as i64 - 1) as u32;
            let y = (w + dy).clamp(0, height as i64 - 1) as u32;
            let px = v.rgb.get_pixel(x, y).0;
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

/// Up to `opts.count` points in the region the `views` see: the most colour-consistent of
/// `count * candidates_per_point` uniform draws, those within `max_std`; empty without views.
pub fn fill_points(views: &[PreparedView], sparse: &[ScenePoint], opts: &FillOptions) -> Vec<ScenePoint> {
    if views.is_empty() || opts.count == 0 {
        return Vec::new();
    }
    let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
    for p in views.iter().map(|v| v.camera.center()).chain(sparse.iter().map(|p| Vec3::from(p.xyz.map(|v| v as f32)))) {
        lo = lo.min(p);
        hi = hi.max(p);
    }
    let (mid, half) = ((lo + hi) * 0.5, (hi - lo) * 0.5 * opts.box_scale.max(1e-3));
    // A flat box (cameras on one level, no points) keeps a tenth of its widest side.
    let half = half.max(Vec3::splat(0.1 * half.max_element()));
    // Nothing closer to a camera than a twentieth of the box's half-side (it would fill one view's frame).
    let near = 0.05 * half.max_element().max(1e-6);
    // At most 16M draws (192 MiB of candidates), whatever count is asked for.
    let total = opts.count.saturating_mul(opts.candidates_per_point.max(1)).min(1 << 24);
    let mut rng = SplitMix64::new(opts.seed ^ 0xF111_9017);
    let unit = |r: &mut SplitMix64| (r.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0;
    let draws: Vec<Vec3> =
        (0..total).map(|_| mid + half * Vec3::new(unit(&mut rng), unit(&mut rng), unit(&mut rng))).collect();
    let cut = 3.0 * opts.max_std * opts.max_std;
    let mut scored: Vec<(f32, Vec3, [f32; 3])> = draws
        .par_iter()
        .filter_map(|&p| {
            let (mean, var, n) = observe(p, views, near)?;
            (n >= opts.min_views.max(1) && var <= cut).then_some((var, p, mean))
        })
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    scored.truncate(opts.count);
    scored
        .into_iter()
        .map(|(_, p, c)| ScenePoint {
            xyz: p.to_array().map(f64::from),
            rgb: c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8),
        })
        .collect()
}

/// Starting Gaussians for a refine from sparse points: the points and their fill
/// (`fill_points` over `views`), as `gaussians_from_points` makes them; with the fill's count.
pub fn filled_start(
    views: &[PreparedView],
    sparse: &[ScenePoint],
    sh_degree: u32,
    opts: &FillOptions,
) -> (GaussianSet, usize) {
    let mut points = fill_points(views, sparse, opts);
    let filled = points.len();
    points.extend_from_slice(sparse);
    (gaussians_from_points(&points, sh_degree), filled)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, Rgb32FImage};
    use ttt_scene::Camera;

    /// The colour of the textured ground plane z = 0 at (x, y): smooth, no two places alike nearby.
    fn ground(x: f32, y: f32) -> [f32; 3] {
        [0.5 + 0.4 * (3.0 * x + 1.0).sin(), 0.5 + 0.4 * (2.3 * y).sin(), 0.5 + 0.4 * (1.7 * (x - y)).sin()]
    }

    /// Views of the plane from a ring of cameras above it, rendered by ray casting.
    fn views() -> Vec<PreparedView> {
        (0..8)
            .map(|i| {
                let a = i as f32 * std::f32::consts::TAU / 8.0;
                let eye = Vec3::new(3.0 * a.cos(), 3.0 * a.sin(), 2.5);
                let camera = Camera::look_at(128, 96, 0.9, eye, Vec3::ZERO, Vec3::Z);
                let rgb = Rgb32FImage::from_fn(128, 96, |c, r| {
                    let (o, d) = camera.ray(r as f32, c as f32);
                    let t = -o.z / d.z;
                    let p = o + t * d;
                    Rgb(if t > 0.0 { ground(p.x, p.y) } else { [1.0; 3] })
                });
                PreparedView { frame: i, image_path: format!("{i}.png").into(), camera, rgb }
            })
            .collect()
    }

    #[test]
    fn fill_points_land_on_the_surface_the_views_agree_on() {
        let views = views();
        let opts = FillOptions { count: 1000, ..FillOptions::default() };
        // One sparse point on the plane; with the cameras' ring the box spans z in [-0.6, 3.1].
        let sparse = [ScenePoint { xyz: [0.0; 3], rgb: [0; 3] }];
        let pts = fill_points(&views, &sparse, &opts);
        assert!(pts.len() > 50, "{} points", pts.len());
        // Uniform draws sit 1.4 off the plane on average; consistent ones hug it, and take its colour.
        let off = pts.iter().map(|p| p.xyz[2].abs()).sum::<f64>() / pts.len() as f64;
        assert!(off < 0.15, "mean height above the plane {off}");
        let near: Vec<_> = pts.iter().filter(|p| p.xyz[2].abs() < 0.02).collect();
        assert!(near.len() > 30, "{} points on the plane", near.len());
        for p in near {
            let want = ground(p.xyz[0] as f32, p.xyz[1] as f32).map(|c| (c * 255.0).round() as u8);
            // Within 0.02 of the plane a view seeing it at 20 degrees looks about 0.06 units beside it.
            let agree = (0..3).all(|a| (want[a] as i32 - p.rgb[a] as i32).abs() <= 30);
            assert!(agree, "point {:?} coloured {:?}, the plane is {want:?}", p.xyz, p.rgb);
        }
    }

    #[test]
    fn no_views_or_no_count_gives_no_points() {
        assert!(fill_points(&[], &[], &FillOptions::default()).is_empty());
        let none = FillOptions { count: 0, ..FillOptions::default() };
        assert!(fill_points(&views(), &[], &none).is_empty());
    }
}
