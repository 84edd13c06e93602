//! Synthetic frames for tests and benchmarks: a textured plane, crops of it (a pan) and
//! warps of it (a camera rotating in place sees its plane through a homography).

use image::{Rgb, Rgb32FImage};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::homography::Homography;

/// Overlapping random rectangles on a gradient, blurred as a lens would (band-limited, so a
/// sub-pixel shift of it is representable): corners everywhere, no two patches alike.
pub fn textured(w: u32, h: u32, seed: u64) -> Rgb32FImage {
    image::imageops::blur(&sharp_texture(w, h, seed), 1.2)
}

fn sharp_texture(w: u32, h: u32, seed: u64) -> Rgb32FImage {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut img = Rgb32FImage::from_fn(w, h, |x, y| {
        let g = 0.3 + 0.4 * (x as f32 / w as f32) * (y as f32 / h as f32);
        Rgb([g, 0.5, 1.0 - g])
    });
    let count = (w * h / 150).max(50);
    for _ in 0..count {
        let (rw, rh) = (rng.random_range(4..28), rng.random_range(4..28));
        let (x0, y0) = (rng.random_range(0..w), rng.random_range(0..h));
        let c = [rng.random::<f32>(), rng.random::<f32>(), rng.random::<f32>()];
        for y in y0..(y0 + rh).min(h) {
            for x in x0..(x0 + rw).min(w) {
                img.put_pixel(x, y, Rgb(c));
            }
        }
    }
    img
}

/// The `w x h` window of `base` at (x, y).
pub fn crop(base: &Rgb32FImage, x: u32, y: u32, w: u32, h: u32) -> Rgb32FImage {
    image::imageops::crop_imm(base, x, y, w, h).to_image()
}

/// A `w x h` frame whose pixel p shows `base` at `to_base(p)` (bilinear), white outside.
pub fn warped(base: &Rgb32FImage, to_base: &Homography, w: u32, h: u32) -> Rgb32FImage {
    let (bw, bh) = base.dimensions();
    Rgb32FImage::from_fn(w, h, |x, y| {
        let Some(s) = to_base.apply([x as f64 + 0.5, y as f64 + 0.5]) else { return Rgb([1.0; 3]) };
        let (fx, fy) = (s[0] - 0.5, s[1] - 0.5);
        if fx < 0.0 || fy < 0.0 || fx >= (bw - 1) as f64 || fy >= (bh - 1) as f64 {
            return Rgb([1.0; 3]);
        }
        let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
        let (tx, ty) = ((fx - x0 as f64) as f32, (fy - y0 as f64) as f32);
        let p = |x, y| base.get_pixel(x, y).0;
        let (a, b, c, d) = (p(x0, y0), p(x0 + 1, y0), p(x0, y0 + 1), p(x0 + 1, y0 + 1));
        Rgb(std::array::from_fn(|k| {
            let top = a[k] + (b[k] - a[k]) * tx;
            top + (c[k] + (d[k] - c[k]) * tx - top) * ty
        }))
    })
}

/// Largest distance between where `a` and `b` send the corners of a `w x h` frame.
pub fn corner_error(a: &Homography, b: &Homography, size: (u32, u32)) -> f64 {
    crate::registration::frame_corners(size)
        .iter()
        .map(|&c| {
            let (Some(p), Some(q)) = (a.apply(c), b.apply(c)) else { return f64::INFINITY };
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max)
}

/// `K R K^-1` for a pinhole of focal `f` centred in a `w x h` frame, turned by `yaw` radians
/// about its vertical axis: where a pixel of the turned view falls in the original view.
pub fn rotation_homography(f: f64, w: u32, h: u32, yaw: f64) -> Homography {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let (c, s) = (yaw.cos(), yaw.sin());
    // K R K^-1 with R the rotation about y, written out.
    let k = [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]];
    let r = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]];
    let kinv = [[1.0 / f, 0.0, -cx / f], [0.0, 1.0 / f, -cy / f], [0.0, 0.0, 1.0]];
    let m = |a: [[f64; 3]; 3], b: [[f64; 3]; 3]| {
        let mut o = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        o
    };
    Homography(m(m(k, r), kinv)).normalized()
}
