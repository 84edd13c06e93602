use super::*;

/// The demo scene with every higher SH coefficient set to a varied value in (-0.9, 0.9).
fn scene(degree: u32) -> GaussianSet {
    let demo = ttt_scene::demo::demo_scene(300);
    let k = sh_coeff_count(degree);
    let mut set = GaussianSet { sh_degree: degree, sh: Vec::new(), ..demo.clone() };
    for i in 0..demo.len() {
        set.sh.push(demo.sh_of(i)[0]);
        set.sh.extend(std::iter::repeat_n([0.0; 3], k - 1));
    }
    for (i, coeff) in set.sh.iter_mut().enumerate() {
        if i % k != 0 {
            *coeff = [0, 1, 2].map(|c| (((i * 3 + c) as f32 * 0.618_034).fract() - 0.5) * 1.8);
        }
    }
    set
}

/// Largest |a - b| over paired values.
fn worst(a: impl IntoIterator<Item = f32>, b: impl IntoIterator<Item = f32>) -> f32 {
    a.into_iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

fn same_rotation(a: [f32; 4], b: [f32; 4]) -> f32 {
    let (a, b) = (normalize_quat(a), normalize_quat(b));
    let dot: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    // Components of q or -q, whichever is nearer.
    let s = if dot < 0.0 { -1.0 } else { 1.0 };
    worst(a, b.map(|v| v * s))
}

fn check_within_quantisation(set: &GaussianSet, back: &GaussianSet, sh_step: [f32; 2]) {
    assert_eq!(back.len(), set.len());
    assert_eq!(back.sh_degree, set.sh_degree);
    let k = sh_coeff_count(set.sh_degree);
    for i in 0..set.len() {
        assert!(worst(set.means[i], back.means[i]) <= 0.5 / 4096.0 + 1e-6, "position {i}");
        let clamped = set.log_scales[i].map(|s| s.clamp(-10.0, 5.9375));
        assert!(worst(clamped, back.log_scales[i]) <= 1.0 / 32.0 + 1e-5, "scale {i}");
        assert!((sigmoid(set.opacity_logits[i]) - sigmoid(back.opacity_logits[i])).abs() <= 0.5 / 255.0 + 1e-5);
        // The three stored components are within 7e-4; the fourth, rebuilt from
        // the unit norm, within 4.5e-3 when all four are near 1/2.
        assert!(same_rotation(set.rotations[i], back.rotations[i]) <= 4.5e-3, "rotation {i}");
        let (a, b) = (&set.sh[i * k..(i + 1) * k], &back.sh[i * k..(i + 1) * k]);
        let dc = a[0].map(|v| v.clamp(-0.5 / COLOR_SCALE, 0.5 / COLOR_SCALE));
        assert!(worst(dc, b[0]) <= 0.5 / (COLOR_SCALE * 255.0) + 1e-5, "dc {i}");
        for j in 1..k {
            let step = if j <= 3 { sh_step[0] } else { sh_step[1] };
            let want = a[j].map(|v| v.clamp(-1.0, 127.0 / 128.0));
            assert!(worst(want, b[j]) <= step + 1e-5, "sh {i} coeff {j}: {:?} {:?}", a[j], b[j]);
        }
    }
}

#[test]
fn v3_round_trips_within_the_stated_quantisation() {
    for degree in 0..=3 {
        let set = scene(degree);
        let bytes = encode_spz(&set, &SpzWriteOptions::default()).unwrap();
        assert_eq!(&bytes[..2], &[0x1f, 0x8b], "v3 is gzip");
        let (back, info) = parse_spz(&bytes).unwrap();
        assert_eq!(info, SpzInfo { version: 3, antialiased: false, stored_sh_degree: degree });
        check_within_quantisation(&set, &back, [4.5 / 128.0, 8.5 / 128.0]);
        let full = encode_spz(&set, &SpzWriteOptions::default().full_sh()).unwrap();
        check_within_quantisation(&set, &parse_spz(&full).unwrap().0, [0.5 / 128.0, 0.5 / 128.0]);
    }
}

#[test]
fn v4_round_trips_and_reads_what_v3_reads() {
    let set = scene(3);
    let v4 = encode_spz(&set, &SpzWriteOptions { version: 4, ..Default::default() }).unwrap();
    assert_eq!(&v4[..4], b"NGSP");
    assert_eq!(v4[15], 6, "six streams");
    let v3 = encode_spz(&set, &SpzWriteOptions::default()).unwrap();
    let (a, info) = parse_spz(&v4).unwrap();
    assert_eq!(info.version, 4);
    // The same quantised values whichever container holds them.
    assert_eq!(a, parse_spz(&v3).unwrap().0);
    // Degree 0 has no SH stream: five streams.
    let v4 = encode_spz(&scene(0), &SpzWriteOptions { version: 4, ..Default::default() }).unwrap();
    assert_eq!(v4[15], 5);
    parse_spz(&v4).unwrap();
}

#[test]
fn smallest_three_decodes_every_largest_component_and_sign() {
    let quats = [
        [0.9, 0.1, -0.3, 0.2],
        [0.1, -0.95, 0.2, 0.1],
        [-0.2, 0.1, 0.9, -0.3],
        [0.3, -0.2, 0.1, -0.9],
        [0.5, 0.5, 0.5, 0.5],
        [1.0, 0.0, 0.0, 0.0],
    ];
    for q in quats {
        let back = smallest_three_decode(&smallest_three_encode(q));
        assert!(same_rotation(q, back) <= 0.5 / 511.0 * std::f32::consts::FRAC_1_SQRT_2 * 2.0 + 1e-6, "{q:?} {back:?}");
    }
}

/// A file built byte by byte as `splat-transform` writes SPZ v4 (values stored
/// as the PLY holds them, no coordinate change): we read the same values back.
#[test]
fn reads_a_v4_file_laid_out_as_splat_transform_writes_it() {
    let n = 2usize;
    let positions: Vec<u8> = [[4096i32, -8192, 2048], [-1, 0, 40960]]
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()[..3].to_vec()))
        .collect();
    let alphas = vec![255u8, 128];
    let colors = vec![128u8, 166, 90, 127, 127, 127];
    let scales = vec![160u8, 144, 128, 100, 100, 100]; // ln s = 0, -1, -2, -3.75 x3
    let rotations: Vec<u8> = [3u32 << 30, 0].iter().flat_map(|w| w.to_le_bytes()).collect(); // identity; x largest
    let streams = [positions, alphas, colors, scales, rotations];
    let mut file = Vec::new();
    file.extend(MAGIC.to_le_bytes());
    file.extend(4u32.to_le_bytes());
    file.extend((n as u32).to_le_bytes());
    file.extend([0u8, 12, 0x1, streams.len() as u8]);
    file.extend(32u32.to_le_bytes());
    file.resize(32, 0);
    let compressed: Vec<Vec<u8>> = streams.iter().map(|s| zstd::bulk::compress(s, 3).unwrap()).collect();
    for (c, s) in compressed.iter().zip(&streams) {
        file.extend((c.len() as u64).to_le_bytes());
        file.extend((s.len() as u64).to_le_bytes());
    }
    for c in &compressed {
        file.extend(c);
    }
    let (set, info) = parse_spz(&file).unwrap();
    assert_eq!(info, SpzInfo { version: 4, antialiased: true, stored_sh_degree: 0 });
    assert_eq!(set.means[0], [1.0, -2.0, 0.5]);
    assert_eq!(set.means[1], [-1.0 / 4096.0, 0.0, 10.0]);
    assert_eq!(set.log_scales[0], [0.0, -1.0, -2.0]);
    assert_eq!(set.log_scales[1], [-3.75; 3]);
    assert_eq!(set.rotations[0], [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(set.rotations[1], [0.0, 1.0, 0.0, 0.0]);
    assert!((set.sh[0][1] - (166.0 / 255.0 - 0.5) / COLOR_SCALE).abs() < 1e-6);
    assert!((sigmoid(set.opacity_logits[1]) - 128.0 / 255.0).abs() < 1e-6);
}

/// Version 2 (3-byte rotations, w implied): built by hand, since we write v3.
#[test]
fn reads_version_2() {
    let mut raw = Vec::new();
    raw.extend(MAGIC.to_le_bytes());
    raw.extend(2u32.to_le_bytes());
    raw.extend(1u32.to_le_bytes());
    raw.extend([1u8, 12, 0, 0]);
    raw.extend([0u8; 9]); // position 0
    raw.push(200);
    raw.extend([128u8, 128, 128]);
    raw.extend([160u8, 160, 160]);
    raw.extend([255u8, 128, 128]); // x = 1, y = z = 1/255 - ... ~0
    raw.extend([128u8 + 64; 9]); // degree 1: three coefficients of 0.5
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut gz, &raw).unwrap();
    let (set, info) = parse_spz(&gz.finish().unwrap()).unwrap();
    assert_eq!(info.version, 2);
    // The same payload without gzip, as early tools wrote it.
    assert_eq!(parse_spz(&raw).unwrap().0, set);
    assert_eq!(set.sh_degree, 1);
    let q = set.rotations[0];
    assert!((q[1] - 1.0).abs() < 1e-6 && q[0].abs() < 0.1, "{q:?}");
    assert!(set.sh[1..4].iter().flatten().all(|&v| v == 0.5));
}

