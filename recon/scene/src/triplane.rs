//! A triplane radiance field: three axis-aligned feature planes over the box
//! `[-extent, extent]^3` of the normalised scene frame (and, with a shell,
//! over all space beyond it, contracted) and a small MLP from the combined
//! feature to density and colour (tttLRM's second decoder).
//!
//! Layout and conventions (shared by the model's token decoder, the CPU and
//! GPU renderers and the mesh extraction):
//! - planes XY, XZ, YZ, in that order, each `R x R x C` (row, column, channel:
//!   a cell's features are contiguous, for the renderers' gathers):
//!   `planes[((p * R + row) * R + col) * C + c]`. A plane's column axis is its
//!   first letter (XY: column x, row y; XZ: x, z; YZ: y, z).
//! - a point p maps to `s = (p / extent + 1) / 2` in [0, 1] and to cell
//!   coordinates `s * R - 0.5` (cell centres at `(i + 0.5) / R`, as
//!   `grid_sample(align_corners=False)`), bilinear, clamped at the border.
//! - the shell (`shell > 0`): the planes span `[-(1 + shell), 1 + shell]` in
//!   units of `extent`; with `q = p / extent` and `m = |q|_inf`, points of the
//!   box (`m <= 1`) keep `q`, points beyond it are contracted to
//!   `q / m (1 + shell (1 - 1 / m))` (mip-NeRF 360's contraction in the
//!   max-norm, so the box stays a box and its cells stay square), which puts
//!   everything out to infinity in the outer `shell` of the planes. Rooms and
//!   forward-facing captures have walls and backgrounds past any box that
//!   holds the cameras; without a shell their rays would leave onto white.
//!   Then `s = (c / (1 + shell) + 1) / 2`; with `shell = 0` this is the line above.
//! - the feature is the **sum** of the three lookups: a sum keeps a gradient
//!   into every plane wherever the others are small (a product vanishes there,
//!   which stalls training from the near-zero features a fresh decoder gives);
//!   the MLP makes the sum's interactions.
//! - MLP: `h = relu(W1 f + b1)` (`W1` `[H, C]`, PyTorch layout), `o = W2 h + b2`
//!   (`W2` `[4, H]`); density `softplus(o0 + DENSITY_SHIFT)`, colour `sigmoid(o1..3)`.
//! - packed as one vector for the renderer ops: planes, W1, b1, W2, b2.

use glam::{DMat4, Vec3};

use crate::camera::Camera;
use crate::mesh::TriangleMesh;

/// How far renderers sample the shell: to `u = SHELL_REACH` of `t = start + e u / (1 - u)`
/// along a ray (`start` where it leaves the box, `e` the box half-side), 9 half-sides out.
pub const SHELL_REACH: f32 = 0.9;

/// Added to the density pre-activation: a fresh field starts nearly empty (softplus(-4) ~ 0.018).
pub const DENSITY_SHIFT: f32 = -4.0;

/// The MLP from a feature to density and colour.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldMlp {
    pub hidden: usize,
    /// `[H, C]`.
    pub w1: Vec<f32>,
    pub b1: Vec<f32>,
    /// `[4, H]`.
    pub w2: Vec<f32>,
    pub b2: Vec<f32>,
}

/// Three feature planes and the MLP that reads them.
#[derive(Clone, Debug, PartialEq)]
pub struct TriplaneField {
    /// Cells per side, R.
    pub resolution: usize,
    /// Feature channels, C.
    pub channels: usize,
    /// Half the side of the box the planes span uncontracted (normalised frame).
    pub extent: f32,
    /// The contracted outer band of the planes, in units of `extent` (0: no shell, the
    /// planes end at the box).
    pub shell: f32,
    /// `[3, R, R, C]`.
    pub planes: Vec<f32>,
    pub mlp: FieldMlp,
}

/// A field with where it sits: its box lives in a normalised frame whose pose in the
/// original world is `frame` (rigid) with `scale` original units per normalised unit
/// (the prepared scene's transform), so it renders from the dataset's own cameras and
/// exports in the dataset's own frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacedField {
    pub field: TriplaneField,
    pub frame: DMat4,
    pub scale: f64,
}

impl PlacedField {
    /// A camera of the original world in the field's frame.
    pub fn camera_in_field(&self, cam: &Camera) -> Camera {
        let mut c2w = self.frame.inverse() * cam.c2w().as_dmat4();
        c2w.w_axis = (c2w.w_axis.truncate() / self.scale).extend(1.0);
        Camera::new(cam.width, cam.height, cam.intrinsics, c2w.inverse().as_mat4())
    }

