//! Real spherical harmonics in the basis of the 3DGS reference code (degree 0-3).

/// Number of SH coefficients per colour channel for a degree.
pub const fn sh_coeff_count(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// SH degree for a number of coefficients per channel, if it is a valid count.
pub fn sh_degree_for_coeffs(coeffs: usize) -> Option<u32> {
    (0..=3).find(|&d| sh_coeff_count(d) == coeffs)
}

const C0: f32 = 0.282_094_791_773_878_14;
const C1: f32 = 0.488_602_511_902_919_9;
const C2: [f32; 5] = [
    1.092_548_430_592_079_2,
    -1.092_548_430_592_079_2,
    0.315_391_565_252_520_05,
    -1.092_548_430_592_079_2,
    0.546_274_215_296_039_6,
];
const C3: [f32; 7] = [
    -0.590_043_589_926_643_5,
    2.890_611_442_640_554,
    -0.457_045_799_464_465_8,
    0.373_176_332_590_115_4,
    -0.457_045_799_464_465_8,
    1.445_305_721_320_277,
    -0.590_043_589_926_643_5,
];

/// The basis functions up to `degree` at unit direction `d`; unused entries are 0.
pub fn sh_basis(degree: u32, d: [f32; 3]) -> [f32; 16] {
    let [x, y, z] = d;
    let mut b = [0.0f32; 16];
    b[0] = C0;
    if degree >= 1 {
        b[1] = -C1 * y;
        b[2] = C1 * z;
        b[3] = -C1 * x;
    }
    if degree >= 2 {
        let (xx, yy, zz) = (x * x, y * y, z * z);
        b[4] = C2[0] * x * y;
        b[5] = C2[1] * y * z;
        b[6] = C2[2] * (2.0 * zz - xx - yy);
        b[7] = C2[3] * x * z;
        b[8] = C2[4] * (xx - yy);
        if degree >= 3 {
            b[9] = C3[0] * y * (3.0 * xx - yy);
            b[10] = C3[1] * x * y * z;
            b[11] = C3[2] * y * (4.0 * zz - xx - yy);
            b[12] = C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
            b[13] = C3[4] * x * (4.0 * zz - xx - yy);
            b[14] = C3[5] * z * (xx - yy);
            b[15] = C3[6] * x * (xx - 3.0 * yy);
        }
    }
    b
}

/// Derivatives of the basis functions up to `degree` with respect to the
/// components of `d` (treated as independent; chain through the
/// normalisation yourself): `[k] = [d/dx, d/dy, d/dz]`.
pub fn sh_basis_grad(degree: u32, d: [f32; 3]) -> [[f32; 3]; 16] {
    let [x, y, z] = d;
    let mut g = [[0.0f32; 3]; 16];
    if degree >= 1 {
        g[1] = [0.0, -C1, 0.0];
        g[2] = [0.0, 0.0, C1];
        g[3] = [-C1, 0.0, 0.0];
    }
    if degree >= 2 {
        let (xx, yy, zz) = (x * x, y * y, z * z);
        g[4] = [C2[0] * y, C2[0] * x, 0.0];
        g[5] = [0.0, C2[1] * z, C2[1] * y];
        g[6] = [-2.0 * C2[2] * x, -2.0 * C2[2] * y, 4.0 * C2[2] * z];
        g[7] = [C2[3] * z, 0.0, C2[3] * x];
        g[8] = [2.0 * C2[4] * x, -2.0 * C2[4] * y, 0.0];
        if degree >= 3 {
            g[9] = [C3[0] * 6.0 * x * y, C3[0] * (3.0 * xx - 3.0 * yy), 0.0];
            g[10] = [C3[1] * y * z, C3[1] * x * z, C3[1] * x * y];
            g[11] = [C3[2] * -2.0 * x * y, C3[2] * (4.0 * zz - xx - 3.0 * yy), C3[2] * 8.0 * y * z];
            g[12] = [C3[3] * -6.0 * x * z, C3[3] * -6.0 * y * z, C3[3] * (6.0 * zz - 3.0 * xx - 3.0 * yy)];
            g[13] = [C3[4] * (4.0 * zz - 3.0 * xx - yy), C3[4] * -2.0 * x * y, C3[4] * 8.0 * x * z];
            g[14] = [C3[5] * 2.0 * x * z, C3[5] * -2.0 * y * z, C3[5] * (xx - yy)];
            g[15] = [C3[6] * (3.0 * xx - 3.0 * yy), C3[6] * -6.0 * x * y, 0.0];
        }
    }
    g
}

/// Evaluates SH coefficients laid out `[coeff][rgb]` in direction `d` (unit).
/// Returns the raw SH value; renderers add 0.5 and clamp at 0.
pub fn eval_sh(coeffs: &[[f32; 3]], degree: u32, d: [f32; 3]) -> [f32; 3] {
    let basis = sh_basis(degree, d);
    let n = sh_coeff_count(degree).min(coeffs.len());
    let mut out = [0.0f32; 3];
    for (b, c) in basis.iter().zip(&coeffs[..n]) {
        out[0] += b * c[0];
        out[1] += b * c[1];
        out[2] += b * c[2];
    }
    out
}

/// Converts a colour in [0,1] to the DC coefficient that renders it (inverse of `C0*c + 0.5`).
pub fn rgb_to_sh_dc(rgb: f32) -> f32 {
    (rgb - 0.5) / C0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn degree_counts_round_trip() {
        for d in 0..=3 {
            assert_eq!(sh_degree_for_coeffs(sh_coeff_count(d)), Some(d));
        }
        assert_eq!(sh_degree_for_coeffs(5), None);
    }

    #[test]
    fn dc_conversion_inverts() {
        let c = [[rgb_to_sh_dc(0.8), rgb_to_sh_dc(0.2), rgb_to_sh_dc(0.5)]];
        let v = eval_sh(&c, 0, [0.0, 0.0, 1.0]);
        assert!((v[0] + 0.5 - 0.8).abs() < 1e-6);
        assert!((v[1] + 0.5 - 0.2).abs() < 1e-6);
        assert!((v[2] + 0.5 - 0.5).abs() < 1e-6);
    }

    #[test]
    fn band_one_is_odd_in_direction() {
        let mut c = [[0.0f32; 3]; 4];
        c[1] = [1.0, 0.0, 0.0];
        c[2] = [0.0, 1.0, 0.0];
        c[3] = [0.0, 0.0, 1.0];
        let d = [0.6, -0.48, 0.64];
        let a = eval_sh(&c, 1, d);
        let b = eval_sh(&c, 1, [-d[0], -d[1], -d[2]]);
        for i in 0..3 {
            assert!((a[i] + b[i]).abs() < 1e-6);
        }
    }

    #[test]
    fn basis_gradient_matches_finite_differences() {
        let d = [0.3f32, -0.5, 0.7];
        let g = sh_basis_grad(3, d);
        let h = 1e-3f32;
        for axis in 0..3 {
            let mut p = d;
            let mut m = d;
            p[axis] += h;
            m[axis] -= h;
            let (bp, bm) = (sh_basis(3, p), sh_basis(3, m));
            for k in 0..16 {
                let fd = (bp[k] - bm[k]) / (2.0 * h);
                assert!((fd - g[k][axis]).abs() < 1e-3, "basis {k} axis {axis}: {fd} vs {}", g[k][axis]);
            }
        }
    }
}
