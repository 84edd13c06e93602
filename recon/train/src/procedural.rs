//! Procedural multi-view training scenes with exact cameras, deterministic
//! from a seed: textured primitives (spheres, boxes, cylinders) on a ground
//! disc seen by an orbiting camera ("objects"), or inside a textured room seen
//! by a camera moving forward ("rooms"). Surfaces are sampled as flat
//! Gaussians with baked Lambert lighting from a random sun; the caller renders
//! them with the project's rasterizer (this crate does not draw).

use glam::{Quat, Vec3};

use ttt_scene::camera::Camera;
use ttt_scene::demo::SplitMix64;
use ttt_scene::gaussians::{logit, GaussianSet};
use ttt_scene::sh::rgb_to_sh_dc;

/// The two families of scenes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneKind {
    Objects,
    Room,
}

/// A generated scene: Gaussians and the cameras of its views (OpenCV axes).
#[derive(Clone, Debug)]
pub struct ProceduralScene {
    pub kind: SceneKind,
    pub gaussians: GaussianSet,
    pub cameras: Vec<Camera>,
    /// Background colour to render on.
    pub background: [f32; 3],
}

struct Rng(SplitMix64);

impl Rng {
    fn f(&mut self) -> f32 {
        (self.0.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f()
    }
    fn pick(&mut self, n: usize) -> usize {
        (self.0.next_u64() % n as u64) as usize
    }
    fn color(&mut self) -> Vec3 {
        Vec3::new(self.range(0.05, 0.95), self.range(0.05, 0.95), self.range(0.05, 0.95))
    }
}

/// A surface texture: colour as a function of 2D surface coordinates.
#[derive(Clone, Copy)]
enum Texture {
    Solid(Vec3),
    Checker(Vec3, Vec3, f32),
    Stripes(Vec3, Vec3, f32),
    Gradient(Vec3, Vec3),
}

impl Texture {
    fn random(r: &mut Rng) -> Self {
        let (a, b) = (r.color(), r.color());
        match r.pick(4) {
            0 => Self::Solid(a),
            1 => Self::Checker(a, b, r.range(3.0, 9.0)),
            2 => Self::Stripes(a, b, r.range(3.0, 12.0)),
            _ => Self::Gradient(a, b),
        }
    }
    fn at(&self, u: f32, v: f32) -> Vec3 {
        match *self {
            Self::Solid(a) => a,
            Self::Checker(a, b, f) => {
                if ((u * f).floor() as i64 + (v * f).floor() as i64) % 2 == 0 {
                    a
                } else {
                    b
                }
            }
            Self::Stripes(a, b, f) => {
                if ((u * f).floor() as i64) % 2 == 0 {
                    a
                } else {
                    b
                }
            }
            Self::Gradient(a, b) => a.lerp(b, v.clamp(0.0, 1.0)),
        }
    }
}

/// Lighting baked into colours: ambient plus Lambert from one sun.
struct Light {
    dir: Vec3,
    ambient: f32,
}

impl Light {
    fn shade(&self, albedo: Vec3, normal: Vec3) -> Vec3 {
        (albedo * (self.ambient + (1.0 - self.ambient) * normal.dot(self.dir).max(0.0))).clamp(Vec3::ZERO, Vec3::ONE)
    }
}

/// Adds flat Gaussians (thin along the normal) at surface samples.
struct Builder<'a> {
    set: &'a mut GaussianSet,
    light: &'a Light,
}

