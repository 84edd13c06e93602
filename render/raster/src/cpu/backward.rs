//! The backward pass of the CPU rasterizer: gradients of a loss with respect
//! to every Gaussian parameter, given the loss gradient of each output pixel.
//!
//! Two stages, the reverse of the forward:
//! 1. compositing (per pixel, back to front): gradients of each splat's 2D
//!    mean, conic, opacity and colour;
//! 2. projection (per Gaussian): through the conic inverse, the EWA Jacobian
//!    (with the frustum clamp), the covariance `R S S^T R^T`, the quaternion
//!    normalisation, the sigmoid, and the SH evaluation including its view
//!    direction. These are the exact derivatives of the forward code; where
//!    the forward clamps (alpha at 0.999, colour at 0, the Jacobian's frustum
//!    limits) the gradient through the clamped value is zero.

use glam::{Mat3, Vec3};
use rayon::prelude::*;
use ttt_scene::sh::{sh_basis, sh_basis_grad, sh_coeff_count};
use ttt_scene::{Camera, GaussianSet};

use super::project::{camera_jacobian, covariance_parts, ProjectedSplat};
use super::raster::{rasterize_kept, Composited, TileBins, TileWalk};
use crate::consts::{ALPHA_MAX, EPS_2D, TILE};
use crate::{Image, RenderSettings};

/// Gradient of the loss with respect to one projected splat.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SplatGrad {
    pub mean: [f32; 2],
    pub conic: [f32; 3],
    pub opacity: f32,
    pub color: [f32; 3],
}

/// Renders like `cpu::render` and, given dL/d(rgb) per pixel (row-major, like
/// `Image::rgb`), returns the image and dL/d(parameters) laid out as a
/// `GaussianSet` (means, log-scales, raw quaternions, opacity logits, SH).
pub fn render_backward(
    set: &GaussianSet,
    camera: &Camera,
    settings: &RenderSettings,
    d_rgb: &[[f32; 3]],
) -> (Image, GaussianSet) {
    let (image, record) = render_recorded(set, camera, settings);
    (image, record.gradients_and_screen(set, d_rgb).0)
}

/// What a forward keeps so its backward neither projects, bins nor walks the tiles again:
/// the projected splats and every tile's contributions (see [`render_recorded`]).
pub struct ForwardRecord {
    camera: Camera,
    settings: RenderSettings,
    splats: Vec<Option<ProjectedSplat>>,
    /// `None` when the walk was too large to keep (the backward walks again).
    composited: Option<Composited>,
}

/// Renders like `cpu::render` and keeps the forward for [`ForwardRecord::gradients_and_screen`].
pub fn render_recorded(set: &GaussianSet, camera: &Camera, settings: &RenderSettings) -> (Image, ForwardRecord) {
    let _span =
        tracing::debug_span!("render_recorded", gaussians = set.len(), w = camera.width, h = camera.height).entered();
    let splats = super::project_gaussians(set, camera, settings.sh_degree_cap);
    let (image, composited) = rasterize_kept(&splats, camera.width, camera.height, settings.background);
    (image, ForwardRecord { camera: *camera, settings: *settings, splats, composited })
}

impl ForwardRecord {
    /// [`gradients_and_screen`] for the forward this record kept; `set` must be the set it rendered.
    pub fn gradients_and_screen(&self, set: &GaussianSet, d_rgb: &[[f32; 3]]) -> (GaussianSet, Vec<Option<f32>>) {
        assert_eq!(set.len(), self.splats.len(), "the set the forward rendered");
        let _span = tracing::debug_span!("render_backward", gaussians = set.len()).entered();
        let (camera, settings) = (&self.camera, &self.settings);
        let (w, h, bg) = (camera.width, camera.height, settings.background);
        let splat_grads = match &self.composited {
            Some(c) => composite_backward(&self.splats, &c.bins, Some(&c.tiles), w, h, bg, d_rgb),
            None => rasterize_backward(&self.splats, w, h, bg, d_rgb),
        };
        let screen = screen_gradients(&self.splats, &splat_grads, camera);
        (project_backward(set, camera, settings.sh_degree_cap, &self.splats, &splat_grads), screen)
    }
}

