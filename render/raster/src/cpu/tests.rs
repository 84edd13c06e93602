use glam::Vec3;
use ttt_scene::demo::random_scene;
use ttt_scene::{Camera, GaussianSet};

use super::*;

fn camera() -> Camera {
    Camera::look_at(70, 45, 1.0, Vec3::new(0.5, -1.0, -7.0), Vec3::ZERO, Vec3::NEG_Y)
}

const BG: RenderSettings = RenderSettings { background: [0.2, 0.4, 0.9], sh_degree_cap: 3 };

#[test]
fn no_gaussians_gives_the_background() {
    let img = render(&GaussianSet::empty(0), &camera(), &BG);
    assert!(img.rgb.iter().all(|c| *c == BG.background));
    assert!(img.alpha.iter().all(|a| *a == 0.0));
}

#[test]
fn culled_gaussians_change_nothing() {
    let set = random_scene(300, 2, 1);
    let base = render(&set, &camera(), &BG);
    assert!(base.alpha.iter().any(|a| *a > 0.5), "the test scene must cover pixels");
    let mut more = set.clone();
    let cam = camera();
    let behind = cam.center() - (Vec3::ZERO - cam.center()).normalize() * 2.0;
    let sh = vec![[1.0f32; 3]; more.coeffs_per_channel()];
    for (i, p) in [behind, behind + Vec3::X, Vec3::new(200.0, 0.0, 0.0), Vec3::new(0.0, -150.0, 1.0)].iter().enumerate()
    {
        more.push(p.to_array(), [0.3f32.ln(); 3], [1.0, 0.1 * i as f32, 0.0, 0.0], 5.0, &sh);
    }
    assert_eq!(render(&more, &cam, &BG), base);
}

#[test]
fn output_is_deterministic() {
    let set = random_scene(2000, 3, 2);
    assert_eq!(render(&set, &camera(), &BG), render(&set, &camera(), &BG));
}

#[test]
fn opaque_splat_hides_what_is_behind() {
    let mut set = GaussianSet::empty(0);
    let red = [ttt_scene::sh::rgb_to_sh_dc(1.0), ttt_scene::sh::rgb_to_sh_dc(0.0), ttt_scene::sh::rgb_to_sh_dc(0.0)];
    let green = [red[1], red[0], red[1]];
    // Far green first in the list, near red second: depth order must win.
    set.push([0.0, 0.0, 2.0], [1.0f32.ln(); 3], [1.0, 0.0, 0.0, 0.0], 10.0, &[green]);
    set.push([0.0, 0.0, 0.0], [1.0f32.ln(); 3], [1.0, 0.0, 0.0, 0.0], 10.0, &[red]);
    let img = render(&set, &camera(), &BG);
    let centre = img.rgb[(22 * 70 + 35) as usize];
    assert!(centre[0] > 0.99 && centre[1] < 0.01, "{centre:?}");
    let d = img.depth[(22 * 70 + 35) as usize];
    assert!((d - 7.0).abs() < 0.2, "expected depth {d}");
}

#[test]
fn splats_reach_3_33_sigma_per_axis_as_in_gsplat_1_5_3() {
    // A round splat of sigma 10 px at full opacity: the pixel column 31.5 px left of its
    // centre (3.15 sigma, alpha 0.007 > 1/255) lies in tile 5, which a 3-sigma circle
    // (radius 31 from x = 127) never bins; the 3.33-sigma box (34) does.
    let k = ttt_scene::camera::Intrinsics { fx: 100.0, fy: 100.0, cx: 128.0, cy: 128.0 };
    let cam = Camera::new(256, 256, k, glam::Mat4::IDENTITY);
    let mut set = GaussianSet::empty(0);
    let white = [ttt_scene::sh::rgb_to_sh_dc(1.0); 3];
    set.push([-0.1, 0.0, 10.0], [0.0; 3], [1.0, 0.0, 0.0, 0.0], 12.0, &[white]);
    let img = render(&set, &cam, &BG);
    let alpha = |x: usize| img.alpha[128 * 256 + x];
    assert!(alpha(95) > 0.006 && alpha(95) < 0.008, "pixel at 3.15 sigma: {}", alpha(95));
    // Beyond 3.33 sigma alpha < 1/255: not drawn.
    assert_eq!(alpha(127 - 34), 0.0);
    // Centred 32 px left of the image (a long lens keeps it nearly round): off-screen by
    // its 3-sigma circle (31 px), inside by its 3.33-sigma box (34 px): still drawn.
    let k = ttt_scene::camera::Intrinsics { fx: 1000.0, fy: 1000.0, cx: 128.0, cy: 128.0 };
    let cam = Camera::new(256, 256, k, glam::Mat4::IDENTITY);
    let mut edge = GaussianSet::empty(0);
    edge.push([-16.0, 0.0, 100.0], [0.0; 3], [1.0, 0.0, 0.0, 0.0], 12.0, &[white]);
    let px = super::project_gaussians(&edge, &cam, 3);
    let s = px[0].expect("the 3.33-sigma box reaches into the image");
    assert!((s.mean[0] + 32.0).abs() < 1e-3 && s.radius == [34.0, 34.0], "{s:?}");
    assert!(render(&edge, &cam, &BG).alpha[128 * 256] > 0.005);
}

