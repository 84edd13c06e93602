//! Lighting baked into the surfels' Gaussians. The classic scenes: ambient plus
//! Lambert from one sun. The capture-like scenes: a sun (or a lamp under a
//! room's ceiling) that casts shadows, found with a shadow map rendered by the
//! project's rasterizer from the light, and a Blinn-Phong specular term per
//! material, projected onto SH degree 3 so it moves with the viewer.

use glam::{Quat, Vec3};
use rayon::prelude::*;

use ttt_raster::RenderSettings;
use ttt_scene::camera::Camera;
use ttt_scene::gaussians::{logit, GaussianSet};
use ttt_scene::sh::{rgb_to_sh_dc, sh_basis};

use super::shapes::Surfel;

/// Opacity of every surfel's Gaussian.
const OPACITY: f32 = 0.97;

/// The Gaussian of a surfel: flat (0.15 of its size along the normal), facing its normal.
fn push_surfel(set: &mut GaussianSet, s: &Surfel, sh: &[[f32; 3]]) {
    let q = Quat::from_rotation_arc(Vec3::Z, s.n.normalize());
    let ls = s.size.ln();
    set.push(s.p.to_array(), [ls, ls, (0.15 * s.size).ln()], [q.w, q.x, q.y, q.z], logit(OPACITY), sh);
}

/// The classic light: ambient plus Lambert from one sun, no shadows.
pub(super) struct Lambert {
    pub dir: Vec3,
    pub ambient: f32,
}

impl Lambert {
    fn shade(&self, albedo: Vec3, normal: Vec3) -> Vec3 {
        (albedo * (self.ambient + (1.0 - self.ambient) * normal.dot(self.dir).max(0.0))).clamp(Vec3::ZERO, Vec3::ONE)
    }

    /// SH degree 0 Gaussians of `surfels`, lit.
    pub(super) fn gaussians(&self, surfels: &[Surfel]) -> GaussianSet {
        let mut set = GaussianSet::empty(0);
        for s in surfels {
            let c = self.shade(s.albedo, s.n);
            push_surfel(&mut set, s, &[c.to_array().map(rgb_to_sh_dc)]);
        }
        set
    }
}

/// A surface's specular response: Blinn-Phong `strength * max(0, n.h)^shininess`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Material {
    pub specular: f32,
    pub shininess: f32,
}

impl Material {
    pub(super) const MATTE: Material = Material { specular: 0.0, shininess: 1.0 };
}

/// Where the light comes from.
#[derive(Clone, Copy, Debug)]
pub(super) enum Emitter {
    /// A sun in direction `dir` (towards it), its shadows mapped over the sphere of `radius`
    /// around `centre` (the things that cast them; everything outside it is lit).
    Sun { dir: Vec3, centre: Vec3, radius: f32 },
    /// A lamp at this point, pointing down (-y is up); it lights and shadows within its cone.
    Lamp(Vec3),
}

/// The capture-like scenes' light.
#[derive(Clone, Copy, Debug)]
pub(super) struct Lighting {
    pub emitter: Emitter,
    pub colour: Vec3,
    /// Light from everywhere (sky, bounces), unshadowed.
    pub ambient: Vec3,
}

/// Side of the shadow map in pixels.
const SHADOW_MAP: u32 = 192;

/// Directions of the quadrature that projects specular colour onto SH (a Fibonacci sphere).
const SH_DIRECTIONS: usize = 96;

/// The shadow map: the scene's depth seen from the light.
struct ShadowMap {
    camera: Camera,
    depth: Vec<f32>,
    alpha: Vec<f32>,
    /// Depth margin before a surface counts as behind the map's (acne on lit faces otherwise).
    bias: f32,
}