#[test]
fn degree_four_keeps_the_first_three_bands() {
    let set = scene(3);
    let mut raw = Vec::new();
    raw.extend(MAGIC.to_le_bytes());
    raw.extend(3u32.to_le_bytes());
    raw.extend((set.len() as u32).to_le_bytes());
    raw.extend([4u8, 12, 0, 0]);
    let streams = pack(&set, &SpzWriteOptions::default().full_sh(), 12);
    for s in &streams[..5] {
        raw.extend(s);
    }
    // 24 coefficients per point: degree 3's 15, then 9 of degree 4's band.
    for i in 0..set.len() {
        raw.extend(&streams[5][i * 45..(i + 1) * 45]);
        raw.extend([128u8; 27]);
    }
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut gz, &raw).unwrap();
    let (back, info) = parse_spz(&gz.finish().unwrap()).unwrap();
    assert_eq!(info.stored_sh_degree, 4);
    assert_eq!(back.sh_degree, 3);
    let v3 = encode_spz(&set, &SpzWriteOptions::default().full_sh()).unwrap();
    assert_eq!(back, parse_spz(&v3).unwrap().0);
}

#[test]
fn large_scenes_give_up_fraction_bits_not_range() {
    let mut set = scene(0);
    set.means[0] = [5000.0, -3.0, 1.0];
    let bytes = encode_spz(&set, &SpzWriteOptions::default()).unwrap();
    let (back, _) = parse_spz(&bytes).unwrap();
    assert!((back.means[0][0] - 5000.0).abs() <= 1.0 / 1024.0);
    set.means[0][0] = f32::INFINITY;
    assert!(matches!(
        encode_spz(&set, &SpzWriteOptions::default()),
        Err(SpzError::Invalid(_) | SpzError::PositionRange(_))
    ));
}

