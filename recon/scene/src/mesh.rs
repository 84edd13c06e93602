//! Triangle meshes (what a triplane field exports as) and marching cubes on
//! a scalar grid.
//!
//! The marching cubes here builds each cube's polygons from its faces instead
//! of the usual 256-case table: on every face, walking its corners
//! counter-clockwise as seen from outside the cube, each crossing into the
//! inside (value above the threshold) is joined to the next crossing out, so
//! inside corners of an ambiguous face are cut off separately; both cubes
//! sharing a face make the same choice, so the surface is watertight. The
//! face segments chain into closed loops around the cube's crossed edges,
//! each fanned into triangles wound counter-clockwise seen from outside (the
//! low side). Vertices sit on grid edges (linear interpolation) and are
//! shared by every cube around their edge.

use std::collections::HashMap;

use glam::Vec3;

/// An indexed triangle mesh with per-vertex normals and colours.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    pub positions: Vec<[f32; 3]>,
    /// Unit normals pointing out of the solid.
    pub normals: Vec<[f32; 3]>,
    /// Linear RGB in [0, 1].
    pub colors: Vec<[f32; 3]>,
    /// Three vertex indices per triangle, counter-clockwise seen from outside.
    pub indices: Vec<u32>,
}

impl TriangleMesh {
    /// Triangles.
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }

    /// The mesh as Gaussians the splat renderers draw: one flat, opaque splat per triangle
    /// (at its centroid, in its plane, as wide as the triangle's spread along its two
    /// principal axes there, thin across), coloured by the mean of its vertices' colours
    /// (grey without any). An approximation for viewing, not a conversion: edges are soft.
    pub fn to_splats(&self) -> crate::GaussianSet {
        let mut set = crate::GaussianSet::empty(0);
        for tri in self.indices.chunks_exact(3) {
            let v = [0, 1, 2].map(|k| glam::Vec3::from(self.positions[tri[k] as usize]));
            let n = (v[1] - v[0]).cross(v[2] - v[0]);
            if n.length_squared() <= f32::MIN_POSITIVE {
                continue;
            }
            let centre = (v[0] + v[1] + v[2]) / 3.0;
            // The spread of the triangle's vertices in its plane (the splat's std is then
            // twice the area's own, 1/12 of the vertices' sum: smaller ones leave the gaps
            // between neighbours visible): principal axes and spreads.
            let (u0, normal) = ((v[1] - v[0]).normalize(), n.normalize());
            let u1 = normal.cross(u0);
            let (mut a, mut b, mut c) = (0f32, 0f32, 0f32);
            for p in v {
                let d = p - centre;
                let (x, y) = (d.dot(u0), d.dot(u1));
                (a, b, c) = (a + x * x / 3.0, b + x * y / 3.0, c + y * y / 3.0);
            }
            let angle = 0.5 * (2.0 * b).atan2(a - c);
            let mid = 0.5 * (a + c);
            let radius = (0.25 * (a - c) * (a - c) + b * b).sqrt();
            let (major, minor) = ((mid + radius).max(0.0).sqrt(), (mid - radius).max(0.0).sqrt());
            let axis = u0 * angle.cos() + u1 * angle.sin();
            let rot = glam::Quat::from_mat3(&glam::Mat3::from_cols(axis, normal.cross(axis), normal));
            let floor = 1e-3 * major.max(1e-6);
            set.means.push(centre.into());
            set.log_scales.push([major.max(floor).ln(), minor.max(floor).ln(), floor.ln()]);
            set.rotations.push([rot.w, rot.x, rot.y, rot.z]);
            set.opacity_logits.push(6.0);
            let rgb = if self.colors.len() == self.positions.len() {
                tri.iter().fold([0f32; 3], |acc, &i| {
                    let c = self.colors[i as usize];
                    [acc[0] + c[0] / 3.0, acc[1] + c[1] / 3.0, acc[2] + c[2] / 3.0]
                })
            } else {
                [0.7; 3]
            };
            set.sh.push(rgb.map(crate::sh::rgb_to_sh_dc));
        }
        set
    }

    /// Total area.
    pub fn area(&self) -> f64 {
        self.triangles().map(|[a, b, c]| 0.5 * (b - a).cross(c - a).length() as f64).sum()
    }

    /// Enclosed volume (divergence theorem; positive when the triangles face outwards).
    pub fn volume(&self) -> f64 {
        self.triangles().map(|[a, b, c]| a.dot(b.cross(c)) as f64 / 6.0).sum()
    }

    fn triangles(&self) -> impl Iterator<Item = [Vec3; 3]> + '_ {
        self.indices
            .chunks_exact(3)
            .map(|t| t.iter().map(|&i| Vec3::from(self.positions[i as usize])).collect::<Vec<_>>())
            .map(|v| [v[0], v[1], v[2]])
    }
}

