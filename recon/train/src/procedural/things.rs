//! Things that stand in the capture-like scenes beyond the plain primitives: unions of
//! primitives and thin structures.

use glam::{Quat, Vec3};

use super::captures::{THING_DENSITY, UP};
use super::shapes::Surfels;
use super::texture::Texture;
use super::Rng;

/// A superquadric exponent, log-uniform in [0.25, 2.2]: boxy below 1, pinched above 2.
pub(super) fn exponent(r: &mut Rng) -> f32 {
    (0.25f32.ln() + (2.2f32.ln() - 0.25f32.ln()) * r.f()).exp()
}

/// Two or three overlapping primitives as one thing: a body with a head, or a stem with a cap.
pub(super) fn union(s: &mut Surfels, r: &mut Rng, at: Vec3, scale: f32, tex: Texture) -> f32 {
    let d = THING_DENSITY;
    let second = if r.pick(2) == 0 { tex } else { Texture::random_rich(r, (1.5, 14.0)) };
    if r.pick(2) == 0 {
        // A body (superquadric) and a head (sphere) sunk a little into it.
        let body = scale * Vec3::new(r.range(0.15, 0.3), r.range(0.15, 0.35), r.range(0.15, 0.3));
        let rot = Quat::from_axis_angle(UP, r.range(0.0, std::f32::consts::TAU));
        s.superquadric(at + UP * body.y, body, (exponent(r), exponent(r)), rot, tex, d);
        let head = scale * r.range(0.08, 0.2);
        let top = 2.0 * body.y + head * r.range(0.5, 0.9);
        s.sphere(at + UP * top, head, second, d);
        if r.pick(2) == 0 {
            // An arm through the body.
            let side = rot * Vec3::X * (body.x + scale * 0.15);
            s.tube(at + UP * body.y - side, at + UP * body.y + side, scale * r.range(0.02, 0.05), second, d);
        }
        top + head
    } else {
        // A stem (cylinder) and a cap (a flattened superquadric) on it.
        let stem = scale * r.range(0.25, 0.6);
        s.cylinder(at, scale * r.range(0.04, 0.1), stem, tex, d, UP);
        let cap = scale * Vec3::new(r.range(0.2, 0.4), r.range(0.06, 0.14), r.range(0.2, 0.4));
        s.superquadric(at + UP * stem, cap, (exponent(r), exponent(r)), Quat::IDENTITY, second, d);
        stem + cap.y
    }
}

/// Thin structures: a few poles, a wire-frame box, or a table on four legs.
pub(super) fn thin(s: &mut Surfels, r: &mut Rng, at: Vec3, scale: f32, tex: Texture) -> f32 {
    let d = THING_DENSITY;
    let rod = scale * r.range(0.008, 0.03);
    match r.pick(3) {
        0 => {
            let mut tallest: f32 = 0.0;
            for _ in 0..2 + r.pick(4) {
                let foot = at + Vec3::new(r.range(-0.25, 0.25), 0.0, r.range(-0.25, 0.25)) * scale;
                let h = scale * r.range(0.4, 1.1);
                let lean = Vec3::new(r.range(-0.15, 0.15), 0.0, r.range(-0.15, 0.15)) * h;
                s.tube(foot, foot + UP * h + lean, rod, tex, d);
                tallest = tallest.max(h);
            }
            tallest
        }
        1 => {
            let half = scale * Vec3::new(r.range(0.15, 0.35), r.range(0.15, 0.35), r.range(0.15, 0.35));
            let c = at + UP * half.y;
            let corner = |i: u32| {
                c + Vec3::new(
                    if i & 1 == 0 { -half.x } else { half.x },
                    if i & 2 == 0 { -half.y } else { half.y },
                    if i & 4 == 0 { -half.z } else { half.z },
                )
            };
            // The 12 edges: corner pairs that differ in one bit.
            for i in 0..8u32 {
                for bit in [1, 2, 4] {
                    if i & bit == 0 {
                        s.tube(corner(i), corner(i | bit), rod, tex, d);
                    }
                }
            }
            2.0 * half.y
        }
        _ => {
            let (hx, hz) = (scale * r.range(0.2, 0.45), scale * r.range(0.2, 0.45));
            let h = scale * r.range(0.3, 0.6);
            let top = scale * 0.03;
            s.cuboid(at + UP * (h - top), Vec3::new(hx, top, hz), tex, d);
            for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                let foot = at + Vec3::new(sx * 0.85 * hx, 0.0, sz * 0.85 * hz);
                s.tube(foot, foot + UP * (h - 2.0 * top), 1.5 * rod, tex, d);
            }
            h + top
        }
    }
}