    /// A mesh of the field's frame in the original world (positions scaled and moved,
    /// normals turned).
    pub fn mesh_to_world(&self, mesh: &TriangleMesh) -> TriangleMesh {
        let rot = glam::DMat3::from_mat4(self.frame);
        let mut out = mesh.clone();
        for p in &mut out.positions {
            *p = self.frame.transform_point3(glam::DVec3::from(p.map(f64::from)) * self.scale).as_vec3().to_array();
        }
        for n in &mut out.normals {
            *n = (rot * glam::DVec3::from(n.map(f64::from))).normalize_or_zero().as_vec3().to_array();
        }
        out
    }
}

/// Where `p` lands on planes over the box `[-extent, extent]^3` with `shell` beyond it, in
/// units of their half side (the module note's contraction; `shell` 0: `p / extent`).
pub fn contract(p: Vec3, extent: f32, shell: f32) -> Vec3 {
    let q = p / extent;
    if shell <= 0.0 {
        return q;
    }
    let m = q.abs().max_element();
    let c = if m > 1.0 { q * ((1.0 + shell * (1.0 - 1.0 / m)) / m) } else { q };
    c / (1.0 + shell)
}

/// The (plane, column axis, row axis) of the three planes.
pub const PLANE_AXES: [(usize, usize); 3] = [(0, 1), (0, 2), (1, 2)];

/// Bilinear weights of one lookup: four cell indices (row * R + col within a plane) and weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bilinear {
    pub index: [usize; 4],
    pub weight: [f32; 4],
}

/// What a point's evaluation keeps for its backward pass (buffers reused from point to point).
#[derive(Clone, Debug, Default)]
pub struct PointCache {
    pub taps: [Option<Bilinear>; 3],
    pub feature: Vec<f32>,
    /// Pre-activations of the hidden layer.
    pub pre: Vec<f32>,
    /// The four outputs before their activations.
    pub out: [f32; 4],
}

/// Density and colour of one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub sigma: f32,
    pub rgb: [f32; 3],
}

fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The bilinear taps of cell coordinates (u, v) on an R x R grid (clamped at the border).
pub fn bilinear(u: f32, v: f32, r: usize) -> Bilinear {
    let clamp = |x: f32| x.clamp(0.0, (r - 1) as f32);
    let (u, v) = (clamp(u), clamp(v));
    let (u0, v0) = (u.floor() as usize, v.floor() as usize);
    let (u1, v1) = ((u0 + 1).min(r - 1), (v0 + 1).min(r - 1));
    let (fu, fv) = (u - u0 as f32, v - v0 as f32);
    Bilinear {
        index: [v0 * r + u0, v0 * r + u1, v1 * r + u0, v1 * r + u1],
        weight: [(1.0 - fu) * (1.0 - fv), fu * (1.0 - fv), (1.0 - fu) * fv, fu * fv],
    }
}

impl TriplaneField {
    /// Scalars in the packed vector.
    pub fn packed_len(resolution: usize, channels: usize, hidden: usize) -> usize {
        3 * channels * resolution * resolution + hidden * channels + hidden + 4 * hidden + 4
    }

    /// From the packed vector (planes, W1, b1, W2, b2).
    pub fn from_packed(packed: &[f32], resolution: usize, channels: usize, hidden: usize, extent: f32) -> Self {
        let mut at = 0;
        let mut take = |n: usize| {
            let v = packed[at..at + n].to_vec();
            at += n;
            v
        };
        let planes = take(3 * channels * resolution * resolution);
        let mlp = FieldMlp { hidden, w1: take(hidden * channels), b1: take(hidden), w2: take(4 * hidden), b2: take(4) };
        Self { resolution, channels, extent, shell: 0.0, planes, mlp }
    }

    /// The same field with a contracted shell of `shell` (module note).
    pub fn with_shell(mut self, shell: f32) -> Self {
        self.shell = shell.max(0.0);
        self
    }

    /// Where `p` lands on the planes, in units of their half side (`[-1, 1]` per axis).
    pub fn plane_coordinates(&self, p: Vec3) -> Vec3 {
        contract(p, self.extent, self.shell)
    }

