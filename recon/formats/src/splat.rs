//! The antimatter15 `.splat` format: 32 bytes per Gaussian, no header:
//! position f32 x 3, linear scale f32 x 3, colour u8 x 4 (diffuse rgb from
//! the SH DC term, alpha = opacity), rotation u8 x 4 (w x y z, unit quaternion
//! mapped by `q * 128 + 128`). Little endian. SH beyond DC is lost; colours and
//! rotations are quantised to 8 bits.

use ttt_scene::gaussians::{logit, normalize_quat, sigmoid, GaussianSet};
use ttt_scene::sh::sh_coeff_count;

const SH_C0: f32 = 0.282_094_8;
/// Bytes per Gaussian.
pub const RECORD: usize = 32;

use ttt_scene::metrics::unit_to_u8 as to_u8;

/// Encodes `set` as .splat bytes.
pub fn encode_splat(set: &GaussianSet) -> Vec<u8> {
    let k = sh_coeff_count(set.sh_degree);
    let mut out = Vec::with_capacity(set.len() * RECORD);
    for i in 0..set.len() {
        for v in set.means[i] {
            out.extend(v.to_le_bytes());
        }
        for v in set.log_scales[i] {
            out.extend(v.exp().to_le_bytes());
        }
        let dc = set.sh[i * k];
        out.extend([0, 1, 2].map(|c| to_u8(0.5 + SH_C0 * dc[c])));
        out.push(to_u8(sigmoid(set.opacity_logits[i])));
        out.extend(normalize_quat(set.rotations[i]).map(|q| (q * 128.0 + 128.0).round().clamp(0.0, 255.0) as u8));
    }
    out
}

/// Decodes .splat bytes (SH degree 0).
pub fn parse_splat(bytes: &[u8]) -> Result<GaussianSet, String> {
    if bytes.is_empty() {
        return Err("the file is empty".into());
    }
    if !bytes.len().is_multiple_of(RECORD) {
        return Err(format!("{} bytes is not a whole number of {RECORD}-byte splats", bytes.len()));
    }
    let mut set = GaussianSet::empty(0);
    for r in bytes.chunks_exact(RECORD) {
        let f = |o: usize| f32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]]);
        let mean = [f(0), f(4), f(8)];
        let scale = [f(12), f(16), f(20)];
        if mean.iter().chain(&scale).any(|v| !v.is_finite()) || scale.iter().any(|&s| s < 0.0) {
            return Err(format!("splat {} has non-finite or negative values", set.len()));
        }
        let log_scale = scale.map(|s| s.max(1e-30).ln());
        let dc = [0, 1, 2].map(|c| (r[24 + c] as f32 / 255.0 - 0.5) / SH_C0);
        let opacity = logit((r[27] as f32 / 255.0).clamp(0.5 / 255.0, 1.0 - 0.5 / 255.0));
        let q = normalize_quat([0, 1, 2, 3].map(|c| (r[28 + c] as f32 - 128.0) / 128.0));
        set.push(mean, log_scale, q, opacity, &[dc]);
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `back` (read from `set`'s bytes) holds `set` within the format's 8-bit quantisation.
    fn check_within_quantisation(set: &GaussianSet, back: &GaussianSet) {
        assert_eq!(back.sh_degree, 0);
        assert_eq!(back.len(), set.len());
        let k = sh_coeff_count(set.sh_degree);
        for i in 0..set.len() {
            assert_eq!(back.means[i], set.means[i]);
            for a in 0..3 {
                assert!((back.log_scales[i][a] - set.log_scales[i][a]).abs() < 1e-5);
                let c0 = (0.5 + SH_C0 * set.sh[i * k][a]).clamp(0.0, 1.0);
                let c1 = 0.5 + SH_C0 * back.sh[i][a];
                assert!((c0 - c1).abs() <= 0.5 / 255.0 + 1e-6, "colour {c0} {c1}");
            }
            assert!((sigmoid(back.opacity_logits[i]) - sigmoid(set.opacity_logits[i])).abs() <= 0.5 / 255.0 + 1e-6);
            let (q0, q1) = (normalize_quat(set.rotations[i]), back.rotations[i]);
            let dot: f32 = q0.iter().zip(&q1).map(|(a, b)| a * b).sum();
            assert!(dot.abs() > 0.999, "rotation {q0:?} {q1:?}");
        }
    }

    #[test]
    fn round_trip_within_the_quantisation() {
        let set = ttt_scene::demo::demo_scene(64);
        let bytes = encode_splat(&set);
        assert_eq!(bytes.len(), 64 * RECORD);
        check_within_quantisation(&set, &parse_splat(&bytes).unwrap());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
        #[test]
        fn any_set_round_trips_within_the_quantisation(set in crate::arbitrary::gaussian_sets()) {
            check_within_quantisation(&set, &parse_splat(&encode_splat(&set)).unwrap());
        }
    }

    #[test]
    fn truncated_files_are_rejected() {
        assert!(parse_splat(&[0u8; 33]).unwrap_err().contains("whole number"));
        assert!(parse_splat(&[]).unwrap_err().contains("empty"));
    }
}
