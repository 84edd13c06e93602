//! The classic procedural scenes, as the bundled model was trained on:
//! textured spheres, boxes and cylinders on a ground disc seen by an orbiting
//! camera ("objects"), or inside a textured room seen by a camera moving
//! forward ("rooms"); Lambert light from a random sun, no shadows. Kept draw
//! for draw, so the seed-77 test set and earlier runs' data stay the same.

use glam::Vec3;

use ttt_scene::camera::Camera;

use super::shading::Lambert;
use super::shapes::Surfels;
use super::texture::Texture;
use super::{ProceduralScene, Rng, SceneKind};

/// A classic scene (`Objects` or `Room`) from its random stream `r`, with `views`
/// cameras of `width` x `height`; the draws and the output of the original generator.
pub(super) fn generate(mut r: Rng, kind: SceneKind, views: usize, width: u32, height: u32) -> ProceduralScene {
    let up = Vec3::NEG_Y;
    let sun = Vec3::new(r.range(-1.0, 1.0), -r.range(0.4, 1.0), r.range(-1.0, 1.0)).normalize();
    let light = Lambert { dir: sun, ambient: r.range(0.25, 0.55) };
    let density = 28.0;
    let fov = r.range(0.7, 1.0);
    let mut b = Surfels::default();
    let (cameras, background) = match kind {
        SceneKind::Objects => {
            // Ground disc, then 2-4 primitives on it.
            let ground = Texture::random(&mut r);
            b.ground_disc(ground);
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
        _ => {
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
    ProceduralScene { kind, gaussians: light.gaussians(&b.list), cameras, background }
}