    /// An opaque sphere of `radius` (under 0.7) at the centre of the unit box, colours from
    /// random hidden units (`seed`): for tests and benchmarks of the renderers, a field like a
    /// reconstructed object. Channel 0 of the planes holds `x^2 + y^2`, `x^2 + z^2`, `y^2 + z^2`
    /// (their sum is `2 |p|^2`), hidden unit 0 is `relu(2 radius^2 - 2 |p|^2)` and the density
    /// pre-activation 200 times it, less 10 (about 5e-5 outside).
    pub fn sphere(resolution: usize, channels: usize, hidden: usize, radius: f32, seed: u64) -> Self {
        let (r, c, h) = (resolution, channels.max(1), hidden.max(1));
        let mut rng = crate::demo::SplitMix64::new(seed);
        let packed: Vec<f32> = (0..Self::packed_len(r, c, h)).map(|_| rng.range(-0.5, 0.5)).collect();
        let mut f = Self::from_packed(&packed, r, c, h, 1.0);
        let centre = |i: usize| ((i as f32 + 0.5) / r as f32) * 2.0 - 1.0;
        for plane in 0..3 {
            for row in 0..r {
                for col in 0..r {
                    f.planes[((plane * r + row) * r + col) * c] = centre(row).powi(2) + centre(col).powi(2);
                }
            }
        }
        f.mlp.w1[..c].iter_mut().for_each(|w| *w = 0.0);
        f.mlp.w1[0] = -1.0;
        f.mlp.b1[0] = 2.0 * radius * radius;
        f.mlp.w2[..h].iter_mut().for_each(|w| *w = 0.0);
        f.mlp.w2[0] = 200.0;
        f.mlp.b2[0] = -10.0 - DENSITY_SHIFT;
        f
    }

    /// The packed vector.
    pub fn packed(&self) -> Vec<f32> {
        let m = &self.mlp;
        [&self.planes[..], &m.w1, &m.b1, &m.w2, &m.b2].concat()
    }

    /// The point whose plane coordinates are `c` (the inverse of
    /// [`TriplaneField::plane_coordinates`]); `c` on or past the planes' edge (infinitely far
    /// with a shell) is pulled in to 0.999 of the way from the box to it.
    pub fn point_at(&self, c: Vec3) -> Vec3 {
        let q = c * (1.0 + self.shell);
        let m = q.abs().max_element();
        if self.shell <= 0.0 || m <= 1.0 {
            return q * self.extent;
        }
        let band = ((m - 1.0) / self.shell).min(0.999);
        let real = 1.0 / (1.0 - band);
        q * (real / m) * self.extent
    }

    /// Whether `p` lies in the box.
    pub fn contains(&self, p: Vec3) -> bool {
        p.abs().max_element() <= self.extent
    }

    /// The bilinear taps of `p` on each plane (cell coordinates of the shared convention).
    pub fn taps(&self, p: Vec3) -> [Bilinear; 3] {
        let r = self.resolution;
        let cell = |x: f32| (x + 1.0) * 0.5 * r as f32 - 0.5;
        let c = self.plane_coordinates(p);
        let q = [cell(c.x), cell(c.y), cell(c.z)];
        PLANE_AXES.map(|(a, b)| bilinear(q[a], q[b], r))
    }

    /// The feature at `p`: the sum of the three planes' bilinear lookups.
    pub fn feature(&self, taps: &[Bilinear; 3], out: &mut [f32]) {
        let (c, r) = (self.channels, self.resolution);
        out.iter_mut().for_each(|v| *v = 0.0);
        for (plane, tap) in taps.iter().enumerate() {
            for k in 0..4 {
                let at = (plane * r * r + tap.index[k]) * c;
                let w = tap.weight[k];
                for (o, v) in out.iter_mut().zip(&self.planes[at..at + c]) {
                    *o += w * v;
                }
            }
        }
    }

    /// `W1` as `[C, H]` (the layout the per-point loops vectorise over), for [`TriplaneField::query_with`].
    pub fn w1_by_channel(&self) -> Vec<f32> {
        let (c, h) = (self.channels, self.mlp.hidden);
        let mut t = vec![0f32; c * h];
        for j in 0..h {
            for ch in 0..c {
                t[ch * h + j] = self.mlp.w1[j * c + ch];
            }
        }
        t
    }

    /// Density and colour at `p`; with `cache`, what the backward needs.
    pub fn query(&self, p: Vec3, cache: Option<&mut PointCache>) -> Sample {
        let mut local = PointCache::default();
        self.query_with(&self.w1_by_channel(), p, cache.unwrap_or(&mut local))
    }

