//! Empty-space skipping for the viewport: the field's density on the grid of
//! its own cell corners (R + 1 points a side over the box; with a shell the
//! box holds fewer than R cells, so the grid is finer than they are), a cell
//! of that grid marked occupied when the
//! largest density at its corners reaches `sigma_min`, then grown by one cell
//! each way. A ray's samples in unmarked cells are skipped (no MLP).
//!
//! Approximate, and said so where it is used: the field is only sampled at the
//! corners, so a density peak that lies wholly inside one cell and its
//! neighbours' corners is missed. With `sigma_min = 1e-3` the skipped density
//! along the longest ray of the unit box (3.46) dims what lies behind it by at
//! most `1 - exp(-3.46e-3)`, under one 8-bit step. Training and the backward
//! never skip.

use glam::Vec3;
use rayon::prelude::*;
use ttt_scene::triplane::TriplaneField;

use crate::mesh::density_grid;

/// Which cells of a field's box may hold density.
#[derive(Clone, Debug, PartialEq)]
pub struct Occupancy {
    /// Cells per side.
    pub resolution: usize,
    pub extent: f32,
    /// `[z][y][x]`, true where the field may be dense.
    pub cells: Vec<bool>,
}

impl Occupancy {
    /// The density below which the viewport skips space: see the module note for the bound.
    pub const VIEWPORT_SIGMA: f32 = 1e-3;

    /// The occupancy of `field` on its own cell grid.
    pub fn of(field: &TriplaneField, sigma_min: f32) -> Self {
        let r = field.resolution.max(1);
        let corners = density_grid(field, r + 1);
        let n = r + 1;
        let at = |x: usize, y: usize, z: usize| corners.values[(z * n + y) * n + x];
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
        Self { resolution: r, extent: field.extent, cells }
    }

    /// Whether the cell holding `p` (inside the box) may be dense.
    #[inline]
    pub fn occupied(&self, p: Vec3) -> bool {
        let r = self.resolution;
        let cell = |v: f32| ((((v / self.extent) + 1.0) * 0.5 * r as f32) as isize).clamp(0, r as isize - 1) as usize;
        self.cells[(cell(p.z) * r + cell(p.y)) * r + cell(p.x)]
    }

    /// The share of cells marked occupied.
    pub fn fraction(&self) -> f64 {
        self.cells.iter().filter(|&&c| c).count() as f64 / self.cells.len().max(1) as f64
    }
}
