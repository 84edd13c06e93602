//! Projection of 3D Gaussians to screen-space splats (gsplat `fully_fused_projection`).

use glam::{Mat3, Vec3};
use rayon::prelude::*;
use ttt_scene::gaussians::quat_to_matrix;
use ttt_scene::sh::eval_sh;
use ttt_scene::{Camera, GaussianSet};

use crate::consts::{BOX_SIGMAS, CLAMP_MARGIN, EPS_2D, FAR_PLANE, NEAR_PLANE};

/// A Gaussian projected to the image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProjectedSplat {
    /// Centre in pixels (x right, y down).
    pub mean: [f32; 2],
    /// Inverse 2D covariance, upper triangle (a, b, c) of [[a, b], [b, c]].
    pub conic: [f32; 3],
    /// Half-size in pixels of the box that culls and bins the splat, per axis:
    /// ceil(3.33 sqrt(cov2d_xx)), ceil(3.33 sqrt(cov2d_yy)), as gsplat 1.5.3 has it.
    pub radius: [f32; 2],
    /// View-space depth z.
    pub depth: f32,
    /// Activated opacity.
    pub opacity: f32,
    /// Colour: SH in the view direction + 0.5, clamped at 0.
    pub color: [f32; 3],
    /// Half-size in pixels of the box outside which alpha < 1/255 (so every
    /// pixel there is skipped): a cheap test before the exponential.
    pub extent: [f32; 2],
    /// The image pixels whose centres lie in the extent box (widened by a hundredth of a
    /// pixel so rounding never drops one), half-open `[x0, x1) x [y0, y1)`, within the image.
    pub pixels: [i32; 4],
    /// Past this sigma, alpha < 1/255: ln(255 opacity) plus a margin far above rounding.
    pub sigma_cut: f32,
}

/// What projecting a Gaussian needs that no camera changes: computed once when one set
/// is rendered from several cameras (`project_world`), on the fly for a single camera.
#[derive(Clone, Copy, Debug)]
pub struct WorldGaussian {
    /// World-space 3D covariance `R S S^T R^T`.
    pub covariance: Mat3,
    /// Activated opacity.
    pub opacity: f32,
    /// ln(255 opacity): alpha < 1/255 where the Mahalanobis term sigma exceeds it.
    pub level: f32,
}

impl WorldGaussian {
    /// Gaussian `i` of `set`.
    pub fn of(set: &GaussianSet, i: usize) -> Self {
        let opacity = set.opacity(i);
        Self { covariance: covariance_parts(set.rotation(i), set.scale(i)).2, opacity, level: (255.0 * opacity).ln() }
    }
}

/// Every Gaussian's camera-independent part, for `project_world`.
pub fn world_gaussians(set: &GaussianSet) -> Vec<WorldGaussian> {
    (0..set.len()).into_par_iter().map(|i| WorldGaussian::of(set, i)).collect()
}

/// Projects every Gaussian; `None` for those culled (behind, degenerate, off-screen).
pub fn project_gaussians(set: &GaussianSet, camera: &Camera, sh_degree_cap: u32) -> Vec<Option<ProjectedSplat>> {
    let rot = camera.rotation();
    let center = camera.center();
    let degree = set.sh_degree.min(sh_degree_cap);
    (0..set.len())
        .into_par_iter()
        .map(|i| project_one(set, i, || WorldGaussian::of(set, i), camera, rot, center, degree))
        .collect()
}

/// `project_gaussians` from the set's `world_gaussians` (the same splats, bit for bit).
pub fn project_world(
    set: &GaussianSet,
    world: &[WorldGaussian],
    camera: &Camera,
    sh_degree_cap: u32,
) -> Vec<Option<ProjectedSplat>> {
    assert_eq!(world.len(), set.len(), "one world Gaussian per Gaussian");
    let rot = camera.rotation();
    let center = camera.center();
    let degree = set.sh_degree.min(sh_degree_cap);
    world.par_iter().enumerate().map(|(i, g)| project_one(set, i, || *g, camera, rot, center, degree)).collect()
}

/// Rotation matrix, scales and the 3D covariance `R S S^T R^T` from a unit
/// (w,x,y,z) quaternion and scales.
pub(crate) fn covariance_parts(quat: [f32; 4], scale: [f32; 3]) -> (Mat3, Vec3, Mat3) {
    let r = quat_to_matrix(quat);
    let r = Mat3::from_cols(
        Vec3::new(r[0][0], r[1][0], r[2][0]),
        Vec3::new(r[0][1], r[1][1], r[2][1]),
        Vec3::new(r[0][2], r[1][2], r[2][2]),
    );
    let scale = Vec3::from(scale);
    let m = r * Mat3::from_diagonal(scale);
    (r, scale, m * m.transpose())
}

/// The projection's 2x3 Jacobian at camera-space point `p`, with gsplat's
/// frustum clamp: x/z and y/z limited to the image plus a margin.
pub(crate) struct Jacobian {
    /// Rows `(fx/z, 0, -fx tx/z^2)` and `(0, fy/z, -fy ty/z^2)`.
    pub rows: [Vec3; 2],
    /// The clamped (tx, ty).
    pub t: [f32; 2],
    /// Whether x/z, y/z hit the limits (no gradient flows to x, y then).
    pub clamped: [bool; 2],
}