impl ShadowMap {
    fn new(surfels: &[Surfel], emitter: Emitter) -> Option<Self> {
        if surfels.is_empty() {
            return None;
        }
        let (eye, target, fov, texel) = match emitter {
            Emitter::Sun { dir, centre, radius } => {
                let eye = centre + dir.normalize() * 6.0 * radius;
                (eye, centre, 2.0 * (1.1 / 6.0f32).atan(), 2.2 * radius / SHADOW_MAP as f32)
            }
            // 2.4 rad: the lamp's cone; a texel at 3 units from it.
            Emitter::Lamp(at) => (at, at + Vec3::Y, 2.4, 3.0 * 2.0 * 1.2f32.tan() / SHADOW_MAP as f32),
        };
        let forward = (target - eye).normalize();
        let up = if forward.dot(Vec3::NEG_Y).abs() > 0.9 { Vec3::Z } else { Vec3::NEG_Y };
        let camera = Camera::look_at(SHADOW_MAP, SHADOW_MAP, fov, eye, target, up);
        let mut set = GaussianSet::empty(0);
        for s in surfels {
            push_surfel(&mut set, s, &[[0.0; 3]]);
        }
        let map = ttt_raster::cpu::render(&set, &camera, &RenderSettings::WHITE);
        Some(Self { camera, depth: map.depth, alpha: map.alpha, bias: 2.0 * texel })
    }

    /// The share of the light reaching `s` (3x3 taps), 1 outside the map.
    fn lit(&self, s: &Surfel) -> f32 {
        let c = self.camera.to_camera(s.p);
        if c.z <= 1e-4 {
            return 1.0;
        }
        let k = self.camera.intrinsics;
        let (u, v) = ((k.fx * c.x / c.z + k.cx) as i64, (k.fy * c.y / c.z + k.cy) as i64);
        let side = SHADOW_MAP as i64;
        if u < 0 || v < 0 || u >= side || v >= side {
            return 1.0;
        }
        let bias = self.bias + 1.5 * s.size;
        let mut dark = 0;
        for dv in -1..=1 {
            for du in -1..=1 {
                let (x, y) = ((u + du).clamp(0, side - 1), (v + dv).clamp(0, side - 1));
                let i = (y * side + x) as usize;
                if self.alpha[i] > 0.5 && self.depth[i] < c.z - bias {
                    dark += 1;
                }
            }
        }
        1.0 - dark as f32 / 9.0
    }
}

/// Fibonacci-sphere directions for the SH quadrature.
fn sphere_directions(n: usize) -> Vec<Vec3> {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - y * y).sqrt();
            Vec3::new(r * (golden * i as f32).cos(), y, r * (golden * i as f32).sin())
        })
        .collect()
}

/// The SH degree 3 coefficients (bands damped by a Hann window, against ringing) of a
/// view-dependent colour `f(d)`, `d` the direction from the viewer to the surface.
fn project_sh(directions: &[Vec3], f: impl Fn(Vec3) -> Vec3) -> [[f32; 3]; 16] {
    let mut out = [[0.0f32; 3]; 16];
    let w = 4.0 * std::f32::consts::PI / directions.len() as f32;
    for &d in directions {
        let c = f(d);
        let b = sh_basis(3, d.to_array());
        for (o, b) in out.iter_mut().zip(b) {
            for ch in 0..3 {
                o[ch] += w * b * c[ch];
            }
        }
    }
    // Band l at (1 + cos(pi l / 4)) / 2: 1, 0.85, 0.5, 0.15.
    for (j, o) in out.iter_mut().enumerate() {
        let l = match j {
            0 => 0.0,
            1..=3 => 1.0,
            4..=8 => 2.0,
            _ => 3.0,
        };
        let h = 0.5 * (1.0 + (std::f32::consts::PI * l / 4.0).cos());
        for v in o.iter_mut() {
            *v *= h;
        }
    }
    out
}

