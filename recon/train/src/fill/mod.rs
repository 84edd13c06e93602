//! Fill points for a sparse start: COLMAP's points cover the well-textured
//! middle of a capture, not the floor, the table or the walls around it, so a
//! refine from them alone leaves the background to a few stretched Gaussians
//! (the held-out error on the real capture sits there). Two sources of extra
//! starting points, each coloured by the views: volume draws (`volume`),
//! consistent random points in the region the cameras see, and a per-pixel
//! depth sweep (`sweep`: half the points by default on images whose long side
//! is in `SWEEP_SIDES`, none otherwise), which puts textured
//! surfaces at their depth but cannot place flat regions. Crude
//! photo-consistency both, no smoothness and no cross-checking: they only have
//! to beat "no Gaussian at all" and leave the rest to refinement.

mod sweep;
mod volume;

use glam::Vec3;

use ttt_datasets::prepare::PreparedView;
use ttt_datasets::ScenePoint;
use ttt_scene::GaussianSet;

use crate::init::gaussians_from_points;

/// The SH degree of a refine from sparse points (the CLI's default and the workbench's): on the
/// real capture degree 3 overfit the view-dependent colour of 20 views (2000 steps at 256 px:
/// 18.42 dB held out, degree 1 19.44).
pub const POINTS_SH_DEGREE: u32 = 1;

/// The sweep's share of the fill points on images whose long side is in `SWEEP_SIDES`.
pub const SWEEP_SHARE: f32 = 0.5;

/// The long image sides the sweep is used on by default. On the real capture, with the
/// default refine recipe, half the fill from the sweep ended 1000 steps at 256x168 0.42 dB
/// higher over five seeds (20.22 against 19.80 dB, the spread a third); at 96x64 (SH 3, the
/// integration test's setting) it ended 200 steps 1.3 dB lower (the 3x3 patch is too coarse
/// there), and at 512 px (the workbench's 600 steps) level, with 80% more Gaussians to step
/// (docs/benchmarks.md).
pub const SWEEP_SIDES: std::ops::Range<u32> = 256..512;

/// How many fill points to find and how.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FillOptions {
    /// Points to keep, from both sources.
    pub count: usize,
    /// The share of `count` given to the depth sweep (the rest to the volume draws). 0 in
    /// `Default`; `for_images` sets `SWEEP_SHARE` for images whose long side is in `SWEEP_SIDES`.
    pub sweep_share: f32,
    /// Pixels swept per sweep point, on a regular grid over the views (the best-matching are kept).
    pub candidates_per_point: usize,
    /// Largest colour difference (per channel, in [0, 1]) a kept point may have: the sweep's
    /// root mean square patch difference, the volume draws' standard deviation across views.
    pub max_std: f32,
    /// Depth hypotheses per pixel, uniform in inverse depth from a tenth to four times the
    /// distance to the far side of the region the cameras and points span.
    pub depths: usize,
    /// Other views a pixel's patch is compared with: the nearest by camera centre.
    pub neighbours: usize,
    /// The best this many of those that see a hypothesis set its cost (the others may be occluded).
    pub min_views: usize,
    /// A pixel's best cost must be under this fraction of the median over its depths (a
    /// distinct match, not a flat region's).
    pub max_cost_ratio: f32,
}

impl Default for FillOptions {
    fn default() -> Self {
        Self {
            count: 20_000,
            sweep_share: 0.0,
            candidates_per_point: 4,
            max_std: 0.05,
            depths: 128,
            neighbours: 4,
            min_views: 2,
            max_cost_ratio: 0.1,
        }
    }
}

impl FillOptions {
    /// The default fill for refining against `views`: the sweep takes `SWEEP_SHARE` of the
    /// points when their long side is in `SWEEP_SIDES`.
    pub fn for_images(views: &[PreparedView]) -> Self {
        let side = views.first().map_or(0, |v| v.rgb.width().max(v.rgb.height()));
        let sweep_share = if SWEEP_SIDES.contains(&side) { SWEEP_SHARE } else { 0.0 };
        Self { sweep_share, ..Self::default() }
    }
}

/// Scored fill candidates: (cost, lower is better; point; colour in [0, 1]).
type Candidates = Vec<(f32, Vec3, [f32; 3])>;

/// Half-width in pixels of the patch compared across views (3x3: one pixel agrees by chance
/// far more often than nine, on flat or two-tone texture).
const PATCH: i64 = 1;
const SIDE: usize = (2 * PATCH + 1) as usize;

