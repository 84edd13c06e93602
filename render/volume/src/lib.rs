//! Volume rendering of a [`TriplaneField`] on the CPU: for each pixel's ray,
//! the segment inside the field's box, `samples` points along it (the
//! midpoints of equal steps when evaluating, one uniform point in each step
//! when training with a seed), then, for a field with a shell, `shell_samples`
//! more beyond the box (see [`shell_ts`]), density and colour from the field,
//! and front-to-back alpha compositing over the background:
//!
//! ```text
//! alpha_i = 1 - exp(-sigma_i delta_i),  T_i = prod_{j<i} (1 - alpha_j),
//! C = sum_i T_i alpha_i c_i + T_N background
//! ```
//!
//! [`backward`] is its exact gradient (checked against finite differences),
//! [`RenderFieldOp`] the candle op that training and refinement use.
//! Multithreaded over image rows with rayon.

pub mod mesh;
pub mod occupancy;
pub mod op;

use glam::Vec3;
use rayon::prelude::*;
use ttt_scene::camera::Camera;
use ttt_scene::demo::SplitMix64;
use ttt_scene::triplane::{PointCache, TriplaneField};

pub use mesh::{extract_mesh, MeshSettings};
pub use occupancy::Occupancy;
pub use op::{render_packed, RenderFieldOp};

/// How rays are sampled and what is behind the field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VolumeSettings {
    /// Points per ray inside the box.
    pub samples: usize,
    /// Points per ray in the contracted shell beyond the box (fields with a shell only).
    pub shell_samples: usize,
    /// Stratified sampling with this seed (training); `None`: fixed midpoints (evaluation).
    pub stratified: Option<u64>,
    pub background: [f32; 3],
    /// A ray stops once its transmittance falls below this (0: every sample, exact). What a
    /// stopped ray leaves out is at most this much of one colour channel, so the viewport's
    /// 1e-3 is below one 8-bit step; training and the backward always march every sample.
    pub stop_below: f32,
}

impl VolumeSettings {
    /// 64 fixed samples in the box and 32 in the shell, on white (the Gaussian path's background).
    pub const WHITE: VolumeSettings =
        VolumeSettings { samples: 64, shell_samples: 32, stratified: None, background: [1.0; 3], stop_below: 0.0 };
    /// What the viewport draws: [`VolumeSettings::WHITE`] with rays stopped below 1e-3 transmittance.
    pub const VIEWPORT: VolumeSettings = VolumeSettings { stop_below: 1e-3, ..VolumeSettings::WHITE };
}

/// Where a ray `o + t d` enters and leaves the box `[-e, e]^3` (t >= 0), if it meets it.
pub fn box_span(o: Vec3, d: Vec3, e: f32) -> Option<(f32, f32)> {
    let inv = d.recip();
    let t0 = (Vec3::splat(-e) - o) * inv;
    let t1 = (Vec3::splat(e) - o) * inv;
    let (near, far) = (t0.min(t1).max_element().max(0.0), t0.max(t1).min_element());
    (far > near).then_some((near, far))
}

pub use ttt_scene::triplane::SHELL_REACH;

/// Distance along a ray at shell parameter `u` (module note of [`shell_ts`]).
#[inline]
pub fn shell_t(start: f32, extent: f32, u: f32) -> f32 {
    start + extent * u / (1.0 - u)
}

/// The shell's bins along one ray: `n` equal steps of `u` in `[0, SHELL_REACH]` mapped by
/// `t = start + e u / (1 - u)` (`e` the box half-side), so samples thin out with distance
/// as the contraction does (about uniform in disparity far away). The shell starts where
/// the ray leaves the box, or at the camera when the ray misses it; a camera outside the box
/// skips the shell in front of the box (approximate: the viewport only, the data's cameras
/// sit in the box). Each bin's sample is its midpoint, or uniform in `u` within it with `rng`.
pub fn shell_ts(
    start: f32,
    extent: f32,
    n: usize,
    mut rng: Option<&mut SplitMix64>,
    ts: &mut Vec<f32>,
    deltas: &mut Vec<f32>,
) {
    let du = SHELL_REACH / n.max(1) as f32;
    for i in 0..n {
        let jitter = rng.as_mut().map_or(0.5, |r| r.uniform());
        let (u0, u1) = (i as f32 * du, (i + 1) as f32 * du);
        ts.push(shell_t(start, extent, u0 + jitter * du));
        deltas.push(shell_t(start, extent, u1) - shell_t(start, extent, u0));
    }
}