impl Builder<'_> {
    fn splat(&mut self, p: Vec3, n: Vec3, size: f32, albedo: Vec3) {
        let q = Quat::from_rotation_arc(Vec3::Z, n.normalize());
        let c = self.light.shade(albedo, n);
        let ls = size.ln();
        self.set.push(
            p.to_array(),
            [ls, ls, (0.15 * size).ln()],
            [q.w, q.x, q.y, q.z],
            logit(0.97),
            &[c.to_array().map(rgb_to_sh_dc)],
        );
    }

    /// A rectangle `origin + a*u + b*v` for u, v in [0, 1], `density` samples per unit length.
    fn quad(&mut self, origin: Vec3, a: Vec3, b: Vec3, tex: Texture, density: f32) {
        let n = a.cross(b).normalize();
        let (nu, nv) =
            (((a.length() * density).ceil() as usize).max(2), ((b.length() * density).ceil() as usize).max(2));
        let size = 0.75 * (a.length() / nu as f32).max(b.length() / nv as f32);
        for i in 0..nu {
            for j in 0..nv {
                let (u, v) = ((i as f32 + 0.5) / nu as f32, (j as f32 + 0.5) / nv as f32);
                self.splat(origin + a * u + b * v, n, size, tex.at(u * a.length(), v * b.length()));
            }
        }
    }

    fn sphere(&mut self, c: Vec3, r: f32, tex: Texture, density: f32) {
        let n = ((4.0 * std::f32::consts::PI * r * r * density * density) as usize).max(32);
        let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
        let size = 0.8 * r * (4.0 * std::f32::consts::PI / n as f32).sqrt();
        for i in 0..n {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let rr = (1.0 - y * y).sqrt();
            let d = Vec3::new(rr * (golden * i as f32).cos(), y, rr * (golden * i as f32).sin());
            let (u, v) = (0.5 + d.z.atan2(d.x) / std::f32::consts::TAU, 0.5 - 0.5 * y);
            self.splat(c + d * r, d, size, tex.at(u * 2.0, v));
        }
    }

    fn cylinder(&mut self, base: Vec3, r: f32, h: f32, tex: Texture, density: f32, up: Vec3) {
        let (na, nh) = (((std::f32::consts::TAU * r * density) as usize).max(12), ((h * density) as usize).max(2));
        let size = 0.75 * (std::f32::consts::TAU * r / na as f32).max(h / nh as f32);
        for i in 0..na {
            let a = (i as f32 + 0.5) / na as f32 * std::f32::consts::TAU;
            let d = Vec3::new(a.cos(), 0.0, a.sin());
            for j in 0..nh {
                let t = (j as f32 + 0.5) / nh as f32;
                self.splat(base + d * r + up * (t * h), d, size, tex.at(i as f32 / na as f32 * 2.0, t));
            }
        }
        // Cap facing up.
        let nc = ((std::f32::consts::PI * r * r * density * density) as usize).max(8);
        for i in 0..nc {
            let rr = r * ((i as f32 + 0.5) / nc as f32).sqrt();
            let a = i as f32 * 2.399_963;
            self.splat(
                base + up * h + Vec3::new(rr * a.cos(), 0.0, rr * a.sin()),
                up,
                0.8 * r / (nc as f32).sqrt() * 1.8,
                tex.at(0.5, 0.0),
            );
        }
    }

    /// An axis-aligned box on its bottom face centre, `half` extents.
    fn cuboid(&mut self, c: Vec3, half: Vec3, tex: Texture, density: f32) {
        let (x, y, z) = (Vec3::X * 2.0 * half.x, Vec3::Y * 2.0 * half.y, Vec3::Z * 2.0 * half.z);
        let o = c - half;
        // Six faces with outward normals (a x b points out).
        self.quad(o, z, y, tex, density); // -x
        self.quad(o + x, y, z, tex, density); // +x
        self.quad(o, x, z, tex, density); // -y
        self.quad(o + y, z, x, tex, density); // +y
        self.quad(o, y, x, tex, density); // -z
        self.quad(o + z, x, y, tex, density); // +z
    }
}

