//! Rotating SH colour coefficients with the scene.
//!
//! If the scene turns by `A` (new direction = A * old), the colour seen from
//! direction d' must be the old colour from A^T d'. Each band l mixes only its
//! own 2l+1 coefficients, by a matrix found here by least squares over sample
//! directions (exact up to rounding: the band is closed under rotation), which
//! avoids hand-written Wigner matrices for degrees 2 and 3.

use glam::{DVec3, Mat3};

use crate::sh::{sh_basis, sh_coeff_count};

/// Rotates coefficients laid out `[gaussian][coeff][rgb]` of `degree` by `rot`.
pub fn rotate_sh(sh: &mut [[f32; 3]], degree: u32, rot: Mat3) {
    if degree == 0 || sh.is_empty() {
        return;
    }
    let k = sh_coeff_count(degree);
    let bands: Vec<(usize, Vec<f64>)> = (1..=degree).map(|l| ((l * l) as usize, band_matrix(l, degree, rot))).collect();
    for g in sh.chunks_exact_mut(k) {
        for (start, m) in &bands {
            let n = (m.len() as f64).sqrt() as usize;
            let old: Vec<[f32; 3]> = g[*start..start + n].to_vec();
            for (i, out) in g[*start..start + n].iter_mut().enumerate() {
                let mut acc = [0.0f64; 3];
                for (j, c) in old.iter().enumerate() {
                    for ch in 0..3 {
                        acc[ch] += m[i * n + j] * c[ch] as f64;
                    }
                }
                *out = acc.map(|v| v as f32);
            }
        }
    }
}

/// The (2l+1)^2 matrix X (row-major) with new = X * old for band `l`.
fn band_matrix(l: u32, degree: u32, rot: Mat3) -> Vec<f64> {
    let n = (2 * l + 1) as usize;
    let start = (l * l) as usize;
    let rt = rot.transpose().as_dmat3();
    // Fibonacci sphere: well spread directions, far more than 2l+1.
    let samples = 64;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut ata = vec![0.0f64; n * n];
    let mut atb = vec![0.0f64; n * n];
    for s in 0..samples {
        let z = 1.0 - 2.0 * (s as f64 + 0.5) / samples as f64;
        let r = (1.0 - z * z).sqrt();
        let d = DVec3::new(r * (golden * s as f64).cos(), r * (golden * s as f64).sin(), z);
        let b = sh_basis(degree, d.as_vec3().to_array());
        let b2 = sh_basis(degree, (rt * d).as_vec3().to_array());
        for i in 0..n {
            for j in 0..n {
                ata[i * n + j] += b[start + i] as f64 * b[start + j] as f64;
                atb[i * n + j] += b[start + i] as f64 * b2[start + j] as f64;
            }
        }
    }
    // Least squares B Y = B' (rows: basis at d, basis at A^T d) gives
    // basis(A^T d) = Y^T basis(d), so the colour c . basis(A^T d) = (Y c) . basis(d):
    // the new coefficients are Y * old.
    solve(ata, atb, n)
}

/// Solves A Y = B for square A (n x n) and B (n x n) by Gauss-Jordan with partial pivoting.
fn solve(mut a: Vec<f64>, mut b: Vec<f64>, n: usize) -> Vec<f64> {
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| a[i * n + col].abs().total_cmp(&a[j * n + col].abs())).unwrap_or(col);
        for k in 0..n {
            a.swap(col * n + k, piv * n + k);
            b.swap(col * n + k, piv * n + k);
        }
        let p = a[col * n + col];
        for k in 0..n {
            a[col * n + k] /= p;
            b[col * n + k] /= p;
        }
        for r in 0..n {
            if r != col {
                let f = a[r * n + col];
                if f != 0.0 {
                    for k in 0..n {
                        a[r * n + k] -= f * a[col * n + k];
                        b[r * n + k] -= f * b[col * n + k];
                    }
                }
            }
        }
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sh::eval_sh;

    #[test]
    fn rotated_coefficients_show_the_old_colour_from_the_rotated_direction() {
        let rot = Mat3::from_euler(glam::EulerRot::XYZ, 0.4, -1.1, 2.3);
        let degree = 3;
        let coeffs: Vec<[f32; 3]> =
            (0..16).map(|i| [(i as f32 * 0.37).sin(), (i as f32 * 0.91).cos(), 0.1 * i as f32 - 0.5]).collect();
        let mut rotated = coeffs.clone();
        rotate_sh(&mut rotated, degree, rot);
        for d in [glam::Vec3::new(0.3, -0.5, 0.8), glam::Vec3::new(-0.9, 0.1, 0.2), glam::Vec3::Y] {
            let d = d.normalize();
            let before = eval_sh(&coeffs, degree, d.to_array());
            let after = eval_sh(&rotated, degree, (rot * d).to_array());
            for c in 0..3 {
                assert!((before[c] - after[c]).abs() < 1e-4, "{before:?} {after:?}");
            }
        }
        // DC is untouched.
        assert_eq!(rotated[0], coeffs[0]);
    }
}
