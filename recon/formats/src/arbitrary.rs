//! Random Gaussian sets for the round-trip properties (tests only).

use proptest::prelude::*;
use ttt_scene::gaussians::GaussianSet;
use ttt_scene::sh::sh_coeff_count;

/// One Gaussian's raw parameters, in the ranges real scenes use.
fn gaussian(degree: u32) -> impl Strategy<Value = ([f32; 3], [f32; 3], [f32; 4], f32, Vec<[f32; 3]>)> {
    let coeffs = sh_coeff_count(degree);
    let triple = |lo: f32, hi: f32| [lo..hi, lo..hi, lo..hi];
    (
        triple(-100.0, 100.0),
        triple(-9.0, 3.0),
        // Away from zero, so every format's normalisation is defined.
        [-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0]
            .prop_filter("a usable quaternion", |q| q.iter().map(|v| v * v).sum::<f32>() > 0.01),
        -6.0f32..6.0,
        (triple(-3.0, 3.0), prop::collection::vec(triple(-0.99, 0.99), coeffs - 1)),
    )
        .prop_map(|(m, s, q, o, (dc, rest))| (m, s, q, o, std::iter::once(dc).chain(rest).collect()))
}

/// Sets of 1 to 600 Gaussians (several compressed-PLY chunks) of SH degree 0 to 3.
pub fn gaussian_sets() -> impl Strategy<Value = GaussianSet> {
    (0u32..=3).prop_flat_map(|degree| {
        prop::collection::vec(gaussian(degree), 1..600).prop_map(move |gs| {
            let mut set = GaussianSet::empty(degree);
            for (m, s, q, o, sh) in gs {
                set.push(m, s, q, o, &sh);
            }
            set
        })
    })
}
