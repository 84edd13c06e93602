//! Surface textures: colour as a function of 2D surface coordinates (units of
//! length on the surface). The classic set (solid, checks, stripes, gradient)
//! keeps its random draws; the capture-like scenes add fractal value noise and
//! Voronoi cells, rotated checks and bands, at frequencies from a few cycles
//! per scene to a few per object.

use glam::{Vec2, Vec3};

use super::Rng;

/// A surface texture.
#[derive(Clone, Copy, Debug)]
pub(super) enum Texture {
    Solid(Vec3),
    Checker(Vec3, Vec3, f32),
    Stripes(Vec3, Vec3, f32),
    Gradient(Vec3, Vec3),
    /// Checks or bands (`bands`) of `freq` cycles per unit, turned by `angle`.
    Pattern {
        a: Vec3,
        b: Vec3,
        freq: f32,
        angle: f32,
        bands: bool,
    },
    /// Fractal value noise between two colours: `freq` lattice cells per unit at the first octave.
    Noise {
        a: Vec3,
        b: Vec3,
        freq: f32,
        octaves: u32,
        seed: u32,
    },
    /// Voronoi cells of `freq` per unit, each a colour between `a` and `b`, with dark borders.
    Cells {
        a: Vec3,
        b: Vec3,
        freq: f32,
        seed: u32,
    },
}