/// The sample distances along one ray and their step lengths: the box's then the shell's.
fn sample_ts(
    field: &TriplaneField,
    o: Vec3,
    d: Vec3,
    settings: &VolumeSettings,
    pixel: usize,
    ts: &mut Vec<f32>,
    deltas: &mut Vec<f32>,
) {
    ts.clear();
    deltas.clear();
    let mut rng = settings.stratified.map(|seed| SplitMix64::new(seed ^ (pixel as u64).wrapping_mul(0x9E37_79B9)));
    let span = box_span(o, d, field.extent);
    if let Some(span) = span {
        let n = settings.samples.max(1);
        let step = (span.1 - span.0) / n as f32;
        for i in 0..n {
            let jitter = rng.as_mut().map_or(0.5, |r| r.uniform());
            ts.push(span.0 + (i as f32 + jitter) * step);
            deltas.push(step);
        }
    }
    if field.shell > 0.0 && settings.shell_samples > 0 {
        let start = span.map_or(0.0, |s| s.1);
        shell_ts(start, field.extent, settings.shell_samples, rng.as_mut(), ts, deltas);
    }
}

/// What one thread reuses from ray to ray.
#[derive(Default)]
struct RayScratch {
    ts: Vec<f32>,
    deltas: Vec<f32>,
    /// Transmittance before each sample (the backward's).
    trans: Vec<f32>,
    point: PointCache,
    /// Per sample: its cache, density and colour (the backward's).
    samples: Vec<(PointCache, f32, [f32; 3])>,
    grad: Vec<f32>,
}

/// One ray's colour and sample count; with `keep`, every sample's values stay in `scratch.samples`.
fn march(
    field: &TriplaneField,
    w1t: &[f32],
    o: Vec3,
    d: Vec3,
    pixel: usize,
    settings: &VolumeSettings,
    scratch: &mut RayScratch,
    keep: bool,
    occupancy: Option<&Occupancy>,
) -> ([f32; 3], usize) {
    let bg = settings.background;
    sample_ts(field, o, d, settings, pixel, &mut scratch.ts, &mut scratch.deltas);
    let (mut rgb, mut t) = ([0f32; 3], 1f32);
    for i in 0..scratch.ts.len() {
        let p = o + d * scratch.ts[i];
        if occupancy.is_some_and(|occ| !occ.occupied(p)) {
            continue;
        }
        let sample = if keep {
            if scratch.samples.len() <= i {
                scratch.samples.push(Default::default());
            }
            let s = field.query_with(w1t, p, &mut scratch.samples[i].0);
            (scratch.samples[i].1, scratch.samples[i].2) = (s.sigma, s.rgb);
            s
        } else {
            field.query_with(w1t, p, &mut scratch.point)
        };
        let alpha = 1.0 - (-sample.sigma * scratch.deltas[i]).exp();
        for k in 0..3 {
            rgb[k] += t * alpha * sample.rgb[k];
        }
        t *= 1.0 - alpha;
        // The backward (`keep`) needs every sample; a render may stop where the rest cannot show.
        if !keep && t < settings.stop_below {
            break;
        }
    }
    for k in 0..3 {
        rgb[k] += t * bg[k];
    }
    (rgb, scratch.ts.len())
}

/// Renders `field` from `camera`: row-major RGB, one value per pixel.
pub fn render(field: &TriplaneField, camera: &Camera, settings: &VolumeSettings) -> Vec<[f32; 3]> {
    render_pixels(field, camera, settings, &all_pixels(camera))
}

/// The gradient of `sum(d_rgb . render(field))` with respect to the packed field.
pub fn backward(field: &TriplaneField, camera: &Camera, settings: &VolumeSettings, d_rgb: &[[f32; 3]]) -> Vec<f32> {
    backward_pixels(field, camera, settings, &all_pixels(camera), d_rgb)
}

/// Every pixel index of `camera`'s image, row-major.
fn all_pixels(camera: &Camera) -> Vec<u32> {
    (0..camera.width * camera.height).collect()
}