/// A patch's pixels, row by row.
type Patch = [[f32; 3]; SIDE * SIDE];

/// The pixel where `view` sees `p`: `None` unless `p` is more than `near` in front of the camera
/// and inside the image.
fn pixel_of(view: &PreparedView, p: Vec3, near: f32) -> Option<(i64, i64)> {
    let c = view.camera.to_camera(p);
    if c.z <= near {
        return None;
    }
    let k = view.camera.intrinsics;
    let (u, w) = (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy);
    let (width, height) = view.rgb.dimensions();
    (u >= 0.0 && w >= 0.0 && u < width as f32 && w < height as f32).then_some((u as i64, w as i64))
}

/// The patch of `view` around pixel (x, y), edge pixels repeated.
fn patch(view: &PreparedView, x: i64, y: i64) -> Patch {
    let (width, height) = view.rgb.dimensions();
    let mut out = [[0.0f32; 3]; SIDE * SIDE];
    for (j, (dy, dx)) in (-PATCH..=PATCH).flat_map(|dy| (-PATCH..=PATCH).map(move |dx| (dy, dx))).enumerate() {
        let px = (x + dx).clamp(0, width as i64 - 1) as u32;
        let py = (y + dy).clamp(0, height as i64 - 1) as u32;
        out[j] = view.rgb.get_pixel(px, py).0;
    }
    out
}