/// gsplat's classic per-pixel loop, written plainly: every pixel walks its tile's whole
/// depth-sorted list with no box and no level cut.
fn per_pixel_reference(splats: &[Option<ProjectedSplat>], width: u32, height: u32, bg: [f32; 3]) -> Vec<[f32; 3]> {
    use crate::consts::{ALPHA_MAX, ALPHA_MIN, TILE, T_MIN};
    let bins = raster::TileBins::new(splats, width, height);
    let mut out = vec![[0.0f32; 3]; (width * height) as usize];
    for y in 0..height {
        for x in 0..width {
            let t = ((y / TILE) * bins.tiles_x + x / TILE) as usize;
            let (mut tr, mut c) = (1.0f32, [0.0f32; 3]);
            for s in bins.list(t).filter_map(|i| splats[i]) {
                let (dx, dy) = (s.mean[0] - (x as f32 + 0.5), s.mean[1] - (y as f32 + 0.5));
                let sigma = 0.5 * (s.conic[0] * dx * dx + s.conic[2] * dy * dy) + s.conic[1] * dx * dy;
                let alpha = ALPHA_MAX.min(s.opacity * (-sigma).exp());
                if sigma < 0.0 || alpha < ALPHA_MIN {
                    continue;
                }
                let next = tr * (1.0 - alpha);
                if next <= T_MIN {
                    break;
                }
                let vis = alpha * tr;
                for ch in 0..3 {
                    c[ch] += s.color[ch] * vis;
                }
                tr = next;
            }
            out[(y * width + x) as usize] = [0, 1, 2].map(|ch| c[ch] + tr * bg[ch]);
        }
    }
    out
}

#[test]
fn the_tile_walk_is_gsplats_per_pixel_loop_bit_for_bit() {
    // Thin, fat, rotated, faint and opaque splats: every cut the walk makes (the alpha box,
    // the level before the exponential) must skip only pixels the plain
    // loop skips.
    let mut r = ttt_scene::demo::SplitMix64::new(21);
    let mut u = |lo: f32, hi: f32| lo + (hi - lo) * ((r.next_u64() >> 40) as f32 / (1u64 << 24) as f32);
    let mut set = GaussianSet::empty(1);
    for _ in 0..500 {
        let mean = [u(-3.0, 3.0), u(-2.0, 2.0), u(-2.0, 2.0)];
        let ls = [u(-4.5, -0.5), u(-4.5, -0.5), u(-4.5, -1.0)];
        let q = [u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0)];
        let sh: Vec<[f32; 3]> = (0..4).map(|_| [u(-0.8, 0.8), u(-0.8, 0.8), u(-0.8, 0.8)]).collect();
        set.push(mean, ls, q, u(-5.0, 6.0), &sh);
    }
    let cam = camera();
    let splats = project_gaussians(&set, &cam, 3);
    let img = rasterize(&splats, cam.width, cam.height, BG.background);
    assert!(img.alpha.iter().filter(|a| **a > 0.9).count() > 200, "the scene must cover pixels");
    let want = per_pixel_reference(&splats, cam.width, cam.height, BG.background);
    let differ: Vec<usize> = (0..want.len()).filter(|&p| img.rgb[p] != want[p]).collect();
    assert!(
        differ.is_empty(),
        "{} pixels differ, first {:?}: {:?} vs {:?}",
        differ.len(),
        differ.first(),
        differ.first().map(|&p| img.rgb[p]),
        differ.first().map(|&p| want[p])
    );
}