/// A 32-bit hash of a lattice point (a few rounds of multiply-xorshift).
fn hash(x: i32, y: i32, seed: u32) -> u32 {
    let mut h =
        (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    h = h.wrapping_mul(0x27d4_eb2d);
    h ^ (h >> 16)
}

/// A hash as a number in [0, 1).
fn unit(h: u32) -> f32 {
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Value noise in [0, 1): lattice values blended with a smoothstep.
fn value_noise(p: Vec2, seed: u32) -> f32 {
    let (i, f) = (p.floor(), p - p.floor());
    let (x, y) = (i.x as i32, i.y as i32);
    let s = f * f * (Vec2::splat(3.0) - 2.0 * f);
    let at = |dx, dy| unit(hash(x + dx, y + dy, seed));
    let top = at(0, 0) + (at(1, 0) - at(0, 0)) * s.x;
    let bottom = at(0, 1) + (at(1, 1) - at(0, 1)) * s.x;
    top + (bottom - top) * s.y
}

/// Octaves of value noise (each twice the frequency, half the weight), normalised to [0, 1).
fn fractal_noise(p: Vec2, octaves: u32, seed: u32) -> f32 {
    let (mut sum, mut weight, mut total, mut q) = (0.0, 1.0, 0.0, p);
    for o in 0..octaves.max(1) {
        sum += weight * value_noise(q, seed.wrapping_add(o * 101));
        total += weight;
        weight *= 0.5;
        q *= 2.0;
    }
    sum / total
}

/// The nearest and second-nearest distances to jittered cell points, and the nearest cell's hash.
fn cells(p: Vec2, seed: u32) -> (f32, f32, u32) {
    let (i, j) = (p.x.floor() as i32, p.y.floor() as i32);
    let (mut d1, mut d2, mut id) = (f32::MAX, f32::MAX, 0);
    for dy in -1..=1 {
        for dx in -1..=1 {
            let h = hash(i + dx, j + dy, seed);
            let point = Vec2::new((i + dx) as f32 + unit(h), (j + dy) as f32 + unit(h.rotate_left(16)));
            let d = point.distance(p);
            if d < d1 {
                (d2, d1, id) = (d1, d, h);
            } else if d < d2 {
                d2 = d;
            }
        }
    }
    (d1, d2, id)
}

impl Texture {
    /// One of the classic four (the draws the classic scenes were generated with).
    pub(super) fn random(r: &mut Rng) -> Self {
        let (a, b) = (r.color(), r.color());
        match r.pick(4) {
            0 => Self::Solid(a),
            1 => Self::Checker(a, b, r.range(3.0, 9.0)),
            2 => Self::Stripes(a, b, r.range(3.0, 12.0)),
            _ => Self::Gradient(a, b),
        }
    }

    /// Any texture, at a frequency drawn log-uniformly from `freq` (cycles per unit).
    pub(super) fn random_rich(r: &mut Rng, freq: (f32, f32)) -> Self {
        let (a, b) = (r.color(), r.color());
        let f = (freq.0.ln() + (freq.1.ln() - freq.0.ln()) * r.f()).exp();
        let seed = r.pick(1 << 30) as u32;
        match r.pick(10) {
            0 => Self::Solid(a),
            1 => Self::Gradient(a, b),
            2 | 3 => Self::Pattern { a, b, freq: f, angle: r.range(0.0, std::f32::consts::PI), bands: r.pick(2) == 0 },
            4..=6 => Self::Noise { a, b, freq: f, octaves: 1 + r.pick(4) as u32, seed },
            _ => Self::Cells { a, b, freq: f, seed },
        }
    }

    /// The colour at surface coordinates (u, v).
    pub(super) fn at(&self, u: f32, v: f32) -> Vec3 {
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
            Self::Pattern { a, b, freq, angle, bands } => {
                let (s, c) = angle.sin_cos();
                let (x, y) = ((c * u - s * v) * freq, (s * u + c * v) * freq);
                let odd = if bands { x.floor() as i64 % 2 } else { (x.floor() as i64 + y.floor() as i64) % 2 };
                if odd == 0 {
                    a
                } else {
                    b
                }
            }
            Self::Noise { a, b, freq, octaves, seed } => {
                a.lerp(b, fractal_noise(Vec2::new(u, v) * freq, octaves, seed))
            }
            Self::Cells { a, b, freq, seed } => {
                let (d1, d2, id) = cells(Vec2::new(u, v) * freq, seed);
                let colour = a.lerp(b, unit(id));
                // A border where the two nearest points are about as near (a tenth of a cell).
                if d2 - d1 < 0.1 {
                    colour * 0.35
                } else {
                    colour
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ttt_scene::demo::SplitMix64;

    /// Mean absolute colour change between samples `step` apart along u, over a 4x4 patch.
    fn roughness(t: &Texture, step: f32) -> f32 {
        let mut sum = 0.0;
        let mut n = 0;
        for i in 0..64 {
            for j in 0..64 {
                let (u, v) = (i as f32 / 16.0, j as f32 / 16.0);
                sum += (t.at(u + step, v) - t.at(u, v)).abs().element_sum();
                n += 1;
            }
        }
        sum / n as f32
    }

    #[test]
    fn noise_and_cells_vary_at_their_frequency_and_stay_in_the_colours() {
        let (a, b) = (Vec3::new(0.1, 0.2, 0.3), Vec3::new(0.9, 0.8, 0.7));
        for freq in [1.0, 8.0] {
            for t in [Texture::Noise { a, b, freq, octaves: 3, seed: 5 }, Texture::Cells { a, b, freq, seed: 5 }] {
                for i in 0..500 {
                    let c = t.at(i as f32 * 0.37, i as f32 * 0.11);
                    assert!(c.cmpge(Vec3::ZERO).all() && c.cmple(b).all(), "{t:?}: {c}");
                }
            }
        }
        // A higher frequency changes more between near samples.
        let noise = |freq| Texture::Noise { a, b, freq, octaves: 1, seed: 9 };
        assert!(roughness(&noise(8.0), 0.01) > 3.0 * roughness(&noise(1.0), 0.01));
        let cell = |freq| Texture::Cells { a, b, freq, seed: 9 };
        assert!(roughness(&cell(8.0), 0.01) > 3.0 * roughness(&cell(1.0), 0.01));
        // Different seeds give different noise.
        let other = Texture::Noise { a, b, freq: 8.0, octaves: 1, seed: 10 };
        assert!((noise(8.0).at(0.3, 0.7) - other.at(0.3, 0.7)).abs().element_sum() > 1e-4);
    }

    #[test]
    fn rich_draws_cover_every_family() {
        let mut r = Rng(SplitMix64::new(1));
        let mut seen = [false; 5];
        for _ in 0..200 {
            let k = match Texture::random_rich(&mut r, (1.0, 20.0)) {
                Texture::Solid(_) => 0,
                Texture::Gradient(..) => 1,
                Texture::Pattern { .. } => 2,
                Texture::Noise { .. } => 3,
                Texture::Cells { .. } => 4,
                other => panic!("a classic texture from the rich draw: {other:?}"),
            };
            seen[k] = true;
        }
        assert_eq!(seen, [true; 5]);
    }
}