impl Lighting {
    /// Gaussians of `surfels` lit with shadows; SH degree 3 when a material is specular, else 0.
    pub(super) fn gaussians(&self, surfels: &[Surfel], materials: &[Material]) -> GaussianSet {
        let map = ShadowMap::new(surfels, self.emitter);
        let specular = surfels.iter().any(|s| materials.get(s.material).is_some_and(|m| m.specular > 0.0));
        let directions = sphere_directions(SH_DIRECTIONS);
        let degree = if specular { 3 } else { 0 };
        let coeffs: Vec<[[f32; 3]; 16]> = surfels
            .par_iter()
            .map(|s| {
                let n = s.n.normalize();
                let (l, falloff) = match self.emitter {
                    Emitter::Sun { dir, .. } => (dir.normalize(), 1.0),
                    Emitter::Lamp(at) => {
                        let to = at - s.p;
                        (to.normalize(), 1.0 / (1.0 + 0.08 * to.length_squared()))
                    }
                };
                let lit = map.as_ref().map_or(1.0, |m| m.lit(s)) * falloff;
                let light = self.colour * lit;
                let diffuse = (s.albedo * (self.ambient + light * n.dot(l).max(0.0))).clamp(Vec3::ZERO, Vec3::ONE);
                let mut out = [[0.0f32; 3]; 16];
                let m = materials.get(s.material).copied().unwrap_or(Material::MATTE);
                if m.specular > 0.0 && lit > 0.0 && n.dot(l) > 0.0 {
                    out = project_sh(&directions, |d| {
                        let v = -d;
                        if n.dot(v) <= 0.0 {
                            return Vec3::ZERO;
                        }
                        let h = (l + v).normalize();
                        light * m.specular * n.dot(h).max(0.0).powf(m.shininess)
                    });
                }
                for ch in 0..3 {
                    out[0][ch] += rgb_to_sh_dc(diffuse[ch]);
                }
                out
            })
            .collect();
        let mut set = GaussianSet::empty(degree);
        let count = ttt_scene::sh::sh_coeff_count(degree);
        for (s, c) in surfels.iter().zip(&coeffs) {
            push_surfel(&mut set, s, &c[..count]);
        }
        set
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::procedural::shapes::Surfels;
    use crate::procedural::texture::Texture;
    use ttt_scene::sh::eval_sh;

    #[test]
    fn the_projected_lobe_peaks_at_the_mirror_direction() {
        let dirs = sphere_directions(SH_DIRECTIONS);
        let (n, l) = (Vec3::Y, Vec3::new(1.0, 1.0, 0.0).normalize());
        let lobe = |d: Vec3| {
            let v = -d;
            if n.dot(v) <= 0.0 {
                return Vec3::ZERO;
            }
            Vec3::splat(0.4 * n.dot((l + v).normalize()).max(0.0).powf(8.0))
        };
        let sh = project_sh(&dirs, lobe);
        // The viewer on the mirror side (looking along -reflection) sees the highlight;
        // one on the light's side and one grazing see much less.
        let mirror = -Vec3::new(-1.0, 1.0, 0.0).normalize();
        let same_side = -l;
        let at = |d: Vec3| eval_sh(&sh, 3, d.to_array())[0];
        assert!(at(mirror) > 0.15, "{}", at(mirror));
        assert!(at(mirror) > 2.0 * at(same_side), "{} vs {}", at(mirror), at(same_side));
    }

    #[test]
    fn a_sphere_shadows_the_ground_under_it() {
        let mut s = Surfels::default();
        let tex = Texture::Solid(Vec3::splat(0.8));
        // X x Z = -y: facing up.
        s.quad(Vec3::new(-1.5, 0.0, -1.5), Vec3::X * 3.0, Vec3::Z * 3.0, tex, 20.0);
        let ground = s.list.len();
        s.sphere(Vec3::new(0.0, -0.6, 0.0), 0.3, tex, 30.0);
        let light = Lighting {
            emitter: Emitter::Sun { dir: Vec3::NEG_Y, centre: Vec3::ZERO, radius: 1.6 },
            colour: Vec3::splat(0.8),
            ambient: Vec3::splat(0.2),
        };
        let set = light.gaussians(&s.list, &[Material::MATTE]);
        assert_eq!(set.sh_degree, 0);
        let grey = |i: usize| eval_sh(set.sh_of(i), 0, [0.0, 0.0, 1.0])[0] + 0.5;
        let (mut under, mut open) = (Vec::new(), Vec::new());
        for (i, sf) in s.list[..ground].iter().enumerate() {
            let r = (sf.p.x * sf.p.x + sf.p.z * sf.p.z).sqrt();
            if r < 0.2 {
                under.push(grey(i));
            } else if r > 0.6 {
                open.push(grey(i));
            }
        }
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        // Under the sphere: ambient only (0.8 * 0.2); in the open: 0.8 * (0.2 + 0.8).
        assert!((mean(&under) - 0.16).abs() < 0.03, "under {}", mean(&under));
        assert!((mean(&open) - 0.8).abs() < 0.03, "open {}", mean(&open));
    }
}