pub(crate) fn camera_jacobian(p: Vec3, camera: &Camera) -> Jacobian {
    let k = camera.intrinsics;
    let (w, h) = (camera.width as f32, camera.height as f32);
    let tan_x = 0.5 * w / k.fx;
    let tan_y = 0.5 * h / k.fy;
    let lim_x_pos = (w - k.cx) / k.fx + CLAMP_MARGIN * tan_x;
    let lim_x_neg = k.cx / k.fx + CLAMP_MARGIN * tan_x;
    let lim_y_pos = (h - k.cy) / k.fy + CLAMP_MARGIN * tan_y;
    let lim_y_neg = k.cy / k.fy + CLAMP_MARGIN * tan_y;
    let z = p.z;
    let (rx, ry) = (p.x / z, p.y / z);
    let tx = z * rx.clamp(-lim_x_neg, lim_x_pos);
    let ty = z * ry.clamp(-lim_y_neg, lim_y_pos);
    Jacobian {
        rows: [Vec3::new(k.fx / z, 0.0, -k.fx * tx / (z * z)), Vec3::new(0.0, k.fy / z, -k.fy * ty / (z * z))],
        t: [tx, ty],
        clamped: [rx < -lim_x_neg || rx > lim_x_pos, ry < -lim_y_neg || ry > lim_y_pos],
    }
}

/// EWA: `J W Sigma W^T J^T` with the clamped Jacobian; returns (a, b, c).
fn covariance_2d(cov_cam: Mat3, p: Vec3, camera: &Camera) -> [f32; 3] {
    let [j0, j1] = camera_jacobian(p, camera).rows;
    let s0 = cov_cam * j0;
    let s1 = cov_cam * j1;
    [j0.dot(s0), j0.dot(s1), j1.dot(s1)]
}

/// Projects Gaussian `i`; `world` gives its camera-independent part, asked for only once
/// the Gaussian is in front of the camera (a single view computes it there).
fn project_one(
    set: &GaussianSet,
    i: usize,
    world: impl FnOnce() -> WorldGaussian,
    camera: &Camera,
    rot: Mat3,
    center: Vec3,
    degree: u32,
) -> Option<ProjectedSplat> {
    let mean = Vec3::from(set.means[i]);
    let p = camera.to_camera(mean);
    if !(p.z > NEAR_PLANE && p.z < FAR_PLANE) {
        return None;
    }
    let world = world();
    let cov_cam = rot * world.covariance * rot.transpose();
    let [a, b, c] = covariance_2d(cov_cam, p, camera);
    let (a, c) = (a + EPS_2D, c + EPS_2D);
    let det = a * c - b * b;
    if !(det > 0.0) {
        return None;
    }
    let conic = [c / det, -b / det, a / det];
    // gsplat 1.5.3's box: per axis, 3.33 standard deviations of the 2D covariance
    // (sqrt(2 ln 255) = 3.33: beyond it alpha < 1/255 even at opacity 1). The older rule,
    // a 3-sigma circle of the major axis, dropped edge splats gsplat draws and missed
    // pixels between 3 and 3.33 sigma.
    let radius = [(BOX_SIGMAS * a.sqrt()).ceil(), (BOX_SIGMAS * c.sqrt()).ceil()];
    if !(radius[0] > 0.0) && !(radius[1] > 0.0) {
        return None;
    }
    let k = camera.intrinsics;
    let m2 = [k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy];
    let (w, h) = (camera.width as f32, camera.height as f32);
    if m2[0] + radius[0] <= 0.0 || m2[0] - radius[0] >= w || m2[1] + radius[1] <= 0.0 || m2[1] - radius[1] >= h {
        return None;
    }
    let (opacity, level) = (world.opacity, world.level);
    if !(level > 0.0) {
        return None; // alpha < 1/255 everywhere: never drawn
    }
    // The alpha >= 1/255 box: inside the 3.33-sigma one (equal at opacity 1), a further
    // cut that skips only pixels the compositing test would skip, so the image is unchanged.
    let extent = [(2.0 * level * a).sqrt(), (2.0 * level * c).sqrt()];
    let pixels = pixel_box(m2, extent, camera.width, camera.height);
    let dir = (mean - center).normalize_or_zero();
    let sh = eval_sh(set.sh_of(i), degree, dir.to_array());
    Some(ProjectedSplat {
        mean: m2,
        conic,
        radius,
        depth: p.z,
        opacity,
        color: sh.map(|v| (v + 0.5).max(0.0)),
        extent,
        pixels,
        sigma_cut: level + 1e-4,
    })
}

/// The pixels `[x0, x1) x [y0, y1)` of a `width` x `height` image whose centres lie within
/// `extent` of `mean`, widened by a hundredth of a pixel so rounding never drops one the
/// compositing's per-pixel test would keep (it tests each pixel again).
fn pixel_box(mean: [f32; 2], extent: [f32; 2], width: u32, height: u32) -> [i32; 4] {
    const MARGIN: f32 = 0.01;
    let lo = |c: f32, e: f32, n: u32| (c - e - 0.5 - MARGIN).ceil().clamp(0.0, n as f32) as i32;
    let hi = |c: f32, e: f32, n: u32| ((c + e - 0.5 + MARGIN).floor() + 1.0).clamp(0.0, n as f32) as i32;
    [
        lo(mean[0], extent[0], width),
        hi(mean[0], extent[0], width),
        lo(mean[1], extent[1], height),
        hi(mean[1], extent[1], height),
    ]
}