/// A scalar grid: `values[(z * ny + y) * nx + x]` at `origin + spacing * (x, y, z)`.
#[derive(Clone, Debug)]
pub struct ScalarGrid {
    pub dims: [usize; 3],
    pub origin: Vec3,
    pub spacing: f32,
    pub values: Vec<f32>,
}

impl ScalarGrid {
    fn at(&self, x: usize, y: usize, z: usize) -> f32 {
        self.values[(z * self.dims[1] + y) * self.dims[0] + x]
    }

    /// The point of grid coordinates (x, y, z).
    pub fn point(&self, x: f32, y: f32, z: f32) -> Vec3 {
        self.origin + self.spacing * Vec3::new(x, y, z)
    }

    /// The gradient at grid coordinates (central differences, one-sided at the border;
    /// trilinear between grid points would be smoother, this is what the normals need).
    fn gradient(&self, p: [usize; 3]) -> Vec3 {
        let d = |axis: usize| {
            let (mut lo, mut hi) = (p, p);
            lo[axis] = p[axis].saturating_sub(1);
            hi[axis] = (p[axis] + 1).min(self.dims[axis] - 1);
            let span = (hi[axis] - lo[axis]).max(1) as f32 * self.spacing;
            (self.at(hi[0], hi[1], hi[2]) - self.at(lo[0], lo[1], lo[2])) / span
        };
        Vec3::new(d(0), d(1), d(2))
    }
}

/// Corner `i` of a cube: offsets (i & 1, i >> 1 & 1, i >> 2 & 1).
const fn corner(i: usize) -> [usize; 3] {
    [i & 1, (i >> 1) & 1, (i >> 2) & 1]
}

/// The six faces as their corners, counter-clockwise seen from outside the cube.
const FACES: [[usize; 4]; 6] = [
    [0, 4, 6, 2], // x = 0
    [1, 3, 7, 5], // x = 1
    [0, 1, 5, 4], // y = 0
    [2, 6, 7, 3], // y = 1
    [0, 2, 3, 1], // z = 0
    [4, 5, 7, 6], // z = 1
];