    /// [`TriplaneField::query`] with `W1` as [`TriplaneField::w1_by_channel`] gives it and the
    /// point's values left in `cache` (no allocation once its buffers have grown).
    pub fn query_with(&self, w1t: &[f32], p: Vec3, cache: &mut PointCache) -> Sample {
        let (c, hdim) = (self.channels, self.mlp.hidden);
        let taps = self.taps(p);
        cache.feature.resize(c, 0.0);
        self.feature(&taps, &mut cache.feature);
        let m = &self.mlp;
        cache.pre.clear();
        cache.pre.extend_from_slice(&m.b1);
        for (ch, &f) in cache.feature.iter().enumerate() {
            for (pre, w) in cache.pre.iter_mut().zip(&w1t[ch * hdim..(ch + 1) * hdim]) {
                *pre += f * w;
            }
        }
        let mut o = [m.b2[0], m.b2[1], m.b2[2], m.b2[3]];
        for (j, &pre) in cache.pre.iter().enumerate() {
            let h = pre.max(0.0);
            for (k, ok) in o.iter_mut().enumerate() {
                *ok += m.w2[k * hdim + j] * h;
            }
        }
        cache.out = o;
        cache.taps = taps.map(Some);
        Sample { sigma: softplus(o[0] + DENSITY_SHIFT), rgb: [sigmoid(o[1]), sigmoid(o[2]), sigmoid(o[3])] }
    }

    /// Adds to `grads` (packed layout) the gradient of a loss with dL/dsigma `d_sigma` and
    /// dL/drgb `d_rgb` at the point `cache` was evaluated at; `scratch` is reused.
    pub fn backward(&self, cache: &PointCache, d_sigma: f32, d_rgb: [f32; 3], grads: &mut [f32]) {
        self.backward_with(cache, d_sigma, d_rgb, grads, &mut Vec::new());
    }

