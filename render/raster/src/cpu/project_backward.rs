//! Stage 2 of the rasterizer's backward: per-Gaussian parameter gradients from the
//! per-splat gradients of one or more cameras. Each camera's share goes back through
//! the conic inverse, the EWA Jacobian (with the frustum clamp), the view rotation and
//! the SH evaluation in its view direction; the shares of the world covariance, the
//! mean and the opacity are summed over the cameras, and the covariance `R S S^T R^T`,
//! the quaternion normalisation and the sigmoid are differentiated once per Gaussian.

use glam::{Mat3, Vec3};
use rayon::prelude::*;
use ttt_scene::sh::{sh_basis, sh_basis_grad, sh_coeff_count};
use ttt_scene::{Camera, GaussianSet};

use super::backward::SplatGrad;
use super::project::{camera_jacobian, covariance_parts, ProjectedSplat};
use crate::consts::EPS_2D;

/// One camera's forward splats and their gradients (indexed like the set).
#[derive(Clone, Copy)]
pub struct ViewGradients<'a> {
    /// The camera of the view.
    pub camera: &'a Camera,
    /// Its forward's projected splats (`None` where culled).
    pub splats: &'a [Option<ProjectedSplat>],
    /// dL/d(splat) from its compositing backward.
    pub grads: &'a [SplatGrad],
}

/// Per-Gaussian parameter gradients (means, log-scales, raw quaternions, opacity
/// logits, SH) from one camera's per-splat gradients.
pub fn project_backward(
    set: &GaussianSet,
    camera: &Camera,
    sh_degree_cap: u32,
    splats: &[Option<ProjectedSplat>],
    g: &[SplatGrad],
) -> GaussianSet {
    project_backward_views(set, sh_degree_cap, &[ViewGradients { camera, splats, grads: g }])
}

/// `project_backward` summed over several cameras' renders of the same set.
pub fn project_backward_views(set: &GaussianSet, sh_degree_cap: u32, views: &[ViewGradients]) -> GaussianSet {
    const CHUNK: usize = 512;
    let (n, k) = (set.len(), set.coeffs_per_channel());
    for v in views {
        assert!(v.splats.len() == n && v.grads.len() == n, "every view has one splat and gradient per Gaussian");
    }
    let degree = set.sh_degree.min(sh_degree_cap);
    let frames: Vec<ViewFrame> =
        views.iter().map(|v| ViewFrame { view: *v, w: v.camera.rotation(), center: v.camera.center() }).collect();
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
                if let Some(d) = gaussian_backward(set, i, &frames, degree, &mut sh[j * k..(j + 1) * k]) {
                    (means[j], scales[j], quats[j], logits[j]) = d;
                }
            }
        });
    out
}

/// A view with its world-to-camera rotation and centre.
struct ViewFrame<'a> {
    view: ViewGradients<'a>,
    w: Mat3,
    center: Vec3,
}

/// What one camera's splat sends back to its Gaussian.
struct ViewShare {
    /// dL/d(mean), world space.
    mean: Vec3,
    /// dL/d(world covariance).
    covariance: Mat3,
}

fn outer(a: Vec3, b: Vec3) -> Mat3 {
    Mat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// One Gaussian's gradients (mean, log-scale, raw quaternion, opacity logit) over every
/// view that saw it, its SH gradient added to `d_sh`; `None` when no pixel of any view
/// reached it.
fn gaussian_backward(
    set: &GaussianSet,
    i: usize,
    frames: &[ViewFrame],
    degree: u32,
    d_sh: &mut [[f32; 3]],
) -> Option<([f32; 3], [f32; 3], [f32; 4], f32)> {
    // R, S and the covariance once, at the first view whose pixels reached the Gaussian.
    let mut parts: Option<(Mat3, Vec3, Mat3)> = None;
    let (mut d_mean, mut g_sigma, mut g_opacity) = (Vec3::ZERO, Mat3::ZERO, 0.0f32);
    for f in frames {
        let (Some(splat), g) = (&f.view.splats[i], &f.view.grads[i]) else { continue };
        if *g == SplatGrad::default() {
            continue;
        }
        let (_, _, cov3) = *parts.get_or_insert_with(|| covariance_parts(set.rotation(i), set.scale(i)));
        let share = view_backward(set, i, f, cov3, degree, splat, g, d_sh);
        d_mean += share.mean;
        g_sigma += share.covariance;
        g_opacity += g.opacity;
    }
    let (rot, scale, _) = parts?;

    // Sigma = M M^T with M = R S.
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
    let d_logit = g_opacity * o * (1.0 - o);
    Some((d_mean.to_array(), d_log_scale, d_quat, d_logit))
}

/// One camera's share: through the conic inverse, the EWA Jacobian and the view rotation
/// to the world covariance and mean, and through the SH in its view direction (the SH
/// gradient is added to `d_sh`).
#[allow(clippy::too_many_arguments)]
fn view_backward(
    set: &GaussianSet,
    i: usize,
    f: &ViewFrame,
    cov3: Mat3,
    degree: u32,
    splat: &ProjectedSplat,
    g: &SplatGrad,
    d_sh: &mut [[f32; 3]],
) -> ViewShare {
    let (camera, w) = (f.view.camera, f.w);
    let kf = camera.intrinsics;
    let mean = Vec3::from(set.means[i]);
    let p = camera.to_camera(mean);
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

    // Colour: SH + 0.5 clamped at 0, in the direction from the camera centre.
    let v = mean - f.center;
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
                d_sh[kk][ch] += basis[kk] * d_col[ch];
                weight += coeffs[kk][ch] * d_col[ch];
            }
            d_dir += Vec3::from(basis_grad[kk]) * weight;
        }
        d_mean += (d_dir - dir * dir.dot(d_dir)) / len;
    }
    // Sigma_c = W Sigma W^T.
    ViewShare { mean: d_mean, covariance: w.transpose() * g_cov_cam * w }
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