/// Up to `opts.count` points where the `views` agree: the best of each source's candidates,
/// split by `sweep_share`; empty without views.
pub fn fill_points(views: &[PreparedView], sparse: &[ScenePoint], opts: &FillOptions) -> Vec<ScenePoint> {
    if views.is_empty() || opts.count == 0 {
        return Vec::new();
    }
    let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
    for p in views.iter().map(|v| v.camera.center()).chain(sparse.iter().map(|p| Vec3::from(p.xyz.map(|v| v as f32)))) {
        lo = lo.min(p);
        hi = hi.max(p);
    }
    let in_sweep = (opts.count as f32 * opts.sweep_share.clamp(0.0, 1.0)).round() as usize;
    let in_volume = opts.count - in_sweep;
    let best = |mut c: Candidates, n: usize| {
        c.sort_by(|a, b| a.0.total_cmp(&b.0));
        c.truncate(n);
        c
    };
    let swept = best(sweep::sweep_points(views, (lo, hi), in_sweep, opts), in_sweep);
    let drawn = best(volume::volume_points(views, (lo, hi), in_volume, opts), in_volume);
    swept
        .into_iter()
        .chain(drawn)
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

    /// Views of the plane coloured by `ground` from a ring of cameras above it, rendered by ray casting.
    fn views_of(ground: fn(f32, f32) -> [f32; 3], sky: [f32; 3]) -> Vec<PreparedView> {
        (0..8)
            .map(|i| {
                let a = i as f32 * std::f32::consts::TAU / 8.0;
                let eye = Vec3::new(3.0 * a.cos(), 3.0 * a.sin(), 2.5);
                let camera = Camera::look_at(128, 96, 0.9, eye, Vec3::ZERO, Vec3::Z);
                let rgb = Rgb32FImage::from_fn(128, 96, |c, r| {
                    let (o, d) = camera.ray(r as f32, c as f32);
                    let t = -o.z / d.z;
                    let p = o + t * d;
                    Rgb(if t > 0.0 { ground(p.x, p.y) } else { sky })
                });
                PreparedView { frame: i, image_path: format!("{i}.png").into(), camera, rgb }
            })
            .collect()
    }

    fn views() -> Vec<PreparedView> {
        views_of(ground, [1.0; 3])
    }

    /// Mean height above the plane of `pts`, and those within 0.02 of it, each checked for the plane's colour.
    fn on_the_plane(pts: &[ScenePoint]) -> (f64, usize) {
        let off = pts.iter().map(|p| p.xyz[2].abs()).sum::<f64>() / pts.len().max(1) as f64;
        let near: Vec<_> = pts.iter().filter(|p| p.xyz[2].abs() < 0.02).collect();
        for p in &near {
            let want = ground(p.xyz[0] as f32, p.xyz[1] as f32).map(|c| (c * 255.0).round() as u8);
            // Within 0.02 of the plane a view seeing it at 20 degrees looks about 0.06 units beside it.
            let agree = (0..3).all(|a| (want[a] as i32 - p.rgb[a] as i32).abs() <= 30);
            assert!(agree, "point {:?} coloured {:?}, the plane is {want:?}", p.xyz, p.rgb);
        }
        (off, near.len())
    }

    #[test]
    fn fill_points_land_on_the_surface_the_views_agree_on() {
        let opts = FillOptions { count: 1000, sweep_share: 0.5, ..FillOptions::default() };
        // One sparse point on the plane; with the cameras' ring the box spans z in [-0.6, 3.1].
        let sparse = [ScenePoint { xyz: [0.0; 3], rgb: [0; 3] }];
        let pts = fill_points(&views(), &sparse, &opts);
        assert!(pts.len() > 500, "{} points", pts.len());
        // Uniform draws sit 1.4 off the plane on average; consistent ones hug it, and take its colour.
        let (off, near) = on_the_plane(&pts);
        assert!(off < 0.15, "mean height above the plane {off}");
        assert!(near > 100, "{near} points on the plane");
    }

    #[test]
    fn the_default_sweeps_only_images_of_the_sizes_it_helped_at() {
        let small = views();
        assert_eq!(small[0].rgb.width(), 128);
        assert_eq!(FillOptions::for_images(&small).sweep_share, 0.0);
        assert_eq!(FillOptions::for_images(&[]).sweep_share, 0.0);
        let mut one = small[..1].to_vec();
        let share = |one: &mut Vec<PreparedView>, w, h| {
            one[0].rgb = Rgb32FImage::new(w, h);
            FillOptions::for_images(one).sweep_share
        };
        assert_eq!(share(&mut one, SWEEP_SIDES.start, 100), SWEEP_SHARE);
        assert_eq!(share(&mut one, 100, SWEEP_SIDES.end - 1), SWEEP_SHARE);
        assert_eq!(share(&mut one, 100, SWEEP_SIDES.start - 1), 0.0);
        assert_eq!(share(&mut one, SWEEP_SIDES.end, 300), 0.0);
        // Only the share differs from the volume draws' default.
        let opts = FillOptions::for_images(&one[..0]);
        assert_eq!(opts, FillOptions::default());
        one[0].rgb = Rgb32FImage::new(300, 200);
        assert_eq!(FillOptions::for_images(&one), FillOptions { sweep_share: SWEEP_SHARE, ..FillOptions::default() });
    }

    #[test]
    fn no_views_or_no_count_gives_no_points() {
        assert!(fill_points(&[], &[], &FillOptions::default()).is_empty());
        let none = FillOptions { count: 0, ..FillOptions::default() };
        assert!(fill_points(&views(), &[], &none).is_empty());
    }

    #[test]
    fn flat_regions_get_volume_points_only() {
        // Every depth matches in a world of one colour: the sweep finds no distinct best (its point
        // would float anywhere along the ray), while the volume draws still give it points of that
        // colour. The same sky over the textured plane does give swept points.
        let colour = [0.4, 0.5, 0.6];
        let flat = views_of(|_, _| [0.4, 0.5, 0.6], colour);
        let sparse = [ScenePoint { xyz: [0.0; 3], rgb: [0; 3] }];
        let swept_only = FillOptions { count: 1000, sweep_share: 1.0, ..FillOptions::default() };
        assert!(fill_points(&flat, &sparse, &swept_only).is_empty());
        assert!(fill_points(&views_of(ground, colour), &sparse, &swept_only).len() > 100);
        let pts = fill_points(&flat, &sparse, &FillOptions { count: 1000, sweep_share: 0.5, ..FillOptions::default() });
        assert!(pts.len() > 100, "{} points", pts.len());
        assert!(pts.iter().all(|p| p.rgb == [102, 128, 153]), "{:?}", pts[0].rgb);
    }

    #[test]
    fn swept_points_lie_closer_to_the_surface_than_drawn_ones() {
        let sparse = [ScenePoint { xyz: [0.0; 3], rgb: [0; 3] }];
        let height = |share| {
            let opts = FillOptions { count: 1000, sweep_share: share, ..FillOptions::default() };
            let pts = fill_points(&views(), &sparse, &opts);
            assert!(pts.len() > 100, "{} points with sweep share {share}", pts.len());
            on_the_plane(&pts).0
        };
        let (swept, drawn) = (height(1.0), height(0.0));
        eprintln!("mean height: swept {swept}, drawn {drawn}");
        assert!(swept < 0.03 && swept < 0.5 * drawn, "mean height: swept {swept}, drawn {drawn}");
    }
}