/// Per Gaussian, |dL/d(projected mean)| in NDC units (`None` where not seen).
fn screen_gradients(splats: &[Option<ProjectedSplat>], g: &[SplatGrad], camera: &Camera) -> Vec<Option<f32>> {
    let (hw, hh) = (0.5 * camera.width as f32, 0.5 * camera.height as f32);
    splats.iter().zip(g).map(|(s, g)| s.map(|_| (g.mean[0] * hw).hypot(g.mean[1] * hh))).collect()
}

/// dL/d(parameters) only (the backward of a forward already done).
pub fn gradients(set: &GaussianSet, camera: &Camera, settings: &RenderSettings, d_rgb: &[[f32; 3]]) -> GaussianSet {
    gradients_and_screen(set, camera, settings, d_rgb).0
}

/// `gradients`, and per Gaussian the norm of dL/d(projected mean) in NDC units
/// (pixels times half the image size, the quantity 3DGS densifies by), `None`
/// for Gaussians this camera does not see.
pub fn gradients_and_screen(
    set: &GaussianSet,
    camera: &Camera,
    settings: &RenderSettings,
    d_rgb: &[[f32; 3]],
) -> (GaussianSet, Vec<Option<f32>>) {
    let splats = super::project_gaussians(set, camera, settings.sh_degree_cap);
    let splat_grads = rasterize_backward(&splats, camera.width, camera.height, settings.background, d_rgb);
    let screen = screen_gradients(&splats, &splat_grads, camera);
    (project_backward(set, camera, settings.sh_degree_cap, &splats, &splat_grads), screen)
}

/// Stage 1: per-splat gradients from per-pixel RGB gradients.
pub fn rasterize_backward(
    splats: &[Option<ProjectedSplat>],
    width: u32,
    height: u32,
    background: [f32; 3],
    d_rgb: &[[f32; 3]],
) -> Vec<SplatGrad> {
    let bins = TileBins::new(splats, width, height);
    composite_backward(splats, &bins, None, width, height, background, d_rgb)
}

/// Stage 1 over `bins`, from the forward's kept walks when there are some (otherwise
/// each tile is walked again).
fn composite_backward(
    splats: &[Option<ProjectedSplat>],
    bins: &TileBins,
    kept: Option<&[TileWalk]>,
    width: u32,
    height: u32,
    background: [f32; 3],
    d_rgb: &[[f32; 3]],
) -> Vec<SplatGrad> {
    assert_eq!(d_rgb.len(), (width * height) as usize, "one gradient per pixel");
    let per_tile: Vec<Vec<SplatGrad>> = (0..bins.n_tiles())
        .into_par_iter()
        .map(|t| {
            let walked;
            let walk = match kept {
                Some(tiles) => &tiles[t],
                None => {
                    let list = bins.list(t).filter_map(|i| splats[i]).collect();
                    walked = TileWalk::of(list, bins, t, width, height);
                    &walked
                }
            };
            tile_backward(walk, bins.origin(t), width, height, background, d_rgb)
        })
        .collect();
    // Each splat's tiles summed in tile order, a range of splats per task (every task reads
    // all tiles' bins and keeps its own splats). Binned splats are all projected ones
    // (culled splats have no tiles), so a tile's gradients are indexed like its bin.
    let mut out = vec![SplatGrad::default(); splats.len()];
    let chunk = splats.len().div_ceil(rayon::current_num_threads()).max(1);
    out.par_chunks_mut(chunk).enumerate().for_each(|(k, part)| {
        let range = k * chunk..k * chunk + part.len();
        for (t, grads) in per_tile.iter().enumerate() {
            for (i, g) in bins.list(t).zip(grads) {
                if !range.contains(&i) {
                    continue;
                }
                let o = &mut part[i - range.start];
                o.mean = [o.mean[0] + g.mean[0], o.mean[1] + g.mean[1]];
                o.conic = [0, 1, 2].map(|k| o.conic[k] + g.conic[k]);
                o.opacity += g.opacity;
                o.color = [0, 1, 2].map(|k| o.color[k] + g.color[k]);
            }
        }
    });
    out
}