    /// [`TriplaneField::backward`] with a reusable scratch buffer.
    pub fn backward_with(
        &self,
        cache: &PointCache,
        d_sigma: f32,
        d_rgb: [f32; 3],
        grads: &mut [f32],
        scratch: &mut Vec<f32>,
    ) {
        let (c, hdim, r) = (self.channels, self.mlp.hidden, self.resolution);
        let o = cache.out;
        // Through the output activations.
        let d_out = [
            d_sigma * sigmoid(o[0] + DENSITY_SHIFT),
            d_rgb[0] * sigmoid(o[1]) * (1.0 - sigmoid(o[1])),
            d_rgb[1] * sigmoid(o[2]) * (1.0 - sigmoid(o[2])),
            d_rgb[2] * sigmoid(o[3]) * (1.0 - sigmoid(o[3])),
        ];
        let planes_len = 3 * c * r * r;
        let (w1_at, b1_at) = (planes_len, planes_len + hdim * c);
        let (w2_at, b2_at) = (b1_at + hdim, b1_at + hdim + 4 * hdim);
        let m = &self.mlp;
        scratch.clear();
        scratch.resize(hdim + c, 0.0);
        let (d_pre, d_feature) = scratch.split_at_mut(hdim);
        for (k, &dk) in d_out.iter().enumerate() {
            grads[b2_at + k] += dk;
            let w2 = &m.w2[k * hdim..(k + 1) * hdim];
            let g2 = &mut grads[w2_at + k * hdim..w2_at + (k + 1) * hdim];
            for j in 0..hdim {
                g2[j] += dk * cache.pre[j].max(0.0);
                d_pre[j] += dk * w2[j];
            }
        }
        for (j, dp) in d_pre.iter_mut().enumerate() {
            if cache.pre[j] <= 0.0 {
                *dp = 0.0;
            }
        }
        for (j, &dp) in d_pre.iter().enumerate() {
            if dp == 0.0 {
                continue;
            }
            grads[b1_at + j] += dp;
            let g1 = &mut grads[w1_at + j * c..w1_at + (j + 1) * c];
            for (g, f) in g1.iter_mut().zip(&cache.feature) {
                *g += dp * f;
            }
            for (df, w) in d_feature.iter_mut().zip(&m.w1[j * c..(j + 1) * c]) {
                *df += dp * w;
            }
        }
        for (plane, tap) in cache.taps.iter().enumerate() {
            let Some(tap) = tap else { continue };
            for k in 0..4 {
                let at = (plane * r * r + tap.index[k]) * c;
                let w = tap.weight[k];
                for (g, df) in grads[at..at + c].iter_mut().zip(d_feature.iter()) {
                    *g += df * w;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field() -> TriplaneField {
        let (r, c, h) = (4, 2, 3);
        let n = TriplaneField::packed_len(r, c, h);
        let packed: Vec<f32> = (0..n).map(|i| ((i * 37 % 101) as f32 / 101.0 - 0.5) * 1.5).collect();
        TriplaneField::from_packed(&packed, r, c, h, 1.0)
    }

    #[test]
    fn bilinear_lookups_hit_cell_centres_and_clamp_at_the_edges() {
        // A cell centre takes that cell alone.
        let b = bilinear(2.0, 1.0, 4);
        assert_eq!(b.weight, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(b.index[0], 4 + 2);
        // Half-way between centres: an even mix of the two.
        let b = bilinear(0.5, 3.0, 4);
        assert_eq!((b.index[0], b.index[1], b.weight[0], b.weight[1]), (12, 13, 0.5, 0.5));
        // Past the border: clamped to the edge cell.
        assert_eq!(bilinear(-3.0, 7.0, 4).index[0], 12);
        // A point at a cell centre of the box maps to it on every plane.
        let f = field();
        let centre = |i: usize| ((i as f32 + 0.5) / 4.0 * 2.0 - 1.0) * f.extent;
        let taps = f.taps(Vec3::new(centre(1), centre(2), centre(3)));
        assert_eq!(taps.map(|t| (t.index[0], t.weight[0])), [(2 * 4 + 1, 1.0), (3 * 4 + 1, 1.0), (3 * 4 + 2, 1.0)]);
    }

    #[test]
    fn packing_round_trips() {
        let f = field();
        assert_eq!(TriplaneField::from_packed(&f.packed(), 4, 2, 3, 1.0), f);
    }

    #[test]
    fn the_backward_matches_finite_differences() {
        let f = field();
        let p = Vec3::new(0.13, -0.42, 0.61);
        let (ds, drgb) = (0.7f32, [0.3f32, -1.1, 0.5]);
        let loss = |f: &TriplaneField| {
            let s = f.query(p, None);
            ds * s.sigma + (0..3).map(|k| drgb[k] * s.rgb[k]).sum::<f32>()
        };
        let mut cache = PointCache::default();
        f.query(p, Some(&mut cache));
        let mut grads = vec![0f32; f.packed().len()];
        f.backward(&cache, ds, drgb, &mut grads);
        let packed = f.packed();
        let mut checked = 0;
        for i in 0..packed.len() {
            let eps = 1e-3;
            let mut hi = packed.clone();
            hi[i] += eps;
            let mut lo = packed.clone();
            lo[i] -= eps;
            let fd = (loss(&TriplaneField::from_packed(&hi, 4, 2, 3, 1.0))
                - loss(&TriplaneField::from_packed(&lo, 4, 2, 3, 1.0)))
                / (2.0 * eps);
            assert!((fd - grads[i]).abs() < 2e-3 + 2e-2 * fd.abs(), "parameter {i}: analytic {} vs {fd}", grads[i]);
            checked += usize::from(grads[i] != 0.0);
        }
        assert!(checked > 20, "only {checked} non-zero gradients");
    }

    /// The contraction: the box is scaled into the planes' middle, continuous at its faces,
    /// monotone outward, everything beyond ends inside the planes' edge; no shell is the
    /// plain box mapping (the old taps, bit for bit).
    #[test]
    fn the_shell_contracts_space_beyond_the_box_into_the_planes_edge() {
        let plain = field();
        let f = field().with_shell(0.5);
        let p = Vec3::new(0.3, -0.9, 0.5);
        assert_eq!(plain.plane_coordinates(p), p);
        assert!((f.plane_coordinates(p) - p / 1.5).abs().max_element() < 1e-7);
        for dir in [Vec3::X, Vec3::new(0.3, -1.0, 0.2).normalize(), Vec3::new(1.0, 1.0, 1.0)] {
            let at = |m: f32| f.plane_coordinates(dir / dir.abs().max_element() * m);
            let (inside, outside) = (at(1.0 - 1e-5), at(1.0 + 1e-5));
            assert!((inside - outside).abs().max_element() < 1e-4, "a jump at the face along {dir}");
            let mut last = 0.0;
            for m in [1.5f32, 3.0, 10.0, 1e3, 1e6] {
                let n = at(m).abs().max_element();
                assert!(n > last && n < 1.0, "|c|_inf {n} at {m} box half-sides along {dir}");
                last = n;
            }
            assert!(last > 0.999);
        }
        let old = |x: f32| (x / plain.extent + 1.0) * 0.5 * plain.resolution as f32 - 0.5;
        let q = Vec3::new(0.77, -0.31, 0.05);
        let want = PLANE_AXES.map(|(a, b)| bilinear(old(q[a]), old(q[b]), plain.resolution));
        assert_eq!(plain.taps(q), want);
    }
}
