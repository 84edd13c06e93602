//! The backward pass of the CPU rasterizer: gradients of a loss with respect
//! to every Gaussian parameter, given the loss gradient of each output pixel.
//!
//! Two stages, the reverse of the forward:
//! 1. compositing (per pixel, back to front): gradients of each splat's 2D
//!    mean, conic, opacity and colour;
//! 2. projection (per Gaussian, `super::project_backward`): through the conic
//!    inverse, the EWA Jacobian (with the frustum clamp), the covariance
//!    `R S S^T R^T`, the quaternion normalisation, the sigmoid, and the SH
//!    evaluation including its view direction. These are the exact derivatives
//!    of the forward code; where the forward clamps (alpha at 0.999, colour at 0,
//!    the Jacobian's frustum limits) the gradient through the clamped value is zero.
//!
//! One set rendered from several cameras (`render_recorded_views`) shares the
//! forward's camera-independent work and the backward's per-Gaussian tail.

use rayon::prelude::*;
use ttt_scene::{Camera, GaussianSet};

use super::project::{project_world, world_gaussians, ProjectedSplat, WorldGaussian};
use super::project_backward::{project_backward, project_backward_views, ViewGradients};
use super::raster::{rasterize_kept, Composited, TileBins, TileWalk};
use crate::consts::{ALPHA_MAX, TILE};
use crate::{Image, RenderSettings};

/// Gradient of the loss with respect to one projected splat.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SplatGrad {
    pub mean: [f32; 2],
    pub conic: [f32; 3],
    pub opacity: f32,
    pub color: [f32; 3],
}

impl std::ops::AddAssign for SplatGrad {
    /// Field by field, in the order the tile sums have always used.
    fn add_assign(&mut self, g: SplatGrad) {
        self.mean = [self.mean[0] + g.mean[0], self.mean[1] + g.mean[1]];
        self.conic = [0, 1, 2].map(|k| self.conic[k] + g.conic[k]);
        self.opacity += g.opacity;
        self.color = [0, 1, 2].map(|k| self.color[k] + g.color[k]);
    }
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
    record(splats, camera, settings)
}

/// `render_recorded` from every camera of `cameras`, sharing the projection's
/// camera-independent work; each view's image and record are those `render_recorded`
/// gives it alone, bit for bit. The views run one after another, each parallel inside:
/// side by side they were no faster and held 20 MiB more at the training step's peak.
pub fn render_recorded_views(
    set: &GaussianSet,
    cameras: &[Camera],
    settings: &RenderSettings,
) -> Vec<(Image, ForwardRecord)> {
    let _span = tracing::debug_span!("render_recorded_views", gaussians = set.len(), views = cameras.len()).entered();
    let world: Vec<WorldGaussian> = world_gaussians(set);
    cameras
        .iter()
        .map(|camera| record(project_world(set, &world, camera, settings.sh_degree_cap), camera, settings))
        .collect()
}

fn record(splats: Vec<Option<ProjectedSplat>>, camera: &Camera, settings: &RenderSettings) -> (Image, ForwardRecord) {
    let (image, composited) = rasterize_kept(&splats, camera.width, camera.height, settings.background);
    (image, ForwardRecord { camera: *camera, settings: *settings, splats, composited })
}

/// dL/d(parameters) of one set rendered from several cameras (`render_recorded_views`),
/// summed over the views; `d_rgbs[v]` is view v's per-pixel dL/d(rgb), row-major.
pub fn gradients_views(set: &GaussianSet, records: &[ForwardRecord], d_rgbs: &[&[[f32; 3]]]) -> GaussianSet {
    assert_eq!(records.len(), d_rgbs.len(), "one pixel gradient image per view");
    let _span = tracing::debug_span!("render_backward_views", gaussians = set.len(), views = records.len()).entered();
    let cap = records.first().map_or(u32::MAX, |r| r.settings.sh_degree_cap);
    assert!(records.iter().all(|r| r.settings.sh_degree_cap == cap), "the views share their settings");
    let grads: Vec<Vec<SplatGrad>> = records.iter().zip(d_rgbs).map(|(r, d)| r.splat_gradients(set, d)).collect();
    let views: Vec<ViewGradients> = records
        .iter()
        .zip(&grads)
        .map(|(r, g)| ViewGradients { camera: &r.camera, splats: &r.splats, grads: g })
        .collect();
    project_backward_views(set, cap, &views)
}

impl ForwardRecord {
    /// [`gradients_and_screen`] for the forward this record kept; `set` must be the set it rendered.
    pub fn gradients_and_screen(&self, set: &GaussianSet, d_rgb: &[[f32; 3]]) -> (GaussianSet, Vec<Option<f32>>) {
        let splat_grads = self.splat_gradients(set, d_rgb);
        let screen = screen_gradients(&self.splats, &splat_grads, &self.camera);
        (project_backward(set, &self.camera, self.settings.sh_degree_cap, &self.splats, &splat_grads), screen)
    }

    /// Stage 1 for the forward this record kept: each splat's gradients.
    fn splat_gradients(&self, set: &GaussianSet, d_rgb: &[[f32; 3]]) -> Vec<SplatGrad> {
        assert_eq!(set.len(), self.splats.len(), "the set the forward rendered");
        let _span = tracing::debug_span!("render_backward", gaussians = set.len()).entered();
        let (w, h, bg) = (self.camera.width, self.camera.height, self.settings.background);
        match &self.composited {
            Some(c) => composite_backward(&self.splats, &c.bins, Some(&c.tiles), w, h, bg, d_rgb),
            None => rasterize_backward(&self.splats, w, h, bg, d_rgb),
        }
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
                part[i - range.start] += *g;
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
    // The walk is splat-major, so each splat's contributions are one run: its gradient sums
    // in registers over the run (the same additions in the same order) and is stored once.
    let mut n = c.len();
    while n > 0 {
        let si = c.splat[n - 1];
        let s = &list[si as usize];
        let mut gs = SplatGrad::default();
        while n > 0 && c.splat[n - 1] == si {
            n -= 1;
            let (l, alpha, tr) = (c.pixel[n] as usize, c.alpha[n], trs[n]);
            let (px, py) = (ox + (l % tile) as u32, oy + (l / tile) as u32);
            let dpix = dpixels[l];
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
        g[si as usize] += gs;
    }
    g
}

#[cfg(test)]
#[path = "backward_tests.rs"]
mod tests;