/// Generates scene `seed` with `views` cameras of `width` x `height`. World
/// up is -y (OpenCV convention: the camera's image y points down).
pub fn generate(seed: u64, kind: SceneKind, views: usize, width: u32, height: u32) -> ProceduralScene {
    let mut r = Rng(SplitMix64::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5DEE_CE66));
    let up = Vec3::NEG_Y;
    let sun = Vec3::new(r.range(-1.0, 1.0), -r.range(0.4, 1.0), r.range(-1.0, 1.0)).normalize();
    let light = Light { dir: sun, ambient: r.range(0.25, 0.55) };
    let mut set = GaussianSet::empty(0);
    let density = 28.0;
    let fov = r.range(0.7, 1.0);
    let mut b = Builder { set: &mut set, light: &light };
    let (cameras, background) = match kind {
        SceneKind::Objects => {
            // Ground disc, then 2-4 primitives on it.
            let ground = Texture::random(&mut r);
            let nd = 2500;
            for i in 0..nd {
                let rr = 1.6 * ((i as f32 + 0.5) / nd as f32).sqrt();
                let a = i as f32 * 2.399_963;
                let p = Vec3::new(rr * a.cos(), 0.0, rr * a.sin());
                b.splat(p, up, 0.04, ground.at(p.x + 2.0, p.z + 2.0));
            }
            for _ in 0..2 + r.pick(3) {
                let tex = Texture::random(&mut r);
                let at = Vec3::new(r.range(-0.8, 0.8), 0.0, r.range(-0.8, 0.8));
                match r.pick(3) {
                    0 => {
                        let rad = r.range(0.2, 0.45);
                        b.sphere(at + up * rad, rad, tex, density);
                    }
                    1 => {
                        let half = Vec3::new(r.range(0.12, 0.35), r.range(0.12, 0.4), r.range(0.12, 0.35));
                        b.cuboid(at + up * half.y, half, tex, density);
                    }
                    _ => b.cylinder(at, r.range(0.12, 0.3), r.range(0.3, 0.8), tex, density, up),
                }
            }
            let radius = r.range(2.6, 3.6);
            let elevation = r.range(0.25, 0.7);
            let start = r.range(0.0, std::f32::consts::TAU);
            let arc = r.range(std::f32::consts::PI, std::f32::consts::TAU);
            let target = up * 0.25;
            let cams = (0..views)
                .map(|i| {
                    let a = start + arc * i as f32 / views as f32;
                    let eye = Vec3::new(radius * elevation.cos() * a.cos(), 0.0, radius * elevation.cos() * a.sin())
                        + up * (radius * elevation.sin());
                    Camera::look_at(width, height, fov, eye, target, up)
                })
                .collect();
            (cams, [1.0, 1.0, 1.0])
        }
        SceneKind::Room => {
            let (w, d, h) = (r.range(2.5, 4.0), r.range(4.0, 6.0), r.range(1.8, 2.6));
            let (floor, wall, ceiling) = (Texture::random(&mut r), Texture::random(&mut r), Texture::random(&mut r));
            let dens = 10.0;
            let o = Vec3::new(-w / 2.0, 0.0, -d / 2.0);
            let (x, y, z) = (Vec3::X * w, up * h, Vec3::Z * d);
            b.quad(o, x, z, floor, dens); // floor faces up (-y)
            b.quad(o + y, z, x, ceiling, dens);
            b.quad(o, y, z, wall, dens);
            b.quad(o + x, z, y, wall, dens);
            b.quad(o + z, y, x, wall, dens);
            b.quad(o, x, y, wall, dens);
            for _ in 0..2 + r.pick(4) {
                let tex = Texture::random(&mut r);
                let at = Vec3::new(r.range(-w / 2.0 + 0.5, w / 2.0 - 0.5), 0.0, r.range(-d / 2.0 + 0.5, d / 2.0 - 0.5));
                if r.pick(2) == 0 {
                    let rad = r.range(0.15, 0.35);
                    b.sphere(at + up * rad, rad, tex, density);
                } else {
                    let half = Vec3::new(r.range(0.1, 0.3), r.range(0.1, 0.5), r.range(0.1, 0.3));
                    b.cuboid(at + up * half.y, half, tex, density);
                }
            }
            // Walk forward along the room's length, looking ahead with a little sway.
            let eye_h = h * r.range(0.35, 0.6);
            let (z0, z1) = (-d / 2.0 + 0.4, d / 2.0 - 1.6);
            let sway = r.range(-0.4, 0.4);
            let cams = (0..views)
                .map(|i| {
                    let t = i as f32 / (views.max(2) - 1) as f32;
                    let eye = Vec3::new(sway * (t * 3.0).sin(), 0.0, z0 + (z1 - z0) * t) + up * eye_h;
                    let look = eye + Vec3::new(0.3 * (t * 5.0 + sway).sin(), 0.05, 1.0);
                    Camera::look_at(width, height, fov, eye, look, up)
                })
                .collect();
            (cams, [0.0, 0.0, 0.0])
        }
    };
    ProceduralScene { kind, gaussians: set, cameras, background }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_deterministic_and_seen_by_their_cameras() {
        for kind in [SceneKind::Objects, SceneKind::Room] {
            let a = generate(3, kind, 8, 48, 32);
            let b = generate(3, kind, 8, 48, 32);
            assert_eq!(a.gaussians, b.gaussians);
            assert_eq!(a.cameras, b.cameras);
            assert_ne!(generate(4, kind, 8, 48, 32).gaussians, a.gaussians);
            a.gaussians.validate().unwrap();
            assert!(a.gaussians.len() > 2000, "{kind:?}: {}", a.gaussians.len());
            for cam in &a.cameras {
                let visible = a
                    .gaussians
                    .means
                    .iter()
                    .filter(|m| {
                        let p = cam.to_camera(Vec3::from(**m));
                        p.z > 0.1 && (cam.intrinsics.fx * p.x / p.z + cam.intrinsics.cx).abs() < 48.0 * 2.0
                    })
                    .count();
                assert!(visible * 10 > a.gaussians.len(), "{kind:?}: a camera sees too little ({visible})");
            }
        }
    }
}