/// The iso-surface `value = threshold` of `grid`, the inside where value > threshold.
pub fn marching_cubes(grid: &ScalarGrid, threshold: f32) -> TriangleMesh {
    let [nx, ny, nz] = grid.dims;
    let mut mesh = TriangleMesh::default();
    // Vertex of each crossed grid edge, keyed by (lower grid point, axis).
    let mut vertex_of: HashMap<([usize; 3], usize), u32> = HashMap::new();
    let mut vertex = |mesh: &mut TriangleMesh, a: [usize; 3], b: [usize; 3]| -> u32 {
        let axis = (0..3).find(|&k| a[k] != b[k]).unwrap_or(0);
        let (lo, hi) = if a[axis] < b[axis] { (a, b) } else { (b, a) };
        *vertex_of.entry((lo, axis)).or_insert_with(|| {
            let (vl, vh) = (grid.at(lo[0], lo[1], lo[2]), grid.at(hi[0], hi[1], hi[2]));
            let t = ((threshold - vl) / (vh - vl)).clamp(0.0, 1.0);
            let mut q = [lo[0] as f32, lo[1] as f32, lo[2] as f32];
            q[axis] += t;
            let g = grid.gradient(lo).lerp(grid.gradient(hi), t);
            // Outward: down the gradient of a value that is high inside.
            let n = (-g).normalize_or_zero();
            mesh.positions.push(grid.point(q[0], q[1], q[2]).to_array());
            mesh.normals.push(n.to_array());
            mesh.colors.push([1.0; 3]);
            (mesh.positions.len() - 1) as u32
        })
    };
    if nx < 2 || ny < 2 || nz < 2 {
        return mesh;
    }
    for z in 0..nz - 1 {
        for y in 0..ny - 1 {
            for x in 0..nx - 1 {
                let pos = |c: usize| {
                    let o = corner(c);
                    [x + o[0], y + o[1], z + o[2]]
                };
                let inside: [bool; 8] = std::array::from_fn(|c| {
                    let p = pos(c);
                    grid.at(p[0], p[1], p[2]) > threshold
                });
                if inside.iter().all(|&i| i) || inside.iter().all(|&i| !i) {
                    continue;
                }
                // Directed segments between crossed edges (edges as sorted corner pairs).
                let mut next: Vec<((usize, usize), (usize, usize))> = Vec::new();
                let edge = |a: usize, b: usize| (a.min(b), a.max(b));
                for face in FACES {
                    let crossings: Vec<(usize, bool)> = (0..4)
                        .filter(|&k| inside[face[k]] != inside[face[(k + 1) % 4]])
                        .map(|k| (k, inside[face[(k + 1) % 4]]))
                        .collect();
                    for (i, &(k, enters)) in crossings.iter().enumerate() {
                        if enters {
                            let (k2, _) = crossings[(i + 1) % crossings.len()];
                            next.push((edge(face[k], face[(k + 1) % 4]), edge(face[k2], face[(k2 + 1) % 4])));
                        }
                    }
                }
                // Chain into loops and fan each one.
                let mut used = vec![false; next.len()];
                for start in 0..next.len() {
                    if used[start] {
                        continue;
                    }
                    let mut ring = Vec::new();
                    let mut at = start;
                    while !used[at] {
                        used[at] = true;
                        ring.push(next[at].0);
                        let to = next[at].1;
                        match next.iter().position(|s| s.0 == to) {
                            Some(n) => at = n,
                            None => break,
                        }
                    }
                    let ids: Vec<u32> = ring.iter().map(|&(a, b)| vertex(&mut mesh, pos(a), pos(b))).collect();
                    for i in 1..ids.len().saturating_sub(1) {
                        mesh.indices.extend_from_slice(&[ids[0], ids[i], ids[i + 1]]);
                    }
                }
            }
        }
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere_grid(n: usize, radius: f32) -> ScalarGrid {
        let spacing = 2.0 / (n - 1) as f32;
        let origin = Vec3::splat(-1.0);
        let mut values = Vec::with_capacity(n * n * n);
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let p = origin + spacing * Vec3::new(x as f32, y as f32, z as f32);
                    values.push(radius - p.length());
                }
            }
        }
        ScalarGrid { dims: [n, n, n], origin, spacing, values }
    }

    #[test]
    fn a_mesh_shows_as_one_flat_splat_per_triangle_in_its_plane() {
        let mesh = marching_cubes(&sphere_grid(24, 0.6), 0.0);
        let set = mesh.to_splats();
        assert_eq!(set.len(), mesh.triangle_count());
        for i in (0..set.len()).step_by(17) {
            let m = glam::Vec3::from(set.means[i]);
            assert!((m.length() - 0.6).abs() < 0.03, "a splat off the surface: {m}");
            // The thin axis (local z) is the surface normal, here the radial direction.
            let r = crate::gaussians::quat_to_matrix(set.rotations[i]);
            let z = glam::Vec3::new(r[0][2], r[1][2], r[2][2]);
            assert!(z.normalize().dot(m.normalize()).abs() > 0.95, "thin axis {z} at {m}");
            let s = set.log_scales[i].map(f32::exp);
            assert!(s[2] < 0.01 * s[0] && s[1] <= s[0] && s[0] < 0.1, "{s:?}");
        }
    }

    #[test]
    fn a_sphere_comes_out_with_its_area_and_volume_within_two_percent() {
        let r = 0.7f32;
        let mesh = marching_cubes(&sphere_grid(64, r), 0.0);
        let (area, volume) = (mesh.area(), mesh.volume());
        let (a0, v0) =
            (4.0 * std::f64::consts::PI * (r as f64).powi(2), 4.0 / 3.0 * std::f64::consts::PI * (r as f64).powi(3));
        assert!((area / a0 - 1.0).abs() < 0.02, "area {area} vs {a0}");
        assert!((volume / v0 - 1.0).abs() < 0.02, "volume {volume} vs {v0} (negative: inward-facing)");
        // Every vertex on the sphere, normals pointing out.
        for (p, n) in mesh.positions.iter().zip(&mesh.normals) {
            let p = Vec3::from(*p);
            assert!((p.length() - r).abs() < 0.01, "{p}");
            assert!(Vec3::from(*n).dot(p.normalize()) > 0.95);
        }
    }

    #[test]
    fn the_surface_is_closed_every_edge_shared_by_two_triangles_in_opposite_directions() {
        // Two blobs and a saddle make ambiguous faces.
        let n = 24;
        let spacing = 2.0 / (n - 1) as f32;
        let origin = Vec3::splat(-1.0);
        let mut values = Vec::new();
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let p = origin + spacing * Vec3::new(x as f32, y as f32, z as f32);
                    let a = 0.35 - (p - Vec3::new(-0.3, 0.1, 0.0)).length();
                    let b = 0.3 - (p - Vec3::new(0.33, -0.1, 0.05)).length();
                    values.push(a.max(b) + 0.02 * (7.0 * p.x).sin() * (5.0 * p.y).cos());
                }
            }
        }
        let mesh = marching_cubes(&ScalarGrid { dims: [n, n, n], origin, spacing, values }, 0.0);
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in mesh.indices.chunks_exact(3) {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_default() += if a < b { 1 } else { -1 };
            }
        }
        assert!(mesh.triangle_count() > 100);
        assert!(edges.values().all(|&v| v == 0), "open or inconsistently wound edges");
        assert!(mesh.volume() > 0.0);
    }
}
