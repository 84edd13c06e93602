use super::*;
use ttt_scene::demo::random_scene;
use ttt_scene::GaussianSet;

/// Writes a PLY with the given property (type, name) list; `value(g, name)` gives each value.
fn custom_ply(
    set: &GaussianSet,
    format: &str,
    props: &[(&str, String)],
    value: impl Fn(usize, &str) -> f64,
) -> Vec<u8> {
    let mut out = format!("ply\nformat {format} 1.0\nelement vertex {}\n", set.len()).into_bytes();
    for (ty, name) in props {
        out.extend(format!("property {ty} {name}\n").bytes());
    }
    out.extend(b"end_header\n");
    for g in 0..set.len() {
        for (i, (ty, name)) in props.iter().enumerate() {
            let v = value(g, name);
            match format {
                "ascii" => out.extend(format!("{}{}", if i > 0 { " " } else { "" }, v).bytes()),
                _ => {
                    let be = format == "binary_big_endian";
                    let bytes: Vec<u8> = match *ty {
                        "float" => {
                            if be {
                                (v as f32).to_be_bytes().to_vec()
                            } else {
                                (v as f32).to_le_bytes().to_vec()
                            }
                        }
                        "double" => {
                            if be {
                                v.to_be_bytes().to_vec()
                            } else {
                                v.to_le_bytes().to_vec()
                            }
                        }
                        "uchar" => vec![v as u8],
                        _ => unreachable!(),
                    };
                    out.extend(bytes);
                }
            }
        }
        if format == "ascii" {
            out.push(b'\n');
        }
    }
    out
}

/// The value of a named INRIA property of Gaussian `g` (0 for unknown names, padding for f_rest).
fn inria_value(set: &GaussianSet, g: usize, name: &str) -> f64 {
    let k = set.coeffs_per_channel();
    let idx = |p: &str| name.strip_prefix(p).and_then(|s| s.parse::<usize>().ok());
    (match name {
        "x" => set.means[g][0],
        "y" => set.means[g][1],
        "z" => set.means[g][2],
        "opacity" => set.opacity_logits[g],
        _ => {
            if let Some(i) = idx("f_dc_") {
                set.sh_of(g)[0][i]
            } else if let Some(i) = idx("f_rest_") {
                if k > 1 && i < 3 * (k - 1) {
                    set.sh_of(g)[1 + i % (k - 1)][i / (k - 1)]
                } else {
                    0.0
                }
            } else if let Some(i) = idx("scale_") {
                set.log_scales[g][i]
            } else if let Some(i) = idx("rot_") {
                set.rotations[g][i]
            } else {
                0.0
            }
        }
    }) as f64
}

fn names(k: usize) -> Vec<String> {
    let mut v: Vec<String> = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].map(String::from).to_vec();
    v.extend((0..3 * (k - 1)).map(|i| format!("f_rest_{i}")));
    v.extend(["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"].map(String::from));
    v
}

fn parse(bytes: &[u8]) -> Result<GaussianSet, PlyProblem> {
    parse_ply(bytes, &mut |_| {})
}

#[test]
fn write_read_write_is_bit_exact() {
    for degree in 0..=3 {
        let set = random_scene(200, degree, 7);
        let mut a = Vec::new();
        encode_ply(&set, &mut a).unwrap();
        let back = parse(&a).unwrap();
        assert_eq!(back.sh_degree, degree);
        assert_eq!(back, set);
        let mut b = Vec::new();
        encode_ply(&back, &mut b).unwrap();
        assert_eq!(a, b);
    }
}

#[test]
fn writes_exactly_the_inria_layout() {
    let set = random_scene(3, 3, 1);
    let mut a = Vec::new();
    encode_ply(&set, &mut a).unwrap();
    let header = header::parse_header(&a).unwrap();
    let got: Vec<String> = header.elements[0].properties.iter().map(|p| p.name.clone()).collect();
    assert_eq!(got, names(16));
    assert!(header.elements[0].properties.iter().all(|p| p.ty == ScalarType::F32));
    assert_eq!(header.encoding, Encoding::BinaryLittleEndian);
    // f_rest is channel-major: f_rest_15 is green's first higher coefficient.
    let v = |i: usize| f32::from_le_bytes(a[header.data_start + 4 * i..][..4].try_into().unwrap());
    assert_eq!(v(9 + 15), set.sh_of(0)[1][1]);
}

#[test]
fn reads_ascii_and_big_endian_and_doubles() {
    let set = random_scene(20, 2, 3);
    let props: Vec<(&str, String)> = names(9).into_iter().map(|n| ("float", n)).collect();
    let value = |g, n: &str| inria_value(&set, g, n);
    let be = parse(&custom_ply(&set, "binary_big_endian", &props, value)).unwrap();
    assert_eq!(be, set);
    let ascii = parse(&custom_ply(&set, "ascii", &props, value)).unwrap();
    assert_eq!(ascii, set, "ascii prints f64 of each f32, which parses back exactly");
    let doubles: Vec<(&str, String)> = names(9).into_iter().map(|n| ("double", n)).collect();
    assert_eq!(parse(&custom_ply(&set, "binary_little_endian", &doubles, value)).unwrap(), set);
}

#[test]
fn reads_brush_reordered_layout_without_normals() {
    let set = random_scene(30, 1, 4);
    let mut order: Vec<String> = names(4).into_iter().filter(|n| !n.starts_with('n')).collect();
    order.reverse();
    order.insert(3, "extra_unknown".into());
    let props: Vec<(&str, String)> = order.into_iter().map(|n| ("float", n)).collect();
    let bytes = custom_ply(&set, "binary_little_endian", &props, |g, n| inria_value(&set, g, n));
    assert_eq!(parse(&bytes).unwrap(), set);
}

