//! Planar homographies: the normalised DLT, RANSAC around it and a final
//! least-squares refit on the inliers.
//!
//! Coordinates are pixels of the image they belong to: x right, y down, the
//! origin at the top-left pixel's corner (pixel (col, row) has its centre at
//! (col + 0.5, row + 0.5)), as `ttt_scene::camera` and `composite.json` use.

use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, SymmetricEigen};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A 3x3 projective map of the plane, row-major, scaled so that `h[2][2] = 1` where it can be.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography(pub [[f64; 3]; 3]);

impl Homography {
    /// The identity map.
    pub const IDENTITY: Homography = Homography([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);

    /// A pure translation by (tx, ty).
    pub fn translation(tx: f64, ty: f64) -> Self {
        Homography([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])
    }

    fn matrix(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|r, c| self.0[r][c])
    }

    fn from_matrix(m: &Matrix3<f64>) -> Self {
        let mut h = [[0.0; 3]; 3];
        for (r, row) in h.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = m[(r, c)];
            }
        }
        Homography(h).normalized()
    }

    /// Scales so that `h[2][2] = 1` (left as is when it is near zero).
    pub fn normalized(self) -> Self {
        let s = self.0[2][2];
        if s.abs() < 1e-12 {
            return self;
        }
        Homography(self.0.map(|row| row.map(|v| v / s)))
    }

    /// The image of point `p`; `None` where it maps to (or behind) the line at infinity.
    pub fn apply(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let h = &self.0;
        let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
        if w <= 1e-9 {
            return None;
        }
        Some([(h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w, (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w])
    }

    /// `self * other`: first `other`, then `self` (so `H_{2->0} = H_{1->0}.compose(&H_{2->1})`).
    pub fn compose(&self, other: &Homography) -> Homography {
        Homography::from_matrix(&(self.matrix() * other.matrix()))
    }

    /// The inverse map; `None` for a singular matrix.
    pub fn inverse(&self) -> Option<Homography> {
        self.matrix().try_inverse().map(|m| Homography::from_matrix(&m))
    }

    /// Determinant of the normalised matrix (orientation and area scale near the origin).
    pub fn determinant(&self) -> f64 {
        self.matrix().determinant()
    }
}

/// Hartley's normalisation: centroid to the origin, mean distance sqrt(2).
fn normalizer(points: &[[f64; 2]]) -> Matrix3<f64> {
    let n = points.len() as f64;
    let (mx, my) = points.iter().fold((0.0, 0.0), |(x, y), p| (x + p[0] / n, y + p[1] / n));
    let mean_dist = points.iter().map(|p| ((p[0] - mx).powi(2) + (p[1] - my).powi(2)).sqrt()).sum::<f64>() / n;
    let s = if mean_dist > 1e-12 { std::f64::consts::SQRT_2 / mean_dist } else { 1.0 };
    Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
}

fn transform(t: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    [t[(0, 0)] * p[0] + t[(0, 2)], t[(1, 1)] * p[1] + t[(1, 2)]]
}

/// The two DLT rows of one correspondence `src -> dst` (A h = 0, h the row-major matrix).
fn dlt_rows(s: [f64; 2], d: [f64; 2]) -> [[f64; 9]; 2] {
    let (x, y, u, v) = (s[0], s[1], d[0], d[1]);
    [[-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u], [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]]
}

/// The normalised DLT over all pairs: the least-squares (algebraic) fit, `None` when degenerate.
///
/// The null vector of A comes from the eigen-decomposition of the 9x9 AᵀA, which costs the
/// same for 4 or 4,000 points; a near-double smallest eigenvalue marks a degenerate set
/// (collinear points), and so does a near-singular result.
pub fn fit_dlt(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<Homography> {
    if src.len() < 4 || src.len() != dst.len() {
        return None;
    }
    let (ts, td) = (normalizer(src), normalizer(dst));
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (s, d) in src.iter().zip(dst) {
        for row in dlt_rows(transform(&ts, *s), transform(&td, *d)) {
            let r = SVector::<f64, 9>::from_row_slice(&row);
            ata += r * r.transpose();
        }
    }
    let eig = SymmetricEigen::new(ata);
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let l1 = eig.eigenvalues[order[1]].max(0.0);
    // A second (near-)null direction: the points do not pin the map down.
    if l1 <= 1e-10 * eig.eigenvalues[order[8]].max(1e-300) {
        return None;
    }
    let h = eig.eigenvectors.column(order[0]);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let m = td.try_inverse()? * hn * ts;
    let out = Homography::from_matrix(&m);
    let det = out.determinant();
    (det.is_finite() && det.abs() > 1e-8).then_some(out)
}

/// The exact map through four correspondences (an 8x8 solve), `None` when degenerate.
fn fit_four(src: &[[f64; 2]; 4], dst: &[[f64; 2]; 4]) -> Option<Homography> {
    let mut a = DMatrix::<f64>::zeros(8, 8);
    let mut b = DMatrix::<f64>::zeros(8, 1);
    for i in 0..4 {
        let rows = dlt_rows(src[i], dst[i]);
        for (k, row) in rows.iter().enumerate() {
            // Fix h22 = 1: move its column to the right-hand side.
            for c in 0..8 {
                a[(2 * i + k, c)] = row[c];
            }
            b[(2 * i + k, 0)] = -row[8];
        }
    }
    let h = a.lu().solve(&b)?;
    let out = Homography([[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], h[7], 1.0]]);
    let det = out.determinant();
    (det.is_finite() && det.abs() > 1e-8).then_some(out)
}

/// Twice the signed area of triangle abc.
fn cross(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether four points have three (nearly) on a line: such a sample fits no unique homography.
fn has_collinear_triple(p: &[[f64; 2]; 4], min_area: f64) -> bool {
    [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)].iter().any(|&(i, j, k)| cross(p[i], p[j], p[k]).abs() < min_area)
}

/// How RANSAC runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacOptions {
    /// Inlier threshold on the forward reprojection error, in pixels.
    pub threshold: f64,
    /// Upper bound on the number of 4-point samples.
    pub max_iterations: usize,
    /// Stop once a sample this likely to have found an outlier-free set has been drawn.
    pub confidence: f64,
    /// Seed of the sampling (runs are repeatable).
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self { threshold: 3.0, max_iterations: 2000, confidence: 0.999, seed: 0x5eed }
    }
}