/// One tile's per-splat gradients (indexed like its list) from its forward walk.
fn tile_backward(
    walk: &TileWalk,
    (ox, oy): (u32, u32),
    width: u32,
    height: u32,
    background: [f32; 3],
    d_rgb: &[[f32; 3]],
) -> Vec<SplatGrad> {
    let tile = TILE as usize;
    let (list, c) = (&walk.list, &walk.contribs);
    let mut g = vec![SplatGrad::default(); list.len()];
    // The transmittance before each contribution, with the forward's own products.
    let mut running = [1.0f32; (TILE * TILE) as usize];
    let trs: Vec<f32> = c
        .pixel
        .iter()
        .zip(&c.alpha)
        .map(|(&l, &alpha)| {
            let tr = running[l as usize];
            running[l as usize] = tr * (1.0 - alpha);
            tr
        })
        .collect();
    // S_i = sum_{j > i} c_j a_j T_j + T_N bg, per pixel, built back to front: the walk's
    // contributions read in reverse give each pixel its splats back to front.
    let mut suffix: Vec<[f32; 3]> = walk.t_final.iter().map(|t| background.map(|b| b * t)).collect();
    let dpixels: Vec<[f32; 3]> = (0..tile * tile)
        .map(|l| {
            let (px, py) = (ox + (l % tile) as u32, oy + (l / tile) as u32);
            if px < width && py < height {
                d_rgb[(py * width + px) as usize]
            } else {
                [0.0; 3]
            }
        })
        .collect();
    for n in (0..c.len()).rev() {
        let (l, si, alpha, tr) = (c.pixel[n] as usize, c.splat[n], c.alpha[n], trs[n]);
        let (px, py) = (ox + (l % tile) as u32, oy + (l / tile) as u32);
        let dpix = dpixels[l];
        let s = &list[si as usize];
        let gs = &mut g[si as usize];
        let suffix = &mut suffix[l];
        let mut d_alpha = 0.0;
        // One division for the three channels' S_i / (1 - alpha).
        let (vis_t, inv_rest) = (alpha * tr, 1.0 / (1.0 - alpha));
        for ch in 0..3 {
            gs.color[ch] += vis_t * dpix[ch];
            d_alpha += dpix[ch] * (s.color[ch] * tr - suffix[ch] * inv_rest);
            suffix[ch] += s.color[ch] * vis_t;
        }
        // alpha = min(0.999, opacity * vis): at the clamp no gradient flows through it,
        // below it vis is alpha / opacity (to a rounding), which saves the exp.
        if alpha >= ALPHA_MAX {
            continue;
        }
        let vis = alpha / s.opacity;
        let dx = s.mean[0] - (px as f32 + 0.5);
        let dy = s.mean[1] - (py as f32 + 0.5);
        gs.opacity += d_alpha * vis;
        let d_sigma = -d_alpha * alpha;
        gs.conic[0] += d_sigma * 0.5 * dx * dx;
        gs.conic[1] += d_sigma * dx * dy;
        gs.conic[2] += d_sigma * 0.5 * dy * dy;
        gs.mean[0] += d_sigma * (s.conic[0] * dx + s.conic[1] * dy);
        gs.mean[1] += d_sigma * (s.conic[2] * dy + s.conic[1] * dx);
    }
    g
}

