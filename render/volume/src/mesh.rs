//! A triplane field's surface: its density sampled on a grid over the box,
//! marching cubes at a density threshold (`ttt_scene::mesh`), and each
//! vertex coloured by the field's colour MLP there (the colour is not
//! view-dependent, so one colour per vertex is the field's own). Only the box
//! is meshed: a field's shell (space beyond the box, contracted) holds a
//! room's far walls or a capture's background, not the object.

use glam::Vec3;
use rayon::prelude::*;
use ttt_scene::mesh::{marching_cubes, ScalarGrid, TriangleMesh};
use ttt_scene::triplane::{PointCache, TriplaneField};

/// Grid and threshold of a mesh extraction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeshSettings {
    /// Grid points per side of the box.
    pub resolution: usize,
    /// The density the surface passes through.
    pub threshold: f32,
}

impl Default for MeshSettings {
    /// 128 points a side; density 5 (at 64 samples across the unit box, one step of it absorbs 15 %).
    fn default() -> Self {
        Self { resolution: 128, threshold: 5.0 }
    }
}

/// The density of `field` on a `n^3` grid spanning its box (parallel over slices).
pub fn density_grid(field: &TriplaneField, n: usize) -> ScalarGrid {
    let n = n.max(2);
    let e = field.extent;
    let spacing = 2.0 * e / (n - 1) as f32;
    let origin = Vec3::splat(-e);
    let w1t = field.w1_by_channel();
    let mut values = vec![0f32; n * n * n];
    values.par_chunks_mut(n * n).enumerate().for_each_init(PointCache::default, |cache, (z, slice)| {
        for (i, v) in slice.iter_mut().enumerate() {
            let p = origin + spacing * Vec3::new((i % n) as f32, (i / n) as f32, z as f32);
            *v = field.query_with(&w1t, p, cache).sigma;
        }
    });
    ScalarGrid { dims: [n, n, n], origin, spacing, values }
}

/// The surface of `field` where its density crosses `settings.threshold`, vertex-coloured.
pub fn extract_mesh(field: &TriplaneField, settings: &MeshSettings) -> TriangleMesh {
    let grid = density_grid(field, settings.resolution);
    let mut mesh = marching_cubes(&grid, settings.threshold);
    let w1t = field.w1_by_channel();
    mesh.colors = mesh
        .positions
        .par_iter()
        .map_init(PointCache::default, |cache, p| field.query_with(&w1t, Vec3::from(*p), cache).rgb)
        .collect();
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A field built to be an octahedron: plane XY holds x in channel 0 and y in channel 1,
    /// plane YZ z in channel 2; ReLU pairs give |x|, |y|, |z|; the density pre-activation is
    /// 12 - 20 (|x| + |y| + |z|), dense near the centre.
    #[test]
    fn a_dense_octahedron_gives_a_closed_coloured_surface() {
        let (r, c, h) = (32, 3, 6);
        let mut f = TriplaneField::from_packed(&vec![0.0; TriplaneField::packed_len(r, c, h)], r, c, h, 1.0);
        for row in 0..r {
            for col in 0..r {
                let at = |p: usize| ((p * r + row) * r + col) * c;
                let (u, v) = ((col as f32 + 0.5) / r as f32 * 2.0 - 1.0, (row as f32 + 0.5) / r as f32 * 2.0 - 1.0);
                let xy = at(0);
                f.planes[xy] = u;
                f.planes[xy + 1] = v;
                let yz = at(2);
                f.planes[yz + 2] = v; // YZ: row axis z
            }
        }
        for k in 0..3 {
            f.mlp.w1[(2 * k) * c + k] = 1.0;
            f.mlp.w1[(2 * k + 1) * c + k] = -1.0;
        }
        f.mlp.w2[..h].iter_mut().for_each(|w| *w = -20.0);
        f.mlp.b2 = vec![12.0, 1.0, 0.0, -1.0];
        let mesh = extract_mesh(&f, &MeshSettings { resolution: 48, threshold: 5.0 });
        assert!(mesh.triangle_count() > 100);
        assert!(mesh.volume() > 0.0);
        // Colour: sigmoid(1, 0, -1) everywhere.
        let want = [1f32, 0.0, -1.0].map(|x| 1.0 / (1.0 + (-x).exp()));
        assert!(mesh.colors.iter().all(|c| (0..3).all(|k| (c[k] - want[k]).abs() < 1e-5)));
        // Every vertex where the density is the threshold.
        let mut cache = PointCache::default();
        let w1t = f.w1_by_channel();
        let worst = mesh
            .positions
            .iter()
            .map(|p| (f.query_with(&w1t, Vec3::from(*p), &mut cache).sigma - 5.0).abs())
            .fold(0f32, f32::max);
        assert!(worst < 1.0, "density at the vertices is off the threshold by {worst}");
    }
}
