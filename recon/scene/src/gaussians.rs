//! `GaussianSet`: 3D Gaussians with the raw parameters the 3DGS PLY stores.

use crate::sh::{sh_coeff_count, sh_degree_for_coeffs};

/// A set of 3D Gaussians, stored raw (as optimised and as the PLY holds them):
/// centres, log-scales, quaternions (w, x, y, z, not necessarily normalised),
/// opacity logits and SH coefficients laid out `[gaussian][coeff][rgb]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GaussianSet {
    /// Centres, world space.
    pub means: Vec<[f32; 3]>,
    /// Natural log of the per-axis standard deviations.
    pub log_scales: Vec<[f32; 3]>,
    /// Rotation quaternions (w, x, y, z), raw.
    pub rotations: Vec<[f32; 4]>,
    /// Opacity logits (sigmoid gives opacity).
    pub opacity_logits: Vec<f32>,
    /// SH coefficients, `sh_coeff_count(sh_degree)` per Gaussian, each `[r, g, b]`.
    pub sh: Vec<[f32; 3]>,
    /// SH degree, 0..=3.
    pub sh_degree: u32,
}

/// Why a `GaussianSet` is inconsistent.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GaussianSetError {
    #[error("SH degree {0} is not supported (0..=3)")]
    ShDegree(u32),
    #[error("{field} has {found} entries, expected {expected}")]
    Length { field: &'static str, expected: usize, found: usize },
}

impl GaussianSet {
    /// An empty set with the given SH degree.
    pub fn empty(sh_degree: u32) -> Self {
        Self { sh_degree, ..Default::default() }
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.means.len()
    }

    /// True when there are no Gaussians.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// SH coefficients per colour channel.
    pub fn coeffs_per_channel(&self) -> usize {
        sh_coeff_count(self.sh_degree)
    }

    /// Checks that every field has one entry per Gaussian.
    pub fn validate(&self) -> Result<(), GaussianSetError> {
        if sh_degree_for_coeffs(self.coeffs_per_channel()) != Some(self.sh_degree) {
            return Err(GaussianSetError::ShDegree(self.sh_degree));
        }
        let n = self.len();
        let check = |field, found| {
            if found == n {
                Ok(())
            } else {
                Err(GaussianSetError::Length { field, expected: n, found })
            }
        };
        check("log_scales", self.log_scales.len())?;
        check("rotations", self.rotations.len())?;
        check("opacity_logits", self.opacity_logits.len())?;
        let expected = n * self.coeffs_per_channel();
        if self.sh.len() != expected {
            return Err(GaussianSetError::Length { field: "sh", expected, found: self.sh.len() });
        }
        Ok(())
    }

    /// Appends one Gaussian; `sh` must hold `coeffs_per_channel()` entries.
    pub fn push(&mut self, mean: [f32; 3], log_scale: [f32; 3], rot: [f32; 4], opacity_logit: f32, sh: &[[f32; 3]]) {
        debug_assert_eq!(sh.len(), self.coeffs_per_channel());
        self.means.push(mean);
        self.log_scales.push(log_scale);
        self.rotations.push(rot);
        self.opacity_logits.push(opacity_logit);
        self.sh.extend_from_slice(sh);
    }

    /// The SH coefficients of Gaussian `i`, `[coeff][rgb]`.
    pub fn sh_of(&self, i: usize) -> &[[f32; 3]] {
        let k = self.coeffs_per_channel();
        &self.sh[i * k..(i + 1) * k]
    }

    /// Activated scale (standard deviations) of Gaussian `i`.
    pub fn scale(&self, i: usize) -> [f32; 3] {
        self.log_scales[i].map(f32::exp)
    }

    /// Activated opacity of Gaussian `i`.
    pub fn opacity(&self, i: usize) -> f32 {
        sigmoid(self.opacity_logits[i])
    }

    /// Unit quaternion (w, x, y, z) of Gaussian `i`; identity if the raw one is zero.
    pub fn rotation(&self, i: usize) -> [f32; 4] {
        normalize_quat(self.rotations[i])
    }

    /// The same Gaussians with SH degree `degree` (at least the current one):
    /// the new coefficients are zero, so every render is unchanged.
    pub fn with_sh_degree(&self, degree: u32) -> GaussianSet {
        if degree <= self.sh_degree {
            return self.clone();
        }
        let (k, k2) = (self.coeffs_per_channel(), sh_coeff_count(degree));
        let mut sh = Vec::with_capacity(self.len() * k2);
        for i in 0..self.len() {
            sh.extend_from_slice(self.sh_of(i));
            sh.extend(std::iter::repeat_n([0.0f32; 3], k2 - k));
        }
        GaussianSet { sh_degree: degree, sh, ..self.clone() }
    }

    /// Axis-aligned bounds of the centres, or `None` when empty.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let mut it = self.means.iter().filter(|m| m.iter().all(|v| v.is_finite()));
        let first = *it.next()?;
        Some(it.fold((first, first), |(lo, hi), m| {
            ([lo[0].min(m[0]), lo[1].min(m[1]), lo[2].min(m[2])], [hi[0].max(m[0]), hi[1].max(m[1]), hi[2].max(m[2])])
        }))
    }
}

/// Logistic sigmoid.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Inverse of the sigmoid, for opacities in (0, 1).
pub fn logit(p: f32) -> f32 {
    (p / (1.0 - p)).ln()
}

/// Normalises a (w, x, y, z) quaternion; a zero quaternion becomes the identity.
pub fn normalize_quat(q: [f32; 4]) -> [f32; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n > 0.0 && n.is_finite() {
        q.map(|v| v / n)
    } else {
        [1.0, 0.0, 0.0, 0.0]
    }
}

/// Rotation matrix (row-major, `r[row][col]`) of a unit (w, x, y, z) quaternion.
pub fn quat_to_matrix(q: [f32; 4]) -> [[f32; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn activations() {
        let mut g = GaussianSet::empty(0);
        g.push([0.0; 3], [0.0, 1.0f32.ln(), 2.0f32.ln()], [2.0, 0.0, 0.0, 0.0], 0.0, &[[0.0; 3]]);
        assert_eq!(g.opacity(0), 0.5);
        assert!((g.scale(0)[2] - 2.0).abs() < 1e-6);
        assert_eq!(g.rotation(0), [1.0, 0.0, 0.0, 0.0]);
        assert!(g.validate().is_ok());
        assert!((sigmoid(logit(0.3)) - 0.3).abs() < 1e-6);
    }

    #[test]
    fn validate_catches_length_mismatch() {
        let mut g = GaussianSet::empty(1);
        g.push([0.0; 3], [0.0; 3], [1.0, 0.0, 0.0, 0.0], 0.0, &[[0.0; 3]; 4]);
        g.opacity_logits.push(1.0);
        assert!(matches!(g.validate(), Err(GaussianSetError::Length { field: "opacity_logits", .. })));
    }

    #[test]
    fn quat_matrix_is_rotation() {
        let q = normalize_quat([0.3, -0.5, 0.2, 0.8]);
        let r = quat_to_matrix(q);
        for i in 0..3 {
            for j in 0..3 {
                let dot: f32 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                assert!((dot - if i == j { 1.0 } else { 0.0 }).abs() < 1e-5);
            }
        }
    }
}
