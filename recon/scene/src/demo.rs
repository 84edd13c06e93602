//! Procedural Gaussian scenes: the bundled demo scene and random test scenes,
//! deterministic from a seed.

use glam::{Quat, Vec3};

use crate::gaussians::{logit, GaussianSet};
use crate::sh::{rgb_to_sh_dc, sh_coeff_count};

/// SplitMix64: a tiny deterministic generator, enough for procedural content.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.uniform()
    }
}

/// `n` random Gaussians in a 4-unit cube around the origin (for tests).
pub fn random_scene(n: usize, sh_degree: u32, seed: u64) -> GaussianSet {
    let mut rng = SplitMix64::new(seed);
    let k = sh_coeff_count(sh_degree);
    let mut set = GaussianSet::empty(sh_degree);
    let mut sh = vec![[0.0f32; 3]; k];
    for _ in 0..n {
        let mean = [rng.range(-2.0, 2.0), rng.range(-2.0, 2.0), rng.range(-2.0, 2.0)];
        let log_scale = [0; 3].map(|_| rng.range(0.02f32.ln(), 0.3f32.ln()));
        let rot = [0; 4].map(|_| rng.range(-1.0, 1.0));
        for (i, c) in sh.iter_mut().enumerate() {
            let amp = if i == 0 { 1.5 } else { 0.3 };
            *c = [0; 3].map(|_| rng.range(-amp, amp));
        }
        set.push(mean, log_scale, rot, rng.range(-2.0, 3.0), &sh);
    }
    set
}

/// Quaternion (w, x, y, z) turning +z onto `n`.
fn quat_z_to(n: Vec3) -> [f32; 4] {
    let q = Quat::from_rotation_arc(Vec3::Z, n.normalize());
    [q.w, q.x, q.y, q.z]
}

/// A flat surface splat: `tangent` sized in-plane, thin along the normal.
fn surfel(set: &mut GaussianSet, p: Vec3, normal: Vec3, tangent: f32, rgb: Vec3, sheen: f32) {
    let mut sh = vec![[0.0f32; 3]; set.coeffs_per_channel()];
    sh[0] = rgb.to_array().map(rgb_to_sh_dc);
    if sh.len() >= 4 {
        // Band 1 brightens the side facing the normal: view-dependent colour.
        // Basis index 1 is -y, 2 is z, 3 is -x; a viewer along -n sees dir = -n.
        sh[1] = [sheen * normal.y; 3];
        sh[2] = [-sheen * normal.z; 3];
        sh[3] = [sheen * normal.x; 3];
    }
    set.push(p.to_array(), [tangent.ln(), tangent.ln(), (0.25 * tangent).ln()], quat_z_to(normal), logit(0.92), &sh);
}

fn hue(h: f32) -> Vec3 {
    let c = |o: f32| 0.5 + 0.5 * (std::f32::consts::TAU * (h + o)).cos();
    Vec3::new(c(0.0), c(-1.0 / 3.0), c(1.0 / 3.0)) * 0.85 + Vec3::splat(0.075)
}

/// The bundled demo scene: a rainbow sphere, a golden torus and a checkered
/// floor, about `n` Gaussians in all, SH degree 1. World up is -y (OpenCV).
pub fn demo_scene(n: usize) -> GaussianSet {
    let mut rng = SplitMix64::new(2026);
    let mut set = GaussianSet::empty(1);
    let (n_sphere, n_torus) = (n * 2 / 5, n / 4);
    let n_floor = n - n_sphere - n_torus;
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    for i in 0..n_sphere {
        let y = 1.0 - 2.0 * (i as f32 + 0.5) / n_sphere as f32;
        let r = (1.0 - y * y).sqrt();
        let phi = golden * i as f32;
        let nrm = Vec3::new(r * phi.cos(), y, r * phi.sin());
        let band = (((y + 1.0) * 4.0) as i32 % 2) as f32;
        let rgb = hue(nrm.z.atan2(nrm.x) / std::f32::consts::TAU) * (0.75 + 0.25 * band);
        surfel(&mut set, nrm, nrm, 0.035, rgb, 0.15);
    }
    let (major, minor) = (1.7, 0.16);
    for _ in 0..n_torus {
        let (u, v) = (rng.range(0.0, std::f32::consts::TAU), rng.range(0.0, std::f32::consts::TAU));
        let ring = Vec3::new(u.cos(), 0.0, u.sin());
        let nrm = (ring * v.cos() + Vec3::NEG_Y * v.sin()).normalize();
        let p = ring * major + nrm * minor;
        let stripe = if ((u * 12.0 / std::f32::consts::TAU) as i32) % 2 == 0 { 1.0 } else { 0.8 };
        surfel(&mut set, p, nrm, 0.03, Vec3::new(0.95, 0.72, 0.25) * stripe, 0.3);
    }
    for _ in 0..n_floor {
        let r = 3.6 * rng.uniform().sqrt();
        let a = rng.range(0.0, std::f32::consts::TAU);
        let p = Vec3::new(r * a.cos(), 1.25, r * a.sin());
        let check = ((p.x * 1.25).floor() + (p.z * 1.25).floor()) as i32 % 2 == 0;
        let rgb = if check { Vec3::new(0.86, 0.86, 0.84) } else { Vec3::new(0.25, 0.3, 0.38) };
        surfel(&mut set, p, Vec3::NEG_Y, 0.06, rgb, 0.0);
    }
    set
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_deterministic_and_valid() {
        assert_eq!(random_scene(50, 3, 9), random_scene(50, 3, 9));
        assert_ne!(random_scene(50, 3, 9), random_scene(50, 3, 10));
        let d = demo_scene(1000);
        assert_eq!(d.len(), 1000);
        d.validate().unwrap();
        assert_eq!(d, demo_scene(1000));
    }
}