/// A robust fit: the map and which correspondences agree with it.
#[derive(Clone, Debug, PartialEq)]
pub struct HomographyFit {
    pub h: Homography,
    /// Indices of the inlier correspondences.
    pub inliers: Vec<usize>,
    /// Root-mean-square reprojection error over the inliers, in pixels.
    pub rms: f64,
}

fn inliers_of(h: &Homography, src: &[[f64; 2]], dst: &[[f64; 2]], t2: f64) -> (Vec<usize>, f64) {
    let mut ids = Vec::new();
    let mut sum = 0.0;
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        if let Some(p) = h.apply(*s) {
            let e = (p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2);
            if e < t2 {
                ids.push(i);
                sum += e;
            }
        }
    }
    (ids, sum)
}

/// DLT inside RANSAC, then the least-squares DLT refit on the inliers (twice: the refit's
/// own inlier set is scored again); `None` when no sample gives a non-degenerate map.
pub fn ransac(src: &[[f64; 2]], dst: &[[f64; 2]], opts: &RansacOptions) -> Option<HomographyFit> {
    let n = src.len();
    if n < 4 || n != dst.len() {
        return None;
    }
    let t2 = opts.threshold * opts.threshold;
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let mut best: Option<(Vec<usize>, f64, Homography)> = None;
    let mut needed = opts.max_iterations;
    let mut it = 0;
    while it < needed.min(opts.max_iterations) {
        it += 1;
        let mut pick = [0usize; 4];
        for k in 0..4 {
            loop {
                let c = rng.random_range(0..n);
                if !pick[..k].contains(&c) {
                    pick[k] = c;
                    break;
                }
            }
        }
        let s = pick.map(|i| src[i]);
        let d = pick.map(|i| dst[i]);
        if has_collinear_triple(&s, 1.0) || has_collinear_triple(&d, 1.0) {
            continue;
        }
        let Some(h) = fit_four(&s, &d) else { continue };
        let (ids, err) = inliers_of(&h, src, dst, t2);
        let better = match &best {
            None => true,
            Some((b, be, _)) => ids.len() > b.len() || ids.len() == b.len() && err < *be,
        };
        if better {
            let w = ids.len() as f64 / n as f64;
            let p_good = w.powi(4).clamp(1e-12, 1.0 - 1e-12);
            needed = ((1.0 - opts.confidence).ln() / (1.0 - p_good).ln()).ceil().max(1.0) as usize;
            best = Some((ids, err, h));
        }
    }
    let (mut ids, _, mut h) = best?;
    for _ in 0..2 {
        if ids.len() < 4 {
            break;
        }
        let s: Vec<[f64; 2]> = ids.iter().map(|&i| src[i]).collect();
        let d: Vec<[f64; 2]> = ids.iter().map(|&i| dst[i]).collect();
        let Some(refit) = fit_dlt(&s, &d) else { break };
        let (new_ids, _) = inliers_of(&refit, src, dst, t2);
        if new_ids.len() < ids.len() {
            break;
        }
        h = refit;
        ids = new_ids;
    }
    let (ids, sum) = inliers_of(&h, src, dst, t2);
    let rms = if ids.is_empty() { f64::INFINITY } else { (sum / ids.len() as f64).sqrt() };
    Some(HomographyFit { h, inliers: ids, rms })
}

#[cfg(test)]
mod tests;