#[test]
fn rub_data_turns_into_the_ply_frame() {
    let set = scene(2);
    let turned = rub_to_ply_frame(&set);
    for i in 0..set.len() {
        let [x, y, z] = set.means[i];
        assert!(worst(turned.means[i], [x, -y, -z]) < 1e-5);
    }
    // A half turn is its own inverse.
    let back = rub_to_ply_frame(&turned);
    assert!(worst(back.sh.iter().flatten().copied(), set.sh.iter().flatten().copied()) < 1e-4);
}

#[test]
fn damaged_files_say_what_is_wrong() {
    let good = encode_spz(&scene(1), &SpzWriteOptions::default()).unwrap();
    assert!(matches!(parse_spz(b"hello"), Err(SpzError::NotSpz)));
    assert!(matches!(parse_spz(&good[..good.len() / 2]), Err(SpzError::Gzip(_) | SpzError::Truncated { .. })));
    // A header claiming four billion points in a small file allocates nothing.
    let mut raw = Vec::new();
    raw.extend(MAGIC.to_le_bytes());
    raw.extend(3u32.to_le_bytes());
    raw.extend(u32::MAX.to_le_bytes());
    raw.extend([3u8, 12, 0, 0]);
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut gz, &raw).unwrap();
    let err = parse_spz(&gz.finish().unwrap()).unwrap_err();
    assert!(matches!(err, SpzError::TooManyPoints { .. }), "{err}");
    let mut v4 = encode_spz(&scene(1), &SpzWriteOptions { version: 4, ..Default::default() }).unwrap();
    v4[19] = 0x7f; // TOC offset past the end
    assert!(matches!(parse_spz(&v4), Err(SpzError::Toc { .. })));
    let mut v4 = encode_spz(&scene(1), &SpzWriteOptions { version: 4, ..Default::default() }).unwrap();
    v4[40] ^= 1; // first stream's uncompressed size
    assert!(matches!(parse_spz(&v4), Err(SpzError::StreamSize { index: 0, .. })), "{:?}", parse_spz(&v4).err());
    let mut bad = good.clone();
    let (mut head, _) = (Vec::new(), 0);
    flate2::read::GzDecoder::new(&bad[..]).read_to_end(&mut head).unwrap();
    head[4] = 9;
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut gz, &head).unwrap();
    bad = gz.finish().unwrap();
    assert!(matches!(parse_spz(&bad), Err(SpzError::Version(9))));
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
    /// Any set: v3 and v4 write -> read within the stated quantisation, in the same order.
    #[test]
    fn any_set_round_trips_within_the_quantisation(set in crate::arbitrary::gaussian_sets()) {
        for version in [3, 4] {
            let bytes = encode_spz(&set, &SpzWriteOptions { version, ..Default::default() }).unwrap();
            check_within_quantisation(&set, &parse_spz(&bytes).unwrap().0, [4.5 / 128.0, 8.5 / 128.0]);
        }
    }
}