#[test]
fn reads_tttlrm_uchar_normals_and_padded_rest() {
    let set = random_scene(25, 0, 5);
    let props: Vec<(&str, String)> =
        names(16).into_iter().map(|n| (if n.starts_with('n') { "uchar" } else { "float" }, n)).collect();
    let bytes = custom_ply(&set, "binary_little_endian", &props, |g, n| inria_value(&set, g, n));
    let back = parse(&bytes).unwrap();
    assert_eq!(back.sh_degree, 3, "degree follows the f_rest count");
    assert_eq!(back.means, set.means);
    for g in 0..set.len() {
        assert_eq!(back.sh_of(g)[0], set.sh_of(g)[0]);
        assert!(back.sh_of(g)[1..].iter().all(|c| *c == [0.0; 3]));
    }
}

#[test]
#[allow(clippy::same_item_push)] // one face record after another, each a count then indices
fn skips_elements_before_the_vertices() {
    let set = random_scene(4, 0, 6);
    let mut body = Vec::new();
    encode_ply(&set, &mut body).unwrap();
    let split = body.windows(7).position(|w| w == b"element").unwrap();
    let mut bytes = body[..split].to_vec();
    bytes.extend(b"element face 2\nproperty list uchar int vertex_indices\n");
    let rest = &body[split..];
    let end = rest.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    bytes.extend(&rest[..end]);
    for _ in 0..2 {
        bytes.push(3);
        for i in 0..3i32 {
            bytes.extend(i.to_le_bytes());
        }
    }
    bytes.extend(&rest[end..]);
    assert_eq!(parse(&bytes).unwrap(), set);
}

#[test]
fn bad_files_give_errors() {
    let set = random_scene(10, 0, 8);
    let mut good = Vec::new();
    encode_ply(&set, &mut good).unwrap();
    assert!(matches!(parse(b""), Err(PlyProblem::Empty)));
    assert!(matches!(parse(b"\x89PNG\r\n\x1a\n...."), Err(PlyProblem::NotPly)));
    assert!(matches!(parse(&good[..good.len() - 5]), Err(PlyProblem::Truncated { declared: 10, .. })));
    // A header count larger than the data: "element vertex 10" becomes "element vertex 110".
    let at = good.windows(17).position(|w| w == b"element vertex 10").unwrap();
    let mut bigger_bytes = good.clone();
    bigger_bytes.splice(at + 15..at + 17, b"110".iter().copied());
    assert!(matches!(parse(&bigger_bytes), Err(PlyProblem::Truncated { declared: 110, .. })));
    // "property float opacity" becomes "property float ppacity".
    let renamed: Vec<u8> = {
        let at = good.windows(16).position(|w| w == b"property float o").unwrap();
        let mut b = good.clone();
        b[at + 15] = b'p';
        b
    };
    match parse(&renamed) {
        Err(PlyProblem::MissingProperty(p)) => assert_eq!(p, "opacity"),
        other => panic!("{other:?}"),
    }
    assert!(matches!(parse(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n"), Err(PlyProblem::NoEndHeader)));
    // An absurd header count must not allocate for it, in either encoding.
    let huge = String::from_utf8_lossy(&good[..good.windows(11).position(|w| w == b"end_header\n").unwrap() + 11])
        .replace("element vertex 10", "element vertex 999999999999999");
    assert!(matches!(parse(huge.as_bytes()), Err(PlyProblem::Truncated { .. })));
    let huge_ascii = huge.replace("binary_little_endian", "ascii") + "1 2 3\n";
    assert!(matches!(
        parse(huge_ascii.as_bytes()),
        Err(PlyProblem::AsciiValue { .. } | PlyProblem::TruncatedAscii { .. })
    ));
    assert!(matches!(
        parse(b"ply\nformat ascii 1.0\nelement vertex x\nend_header\n"),
        Err(PlyProblem::Header { line: 3, .. })
    ));
    let ascii = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty float f_dc_0\nproperty float f_dc_1\nproperty float f_dc_2\nproperty float opacity\nproperty float scale_0\nproperty float scale_1\nproperty float scale_2\nproperty float rot_0\nproperty float rot_1\nproperty float rot_2\nproperty float rot_3\nend_header\n1 2 3 0 0 0 0 0 0 0 1 0 0 oops\n";
    match parse(ascii) {
        Err(PlyProblem::AsciiValue { line, message }) => {
            assert_eq!(line, 19);
            assert!(message.contains("oops"), "{message}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn errors_name_the_file() {
    let dir = std::env::temp_dir().join(format!("ttt-ply-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("broken.ply");
    std::fs::write(&p, b"ply\nformat ascii 1.0\n").unwrap();
    let msg = read_ply(&p).unwrap_err().to_string();
    assert!(msg.contains("broken.ply") && msg.contains("end_header"), "{msg}");
    let missing = read_ply(&dir.join("nope.ply")).unwrap_err().to_string();
    assert!(missing.contains("nope.ply"), "{missing}");
    std::fs::remove_dir_all(&dir).unwrap();
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
    /// Any set, any SH degree: write -> read is bit-exact.
    #[test]
    fn any_set_round_trips_bit_exactly(set in crate::arbitrary::gaussian_sets()) {
        let mut bytes = Vec::new();
        encode_ply(&set, &mut bytes).unwrap();
        proptest::prop_assert_eq!(parse(&bytes).unwrap(), set);
    }
}