fn outer(a: Vec3, b: Vec3) -> Mat3 {
    Mat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// Stage 2: per-Gaussian parameter gradients from per-splat gradients.
pub fn project_backward(
    set: &GaussianSet,
    camera: &Camera,
    sh_degree_cap: u32,
    splats: &[Option<ProjectedSplat>],
    g: &[SplatGrad],
) -> GaussianSet {
    const CHUNK: usize = 512;
    let (n, k) = (set.len(), set.coeffs_per_channel());
    let degree = set.sh_degree.min(sh_degree_cap);
    let w = camera.rotation();
    let center = camera.center();
    let mut out = GaussianSet {
        means: vec![[0.0; 3]; n],
        log_scales: vec![[0.0; 3]; n],
        rotations: vec![[0.0; 4]; n],
        opacity_logits: vec![0.0; n],
        sh: vec![[0.0; 3]; n * k],
        sh_degree: set.sh_degree,
    };
    // Written in place, a chunk of Gaussians per task; unseen Gaussians and those
    // no pixel reached keep their zeros.
    out.means
        .par_chunks_mut(CHUNK)
        .zip(out.log_scales.par_chunks_mut(CHUNK))
        .zip(out.rotations.par_chunks_mut(CHUNK))
        .zip(out.opacity_logits.par_chunks_mut(CHUNK))
        .zip(out.sh.par_chunks_mut(CHUNK * k.max(1)))
        .enumerate()
        .for_each(|(c, ((((means, scales), quats), logits), sh))| {
            for j in 0..means.len() {
                let i = c * CHUNK + j;
                let (Some(splat), grad) = (&splats[i], &g[i]) else { continue };
                if *grad == SplatGrad::default() {
                    continue;
                }
                let d = gaussian_backward(set, i, camera, w, center, degree, splat, grad, &mut sh[j * k..(j + 1) * k]);
                (means[j], scales[j], quats[j], logits[j]) = d;
            }
        });
    out
}

/// One Gaussian's gradients (mean, log-scale, raw quaternion, opacity logit); its SH
/// gradient goes to `d_sh`.
fn gaussian_backward(
    set: &GaussianSet,
    i: usize,
    camera: &Camera,
    w: Mat3,
    center: Vec3,
    degree: u32,
    splat: &ProjectedSplat,
    g: &SplatGrad,
    d_sh: &mut [[f32; 3]],
) -> ([f32; 3], [f32; 3], [f32; 4], f32) {
    let kf = camera.intrinsics;
    let mean = Vec3::from(set.means[i]);
    let p = camera.to_camera(mean);
    let (rot, scale, cov3) = covariance_parts(set.rotation(i), set.scale(i));
    let cov_cam = w * cov3 * w.transpose();
    let jac = camera_jacobian(p, camera);
    let (j0, j1) = (jac.rows[0], jac.rows[1]);
    let (s0, s1) = (cov_cam * j0, cov_cam * j1);
    let a = j0.dot(s0) + EPS_2D;
    let b = j0.dot(s1);
    let c = j1.dot(s1) + EPS_2D;
    let det = a * c - b * b;
    let det2 = det * det;

    // Conic (A, B, C) = (c, -b, a) / det  ->  2D covariance (a, b, c).
    let [g_a, g_b, g_c] = g.conic;
    let d_a = g_a * (-c * c / det2) + g_b * (b * c / det2) + g_c * (-b * b / det2);
    let d_b = g_a * (2.0 * b * c / det2) + g_b * (-1.0 / det - 2.0 * b * b / det2) + g_c * (2.0 * a * b / det2);
    let d_c = g_a * (-b * b / det2) + g_b * (a * b / det2) + g_c * (-a * a / det2);

    // cov2 = J Sigma_c J^T.
    let g_cov_cam = outer(j0, j0) * d_a + outer(j0, j1) * d_b + outer(j1, j1) * d_c;
    let d_j0 = s0 * (2.0 * d_a) + s1 * d_b;
    let d_j1 = s0 * d_b + s1 * (2.0 * d_c);

    // J(p) and the 2D mean -> camera-space point.
    let z = p.z;
    let (fx, fy) = (kf.fx, kf.fy);
    let (tx, ty) = (jac.t[0], jac.t[1]);
    let mut dp = Vec3::ZERO;
    dp.z += d_j0.x * (-fx / (z * z)) + d_j0.z * (2.0 * fx * tx / (z * z * z));
    dp.z += d_j1.y * (-fy / (z * z)) + d_j1.z * (2.0 * fy * ty / (z * z * z));
    let d_tx = d_j0.z * (-fx / (z * z));
    let d_ty = d_j1.z * (-fy / (z * z));
    if jac.clamped[0] {
        dp.z += d_tx * tx / z;
    } else {
        dp.x += d_tx;
    }
    if jac.clamped[1] {
        dp.z += d_ty * ty / z;
    } else {
        dp.y += d_ty;
    }
    dp.x += g.mean[0] * fx / z;
    dp.z += g.mean[0] * (-fx * p.x / (z * z));
    dp.y += g.mean[1] * fy / z;
    dp.z += g.mean[1] * (-fy * p.y / (z * z));
    let mut d_mean = w.transpose() * dp;

    // Sigma_c = W Sigma W^T; Sigma = M M^T with M = R S.
    let g_sigma = w.transpose() * g_cov_cam * w;
    let m = rot * Mat3::from_diagonal(scale);
    let d_m = (g_sigma + g_sigma.transpose()) * m;
    let mut d_log_scale = [0.0f32; 3];
    let mut d_r = [[0.0f32; 3]; 3];
    for col in 0..3 {
        let (rc, dmc) = (rot.col(col), d_m.col(col));
        d_log_scale[col] = rc.dot(dmc) * scale[col];
        for row in 0..3 {
            d_r[row][col] = dmc[row] * scale[col];
        }
    }
    let d_quat = quaternion_backward(set.rotations[i], &d_r);

    // Opacity through the sigmoid.
    let o = set.opacity(i);
    let d_logit = g.opacity * o * (1.0 - o);

    // Colour: SH + 0.5 clamped at 0, in the direction from the camera centre.
    let v = mean - center;
    let len = v.length();
    if len > 0.0 {
        let dir = v / len;
        // The forward's clamp: its colour is max(SH + 0.5, 0), positive exactly where unclamped.
        let d_col: [f32; 3] = [0, 1, 2].map(|ch| if splat.color[ch] > 0.0 { g.color[ch] } else { 0.0 });
        let basis = sh_basis(degree, dir.to_array());
        let basis_grad = sh_basis_grad(degree, dir.to_array());
        let coeffs = set.sh_of(i);
        let mut d_dir = Vec3::ZERO;
        for kk in 0..sh_coeff_count(degree).min(coeffs.len()) {
            let mut weight = 0.0;
            for ch in 0..3 {
                d_sh[kk][ch] = basis[kk] * d_col[ch];
                weight += coeffs[kk][ch] * d_col[ch];
            }
            d_dir += Vec3::from(basis_grad[kk]) * weight;
        }
        d_mean += (d_dir - dir * dir.dot(d_dir)) / len;
    }
    (d_mean.to_array(), d_log_scale, d_quat, d_logit)
}

/// dL/dq for the raw (w, x, y, z) quaternion from dL/dR, R = R(q / |q|).
fn quaternion_backward(raw: [f32; 4], d_r: &[[f32; 3]; 3]) -> [f32; 4] {
    let n = raw.iter().map(|v| v * v).sum::<f32>().sqrt();
    if !(n > 0.0 && n.is_finite()) {
        return [0.0; 4];
    }
    let [w, x, y, z] = raw.map(|v| v / n);
    // dR/dw, dR/dx, dR/dy, dR/dz of quat_to_matrix (row-major).
    let dw = [[0.0, -2.0 * z, 2.0 * y], [2.0 * z, 0.0, -2.0 * x], [-2.0 * y, 2.0 * x, 0.0]];
    let dx = [[0.0, 2.0 * y, 2.0 * z], [2.0 * y, -4.0 * x, -2.0 * w], [2.0 * z, 2.0 * w, -4.0 * x]];
    let dy = [[-4.0 * y, 2.0 * x, 2.0 * w], [2.0 * x, 0.0, 2.0 * z], [-2.0 * w, 2.0 * z, -4.0 * y]];
    let dz = [[-4.0 * z, -2.0 * w, 2.0 * x], [2.0 * w, -4.0 * z, 2.0 * y], [2.0 * x, 2.0 * y, 0.0]];
    let dot = |m: [[f32; 3]; 3]| {
        (0..3).flat_map(|r| (0..3).map(move |c| (r, c))).map(|(r, c)| m[r][c] * d_r[r][c]).sum::<f32>()
    };
    let gq = [dot(dw), dot(dx), dot(dy), dot(dz)];
    let q = [w, x, y, z];
    let proj: f32 = q.iter().zip(&gq).map(|(a, b)| a * b).sum();
    // Through the normalisation q / |q|.
    [0, 1, 2, 3].map(|k| (gq[k] - q[k] * proj) / n)
}

#[cfg(test)]
#[path = "backward_tests.rs"]
mod tests;