/// Renders only `pixels` (row-major indices) of `camera`'s image: one RGB each, in order
/// (training on a random subset of rays, as NeRFs are trained).
pub fn render_pixels(
    field: &TriplaneField,
    camera: &Camera,
    settings: &VolumeSettings,
    pixels: &[u32],
) -> Vec<[f32; 3]> {
    render_pixels_skipping(field, camera, settings, pixels, None)
}

/// What the viewport draws: the whole image with rays stopped as `settings` say and, with
/// `occupancy`, empty space skipped (approximate: see [`occupancy`]).
pub fn render_viewport(
    field: &TriplaneField,
    camera: &Camera,
    settings: &VolumeSettings,
    occupancy: Option<&Occupancy>,
) -> Vec<[f32; 3]> {
    render_pixels_skipping(field, camera, settings, &all_pixels(camera), occupancy)
}

fn render_pixels_skipping(
    field: &TriplaneField,
    camera: &Camera,
    settings: &VolumeSettings,
    pixels: &[u32],
    occupancy: Option<&Occupancy>,
) -> Vec<[f32; 3]> {
    let w = camera.width as usize;
    let w1t = field.w1_by_channel();
    let mut out = vec![[0f32; 3]; pixels.len()];
    out.par_chunks_mut(256).zip(pixels.par_chunks(256)).for_each_init(RayScratch::default, |scratch, (dst, src)| {
        for (px, &p) in dst.iter_mut().zip(src) {
            let p = p as usize;
            let (o, d) = camera.ray((p / w) as f32, (p % w) as f32);
            *px = march(field, &w1t, o, d, p, settings, scratch, false, occupancy).0;
        }
    });
    out
}

/// The gradient of `sum(d_rgb . render_pixels(field, .., pixels))` for the packed field.
pub fn backward_pixels(
    field: &TriplaneField,
    camera: &Camera,
    settings: &VolumeSettings,
    pixels: &[u32],
    d_rgb: &[[f32; 3]],
) -> Vec<f32> {
    let w = camera.width as usize;
    // The gradient's length, without building the packed vector itself.
    let len = TriplaneField::packed_len(field.resolution, field.channels, field.mlp.hidden);
    let w1t = field.w1_by_channel();
    pixels
        .par_chunks(256)
        .zip(d_rgb.par_chunks(256))
        .fold(
            || (vec![0f32; len], RayScratch::default()),
            |(mut grads, mut scratch), (src, gs)| {
                for (&p, &g) in src.iter().zip(gs) {
                    if g == [0.0; 3] {
                        continue;
                    }
                    let p = p as usize;
                    let (o, d) = camera.ray((p / w) as f32, (p % w) as f32);
                    let (_, n) = march(field, &w1t, o, d, p, settings, &mut scratch, true, None);
                    ray_backward(field, &mut scratch, n, g, settings.background, &mut grads);
                }
                (grads, scratch)
            },
        )
        .map(|(g, _)| g)
        .reduce(
            || vec![0f32; len],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            },
        )
}

/// One ray's backward over its first `n` kept samples: with `S_i = sum_{j>i} T_j alpha_j c_j
/// + T_N bg` (what lies behind sample i), `dC/dc_i = T_i alpha_i` and
/// `dC/dsigma_i = delta_i (T_{i+1} c_i - S_i)`.
fn ray_backward(
    field: &TriplaneField,
    scratch: &mut RayScratch,
    n: usize,
    g: [f32; 3],
    bg: [f32; 3],
    grads: &mut [f32],
) {
    let samples = &scratch.samples[..n];
    let deltas = &scratch.deltas[..n];
    let trans = &mut scratch.trans;
    trans.clear();
    let mut t = 1f32;
    for ((_, sigma, _), delta) in samples.iter().zip(deltas) {
        trans.push(t);
        t *= (-sigma * delta).exp();
    }
    trans.push(t);
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let mut behind = dot(g, bg) * trans[n];
    for i in (0..n).rev() {
        let (cache, sigma, rgb) = &samples[i];
        let delta = deltas[i];
        let alpha = 1.0 - (-sigma * delta).exp();
        let w = trans[i] * alpha;
        let gc = dot(g, *rgb);
        let d_sigma = delta * (trans[i + 1] * gc - behind);
        field.backward_with(cache, d_sigma, [g[0] * w, g[1] * w, g[2] * w], grads, &mut scratch.grad);
        behind += w * gc;
    }
}

#[cfg(test)]
mod tests;
