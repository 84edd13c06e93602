//! Surfaces sampled as surfels (position, normal, size, albedo): the classic
//! primitives (quads, spheres, cylinders, boxes), and for the capture-like
//! scenes superquadrics, tubes of any axis (thin rods, legs, frames) and
//! height-field terrain. Shading turns surfels into Gaussians (`shading`).

use glam::{Quat, Vec3};

use super::texture::Texture;

/// A surface sample, before shading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Surfel {
    pub p: Vec3,
    /// The outward normal, as the shape gives it (unit for every shape here).
    pub n: Vec3,
    /// Radius of the flat Gaussian in the surface (its thickness is 0.15 of it).
    pub size: f32,
    pub albedo: Vec3,
    /// Index of the material (specular term) in the scene's list.
    pub material: usize,
}

/// Surfels being built, with the material new ones get.
#[derive(Default)]
pub(super) struct Surfels {
    pub list: Vec<Surfel>,
    pub material: usize,
}

/// A height field's height above its base at (x, z): fractal sines, zero mean.
#[derive(Clone, Copy, Debug)]
pub(super) struct Terrain {
    pub amplitude: f32,
    pub freq: f32,
    pub phase: [f32; 4],
}

impl Terrain {
    pub(super) fn height(&self, x: f32, z: f32) -> f32 {
        let [a, b, c, d] = self.phase;
        let f = self.freq;
        self.amplitude
            * (0.5 * (f * x + a).sin() * (f * 0.8 * z + b).cos()
                + 0.3 * (2.1 * f * x - 1.3 * f * z + c).sin()
                + 0.2 * (4.3 * f * z + 0.7 * f * x + d).sin())
    }
}

impl Surfels {
    pub(super) fn splat(&mut self, p: Vec3, n: Vec3, size: f32, albedo: Vec3) {
        self.list.push(Surfel { p, n, size, albedo, material: self.material });
    }

    /// The ground disc of radius 1.6 at y = 0, facing up (-y): 2500 splats on a sunflower spiral.
    pub(super) fn ground_disc(&mut self, tex: Texture) {
        let nd = 2500;
        for i in 0..nd {
            let rr = 1.6 * ((i as f32 + 0.5) / nd as f32).sqrt();
            let a = i as f32 * 2.399_963;
            let p = Vec3::new(rr * a.cos(), 0.0, rr * a.sin());
            self.splat(p, Vec3::NEG_Y, 0.04, tex.at(p.x + 2.0, p.z + 2.0));
        }
    }

