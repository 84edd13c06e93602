use super::*;
use crate::ply::parse_ply;

/// The demo scene at `degree` with varied higher SH coefficients in (-0.9, 0.9).
fn scene(n: usize, degree: u32) -> GaussianSet {
    let demo = ttt_scene::demo::demo_scene(n);
    let k = sh_coeff_count(degree);
    let mut set = GaussianSet { sh_degree: degree, sh: Vec::new(), ..demo.clone() };
    for i in 0..demo.len() {
        set.sh.push(demo.sh_of(i)[0]);
        for j in 1..k {
            set.sh.push([0, 1, 2].map(|c| ((((i * k + j) * 3 + c) as f32 * 0.618_034).fract() - 0.5) * 1.8));
        }
    }
    set
}

fn worst(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

/// Matches every Gaussian of `back` to `set` by position (writing reorders them).
fn check_within_quantisation(set: &GaussianSet, back: &GaussianSet) {
    assert_eq!(back.len(), set.len());
    assert_eq!(back.sh_degree, set.sh_degree);
    let (lo, hi) = set.bounds().unwrap();
    let extent: Vec<f32> = (0..3).map(|a| hi[a] - lo[a]).collect();
    let k = sh_coeff_count(set.sh_degree);
    let mut used = vec![false; set.len()];
    for j in 0..back.len() {
        // The original nearest to this decoded Gaussian.
        let i = (0..set.len())
            .filter(|&i| !used[i])
            .min_by(|&a, &b| {
                let d =
                    |i: usize| worst(&set.means[i], &back.means[j]) + worst(&set.log_scales[i], &back.log_scales[j]);
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        used[i] = true;
        // A chunk's extent is at most the scene's: the bound is scene-relative,
        // plus a few ulps of the f32 arithmetic at these magnitudes.
        for a in 0..3 {
            let bits = if a == 1 { 1023.0 } else { 2047.0 };
            let err = (set.means[i][a] - back.means[j][a]).abs();
            let ulps = 1e-6 * (1.0 + extent[a] + set.means[i][a].abs());
            assert!(err <= 0.5 / bits * extent[a] + ulps, "position {i} axis {a}: {err} (extent {})", extent[a]);
        }
        for a in 0..3 {
            let (lo, hi) = min_max(set.log_scales.iter().map(|s| s[a].clamp(-20.0, 20.0)));
            let bits = if a == 1 { 1023.0 } else { 2047.0 };
            assert!(
                (set.log_scales[i][a].clamp(-20.0, 20.0) - back.log_scales[j][a]).abs()
                    <= 0.5 / bits * (hi - lo) + 1e-5
            );
            let (lo, hi) = min_max((0..set.len()).map(|g| set.sh[g * k][a]));
            assert!((set.sh[i * k][a] - back.sh[j * k][a]).abs() <= 0.5 / 255.0 * (hi - lo) + 1e-5, "dc {i}");
        }
        let q0 = normalize_quat(set.rotations[i]);
        let dot: f32 = q0.iter().zip(&back.rotations[j]).map(|(a, b)| a * b).sum();
        assert!(dot.abs() > 0.9995, "rotation {q0:?} {:?}", back.rotations[j]);
        assert!((sigmoid(set.opacity_logits[i]) - sigmoid(back.opacity_logits[j])).abs() <= 0.5 / 255.0 + 1e-5);
        for jj in 1..k {
            for c in 0..3 {
                let (a, b) = (set.sh[i * k + jj][c], back.sh[j * k + jj][c]);
                assert!((a - b).abs() <= 8.0 / 256.0 + 1e-5, "sh {a} {b}");
            }
        }
    }
}

#[test]
fn round_trips_within_the_stated_quantisation() {
    // 700 splats: three chunks, the last one partial.
    for degree in [0, 1, 3] {
        let set = scene(700, degree);
        let bytes = encode(&set);
        let back = parse_ply(&bytes, &mut |_| {}).unwrap();
        check_within_quantisation(&set, &back);
    }
}

#[test]
fn the_header_is_the_playcanvas_layout() {
    let bytes = encode(&scene(300, 1));
    let header = super::super::header::parse_header(&bytes).unwrap();
    assert!(is_compressed(&header));
    let names: Vec<(&str, usize, usize)> =
        header.elements.iter().map(|e| (e.name.as_str(), e.count, e.properties.len())).collect();
    assert_eq!(names, [("chunk", 2, 18), ("vertex", 300, 4), ("sh", 300, 9)]);
    assert_eq!(bytes.len(), header.data_start + 2 * 18 * 4 + 300 * 16 + 300 * 9);
}

/// The older layout has no colour ranges: colours are stored as places in [0, 1].
#[test]
fn reads_the_older_twelve_float_chunks() {
    let mut text = String::from("ply\nformat binary_little_endian 1.0\nelement chunk 1\n");
    for p in &CHUNK_PROPS[..12] {
        text += &format!("property float {p}\n");
    }
    text += "element vertex 1\n";
    for p in VERTEX_PROPS {
        text += &format!("property uint {p}\n");
    }
    text += "end_header\n";
    let mut bytes = text.into_bytes();
    let chunk = [0.0f32, 0.0, 0.0, 2.0, 4.0, 8.0, -3.0, -3.0, -3.0, -1.0, -1.0, -1.0];
    bytes.extend(chunk.iter().flat_map(|f| f.to_le_bytes()));
    let mid = (1023u32 << 21) | (511 << 11) | 2047; // x at 1023/2047, y at 511/1023, z at the max
    let colour = (255u32 << 24) | (128 << 8) | 255; // r = 1, g = 0, b = 0.5, opaque
    for w in [mid, 3u32 << 30 | (512 << 20) | (512 << 10) | 512, mid, colour] {
        bytes.extend(w.to_le_bytes());
    }
    let set = parse_ply(&bytes, &mut |_| {}).unwrap();
    let m = set.means[0];
    assert!((m[0] - 2.0 * 1023.0 / 2047.0).abs() < 1e-6 && (m[1] - 4.0 * 511.0 / 1023.0).abs() < 1e-6 && m[2] == 8.0);
    assert!((set.sh[0][0] - 0.5 / SH_C0).abs() < 1e-5 && (set.sh[0][1] + 0.5 / SH_C0).abs() < 1e-5);
    let r = set.rotations[0];
    assert!((r[3] - 1.0).abs() < 1e-2 && r[0].abs() < 2e-3, "{r:?}");
}

#[test]
fn damaged_layouts_are_refused_with_the_reason() {
    let mut bytes = encode(&scene(300, 0));
    let text = String::from_utf8_lossy(&bytes[..200]).into_owned();
    let at = text.find("element chunk 2").unwrap();
    bytes[at + 14] = b'5';
    assert!(matches!(parse_ply(&bytes, &mut |_| {}), Err(PlyProblem::ChunkCount { chunks: 5, splats: 300 })));
    let bytes = encode(&scene(300, 0));
    assert!(matches!(parse_ply(&bytes[..bytes.len() - 10], &mut |_| {}), Err(PlyProblem::TruncatedElement(_))));
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
    /// Any set: write -> read within the stated quantisation (Gaussians matched by position).
    #[test]
    fn any_set_round_trips_within_the_quantisation(set in crate::arbitrary::gaussian_sets()) {
        check_within_quantisation(&set, &parse_ply(&encode(&set), &mut |_| {}).unwrap());
    }
}
