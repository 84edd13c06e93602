//! Empty-space skipping for the viewport: the field's density at the corners
//! of a grid of R cells a side over the planes' domain (the box, and with a
//! shell the contracted space beyond it: corners in plane coordinates, so a
//! shell cell spans more of the world the farther out it lies), a cell marked
//! occupied when the largest density at its corners reaches the threshold,
//! then grown by one cell each way. A ray's samples in unmarked cells are
//! skipped (no MLP).
//!
//! Approximate, and said so where it is used: the field is only sampled at the
//! corners, so a density peak that lies wholly inside one cell and its
//! neighbours' corners is missed. The threshold is `sigma_min` scaled by the
//! box's diagonal over the longest ray a field has (the diagonal 3.46 box
//! half-sides, plus the shell's 9), so with `sigma_min = 1e-3` the skipped
//! density along any ray dims what lies behind it by at most
//! `1 - exp(-3.46e-3)`, under one 8-bit step. Training and the backward never
//! skip.

use glam::Vec3;
use rayon::prelude::*;
use ttt_scene::triplane::TriplaneField;

use ttt_scene::triplane::PointCache;

/// Which cells of a field's domain may hold density.
#[derive(Clone, Debug, PartialEq)]
pub struct Occupancy {
    /// Cells per side.
    pub resolution: usize,
    /// The field's box and shell (where a point's cell is found).
    pub extent: f32,
    pub shell: f32,
    /// `[z][y][x]`, true where the field may be dense.
    pub cells: Vec<bool>,
}

impl Occupancy {
    /// The density below which the viewport skips space: see the module note for the bound.
    pub const VIEWPORT_SIGMA: f32 = 1e-3;

    /// The occupancy of `field` on its own cell grid.
    pub fn of(field: &TriplaneField, sigma_min: f32) -> Self {
        let r = field.resolution.max(1);
        let n = r + 1;
        let diagonal = 2.0 * 3f32.sqrt();
        let longest = if field.shell > 0.0 { diagonal + shell_reach_half_sides() } else { diagonal };
        let sigma_min = sigma_min * diagonal / longest;
        let w1t = field.w1_by_channel();
        let corner = |i: usize| -1.0 + 2.0 * i as f32 / r as f32;
        let mut values = vec![0f32; n * n * n];
        values.par_chunks_mut(n * n).enumerate().for_each_init(PointCache::default, |cache, (z, slice)| {
            for (i, v) in slice.iter_mut().enumerate() {
                let c = Vec3::new(corner(i % n), corner(i / n), corner(z));
                *v = field.query_with(&w1t, field.point_at(c), cache).sigma;
            }
        });
        let at = |x: usize, y: usize, z: usize| values[(z * n + y) * n + x];
        let raw: Vec<bool> = (0..r * r * r)
            .into_par_iter()
            .map(|i| {
                let (x, y, z) = (i % r, (i / r) % r, i / (r * r));
                (0..8).any(|k| at(x + (k & 1), y + ((k >> 1) & 1), z + (k >> 2)) >= sigma_min)
            })
            .collect();
        // Grown by one cell: a surface between two cells' corners still shows.
        let get = |x: isize, y: isize, z: isize| {
            let inside = |v: isize| (0..r as isize).contains(&v);
            inside(x) && inside(y) && inside(z) && raw[(z as usize * r + y as usize) * r + x as usize]
        };
        let cells = (0..r * r * r)
            .into_par_iter()
            .map(|i| {
                let (x, y, z) = ((i % r) as isize, ((i / r) % r) as isize, (i / (r * r)) as isize);
                (0..27).any(|k| get(x + k % 3 - 1, y + (k / 3) % 3 - 1, z + k / 9 - 1))
            })
            .collect();
        Self { resolution: r, extent: field.extent, shell: field.shell, cells }
    }

    /// Whether the cell holding `p` may be dense (points past the planes' edge fall in its cells).
    #[inline]
    pub fn occupied(&self, p: Vec3) -> bool {
        let r = self.resolution;
        let c = ttt_scene::triplane::contract(p, self.extent, self.shell);
        let cell = |v: f32| (((v + 1.0) * 0.5 * r as f32) as isize).clamp(0, r as isize - 1) as usize;
        self.cells[(cell(c.z) * r + cell(c.y)) * r + cell(c.x)]
    }

    /// The share of cells marked occupied.
    pub fn fraction(&self) -> f64 {
        self.cells.iter().filter(|&&c| c).count() as f64 / self.cells.len().max(1) as f64
    }
}

/// How far the shell's samples reach past the box, in box half-sides.
fn shell_reach_half_sides() -> f32 {
    crate::shell_t(0.0, 1.0, crate::SHELL_REACH)
}