    /// A rectangle `origin + a*u + b*v` for u, v in [0, 1], `density` samples per unit length.
    pub(super) fn quad(&mut self, origin: Vec3, a: Vec3, b: Vec3, tex: Texture, density: f32) {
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

    pub(super) fn sphere(&mut self, c: Vec3, r: f32, tex: Texture, density: f32) {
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

    /// An upright cylinder (its side around the world y axis) of height `h` along `up`, capped on top.
    pub(super) fn cylinder(&mut self, base: Vec3, r: f32, h: f32, tex: Texture, density: f32, up: Vec3) {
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
    pub(super) fn cuboid(&mut self, c: Vec3, half: Vec3, tex: Texture, density: f32) {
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

    /// A tube of radius `r` from `a` to `b` (any axis, no caps): rods, legs, frames. At least
    /// 6 samples around, so a thin rod is a ring of small splats.
    pub(super) fn tube(&mut self, a: Vec3, b: Vec3, r: f32, tex: Texture, density: f32) {
        let axis = b - a;
        let len = axis.length();
        if len < 1e-6 {
            return;
        }
        let w = axis / len;
        let (e1, e2) = w.any_orthonormal_pair();
        let na = ((std::f32::consts::TAU * r * density) as usize).max(6);
        let nl = ((len * density) as usize).max(2);
        let size = 0.75 * (std::f32::consts::TAU * r / na as f32).max(len / nl as f32).min(4.0 * r);
        // Rows of splats closer than their size along the axis when the ring is coarse.
        let nl = nl.max((len / (1.2 * size)).ceil() as usize);
        for i in 0..na {
            let t = (i as f32 + 0.5) / na as f32 * std::f32::consts::TAU;
            let d = e1 * t.cos() + e2 * t.sin();
            for j in 0..nl {
                let s = (j as f32 + 0.5) / nl as f32;
                self.splat(a + axis * s + d * r, d, size, tex.at(i as f32 / na as f32, s * len));
            }
        }
    }

    /// A superquadric of semi-axes `radii` and exponents `e1` (latitude, along y) and `e2`
    /// (longitude, in x-z), turned by `rot` about its centre `c`: boxes (small exponents) to
    /// ellipsoids (1) to pinched shapes (2). Its inside-outside function
    /// `F = (|x/a|^(2/e2) + |z/c|^(2/e2))^(e2/e1) + |y/b|^(2/e1)` is homogeneous, so a
    /// direction `d` meets the surface at `F(d)^(-e1/2) d`: directions uniform on the sphere,
    /// projected so, each surfel sized by the area it stands for (`t^2 / cos` of the angle
    /// between `d` and the normal), and the normal the gradient of `F`.
    pub(super) fn superquadric(
        &mut self,
        c: Vec3,
        radii: Vec3,
        (e1, e2): (f32, f32),
        rot: Quat,
        tex: Texture,
        density: f32,
    ) {
        let f = |p: Vec3| {
            let q = (p / radii).abs().max(Vec3::splat(1e-9));
            (q.x.powf(2.0 / e2) + q.z.powf(2.0 / e2)).powf(e2 / e1) + q.y.powf(2.0 / e1)
        };
        let gradient = |p: Vec3| {
            let q = (p / radii).abs().max(Vec3::splat(1e-6));
            let g = q.x.powf(2.0 / e2) + q.z.powf(2.0 / e2);
            let side = g.powf(e2 / e1 - 1.0);
            Vec3::new(
                side * q.x.powf(2.0 / e2 - 1.0) * p.x.signum() / radii.x,
                q.y.powf(2.0 / e1 - 1.0) * p.y.signum() / radii.y,
                side * q.z.powf(2.0 / e2 - 1.0) * p.z.signum() / radii.z,
            )
            .normalize_or_zero()
        };
        // (point, normal, area per unit solid angle) where direction d meets the surface.
        let meet = |d: Vec3| {
            let t = f(d).powf(-0.5 * e1);
            let p = d * t;
            let n = gradient(p);
            (p, n, t * t / n.dot(d).max(0.05))
        };
        let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
        let direction = |i: usize, count: usize| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / count as f32;
            let rr = (1.0 - y * y).sqrt();
            Vec3::new(rr * (golden * i as f32).cos(), y, rr * (golden * i as f32).sin())
        };
        // The area by quadrature, then as many directions as it needs at `density`.
        let probe = 2000;
        let area: f32 =
            (0..probe).map(|i| meet(direction(i, probe)).2).sum::<f32>() * 4.0 * std::f32::consts::PI / probe as f32;
        let count = ((area * density * density) as usize).max(64);
        let solid = 4.0 * std::f32::consts::PI / count as f32;
        let r = radii.max_element();
        for i in 0..count {
            let d = direction(i, count);
            let (p, n, per_sr) = meet(d);
            if n == Vec3::ZERO {
                continue;
            }
            let size = (0.8 * (per_sr * solid).sqrt()).clamp(0.3 / density, 2.0 / density);
            let (u, v) = (d.z.atan2(d.x) / std::f32::consts::TAU * 2.0 * std::f32::consts::PI * r, p.y);
            self.splat(c + rot * p, rot * n, size, tex.at(u, v));
        }
    }

    /// Terrain over the square of half-side `half` around `centre` (in x and z), heights along
    /// `-y` (up) from `terrain`, normals from its slope.
    pub(super) fn height_field(&mut self, centre: Vec3, half: f32, terrain: &Terrain, tex: Texture, density: f32) {
        let n = ((2.0 * half * density).ceil() as usize).max(2);
        let step = 2.0 * half / n as f32;
        let e = 0.25 * step;
        for i in 0..n {
            for j in 0..n {
                let (x, z) = (-half + (i as f32 + 0.5) * step, -half + (j as f32 + 0.5) * step);
                let h = terrain.height(x, z);
                let (hx, hz) = (
                    (terrain.height(x + e, z) - terrain.height(x - e, z)) / (2.0 * e),
                    (terrain.height(x, z + e) - terrain.height(x, z - e)) / (2.0 * e),
                );
                // Up is -y: the surface y = -h(x, z) has the upward normal (hx, -1, hz) normalised.
                let n = Vec3::new(hx, -1.0, hz).normalize();
                let slope = (1.0 + hx * hx + hz * hz).sqrt();
                let p = centre + Vec3::new(x, -h, z);
                self.splat(p, n, 0.75 * step * slope.min(3.0), tex.at(x + half, z + half));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn superquadric_surfels_lie_on_the_surface_with_outward_normals() {
        let tex = Texture::Solid(Vec3::splat(0.5));
        for (e1, e2) in [(1.0, 1.0), (0.3, 0.3), (2.0, 0.6)] {
            let mut s = Surfels::default();
            let radii = Vec3::new(0.3, 0.5, 0.2);
            s.superquadric(Vec3::ZERO, radii, (e1, e2), Quat::IDENTITY, tex, 30.0);
            assert!(s.list.len() > 200);
            for sf in &s.list {
                // The implicit form: (|x/a|^(2/e2) + |z/c|^(2/e2))^(e2/e1) + |y/b|^(2/e1) = 1.
                let q = sf.p / radii;
                let f = (q.x.abs().powf(2.0 / e2) + q.z.abs().powf(2.0 / e2)).powf(e2 / e1) + q.y.abs().powf(2.0 / e1);
                assert!((f - 1.0).abs() < 1e-3, "({e1}, {e2}): {:?} gives {f}", sf.p);
                assert!((sf.n.length() - 1.0).abs() < 1e-4);
                // Outward: the normal points away from the centre.
                assert!(sf.n.dot(sf.p) > 0.0, "({e1}, {e2}): {:?} {:?}", sf.p, sf.n);
            }
        }
    }

    #[test]
    fn a_tube_circles_its_axis_and_a_height_field_follows_its_terrain() {
        let tex = Texture::Solid(Vec3::splat(0.5));
        let mut s = Surfels::default();
        let (a, b) = (Vec3::new(0.1, 0.2, 0.3), Vec3::new(0.5, -0.4, 0.9));
        s.tube(a, b, 0.01, tex, 28.0);
        let w = (b - a).normalize();
        assert!(s.list.len() >= 6 * 2);
        for sf in &s.list {
            let along = (sf.p - a).dot(w);
            let off = (sf.p - a) - w * along;
            assert!((off.length() - 0.01).abs() < 1e-5 && along > 0.0 && along < (b - a).length());
            assert!(sf.n.dot(off) > 0.0 && sf.n.dot(w).abs() < 1e-4);
        }
        let terrain = Terrain { amplitude: 0.2, freq: 3.0, phase: [0.1, 0.2, 0.3, 0.4] };
        let mut s = Surfels::default();
        s.height_field(Vec3::ZERO, 1.0, &terrain, tex, 20.0);
        assert_eq!(s.list.len(), 40 * 40);
        for sf in &s.list {
            assert!((sf.p.y + terrain.height(sf.p.x, sf.p.z)).abs() < 1e-6);
            assert!(sf.n.y < 0.0, "terrain normals point up (-y)");
        }
    }
}
