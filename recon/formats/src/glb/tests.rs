use gltf_json as json;
use serde_json::Value;
use ttt_scene::gaussians::{normalize_quat, sigmoid, GaussianSet};

use super::read::{allowed, read_accessor};
use super::write::container;
use super::*;

#[test]
fn round_trip_keeps_every_parameter() {
    check_round_trip(ttt_scene::demo::demo_scene(50));
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
    #[test]
    fn any_set_round_trips(set in crate::arbitrary::gaussian_sets()) {
        check_round_trip(set);
    }
}

/// Write -> read keeps every parameter to float precision (the half turn about Z and back).
fn check_round_trip(mut set: GaussianSet) {
    // Unit quaternions: the format stores them normalised.
    set.rotations = set.rotations.iter().map(|&q| normalize_quat(q)).collect();
    let bytes = encode_glb(&set).unwrap();
    let back = parse_glb(&bytes).unwrap();
    assert_eq!(back.len(), set.len());
    assert_eq!(back.sh_degree, set.sh_degree);
    let close = |a: &[f32], b: &[f32], tol: f32| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol * (1.0 + x.abs()));
    assert!(close(set.means.as_flattened(), back.means.as_flattened(), 1e-7));
    assert!(close(set.log_scales.as_flattened(), back.log_scales.as_flattened(), 1e-5));
    assert!(close(set.rotations.as_flattened(), back.rotations.as_flattened(), 1e-6));
    assert!(close(&set.opacity_logits, &back.opacity_logits, 1e-3));
    assert!(close(set.sh.as_flattened(), back.sh.as_flattened(), 1e-7));
}

#[test]
fn the_document_declares_the_extension_and_its_attributes() {
    let set = ttt_scene::demo::demo_scene(3);
    let bytes = encode_glb(&set).unwrap();
    let glb = gltf::binary::Glb::from_slice(&bytes).unwrap();
    let v: Value = serde_json::from_slice(&glb.json).unwrap();
    assert_eq!(v["extensionsUsed"][0], EXTENSION);
    let p = &v["meshes"][0]["primitives"][0];
    assert_eq!(p["mode"], 0);
    assert_eq!(p["extensions"][EXTENSION]["kernel"], "ellipse");
    for a in [
        "POSITION",
        "COLOR_0",
        "KHR_gaussian_splatting:ROTATION",
        "KHR_gaussian_splatting:SCALE",
        "KHR_gaussian_splatting:OPACITY",
        "KHR_gaussian_splatting:SH_DEGREE_0_COEF_0",
    ] {
        assert!(p["attributes"].get(a).is_some(), "{a}");
    }
    if set.sh_degree == 3 {
        assert!(p["attributes"].get("KHR_gaussian_splatting:SH_DEGREE_3_COEF_6").is_some());
    }
    // Scale is linear: the stored value is exp(log-scale).
    let back = parse_glb(&bytes).unwrap();
    assert!((back.log_scales[0][0] - set.log_scales[0][0]).abs() < 1e-5);
}

#[test]
fn not_a_glb_is_a_clear_error() {
    assert!(parse_glb(b"hello").unwrap_err().0.contains("not a binary glTF"));
}

/// A .glb from a JSON document and a binary chunk, as another tool would lay it out.
fn glb(doc: Value, bin: Vec<u8>) -> Vec<u8> {
    container(&doc, bin).unwrap()
}

/// Two Gaussians: positions float, rotations normalized i16, scales u8 (not normalized),
/// opacity normalized u16, colour only as COLOR_0 (VEC3 normalized u8, linear).
fn foreign(node: Value, ext: Value, mode: Option<u64>, rotation_type: u64) -> Vec<u8> {
    let mut bin = Vec::new();
    for p in [[1.0f32, 2.0, 3.0], [0.0, 0.0, 0.0]] {
        bin.extend(p.iter().flat_map(|v| v.to_le_bytes()));
    }
    // 24 bytes. Rotations x y z w: identity and 90 degrees about x (quantised).
    let r = 23170i16; // 32767 / sqrt 2
    for q in [[0i16, 0, 0, 32767], [r, 0, 0, r]] {
        bin.extend(q.iter().flat_map(|v| v.to_le_bytes()));
    }
    // 40 bytes. Scales 2 and 3 (u8, raw), padded to 4.
    bin.extend([2u8, 2, 2, 3, 3, 3, 0, 0]);
    // 48. Opacity (u16 normalized).
    bin.extend([65535u16, 32768].iter().flat_map(|v| v.to_le_bytes()));
    // 52. COLOR_0 VEC3 u8 normalized, linear (padded to 4 per element).
    bin.extend([255u8, 0, 0, 0, 55, 55, 55, 0]);
    let view = |offset: usize, length: usize, stride: Option<usize>| serde_json::json!({"buffer": 0, "byteOffset": offset, "byteLength": length, "byteStride": stride});
    let mut primitive = serde_json::json!({
        "attributes": {"POSITION": 0, "KHR_gaussian_splatting:ROTATION": 1, "KHR_gaussian_splatting:SCALE": 2, "KHR_gaussian_splatting:OPACITY": 3, "COLOR_0": 4},
        "extensions": {EXTENSION: ext},
    });
    if let Some(m) = mode {
        primitive["mode"] = m.into();
    }
    let doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "extensionsUsed": [EXTENSION],
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": [view(0, 24, None), view(24, 16, None), view(40, 8, Some(4)), view(48, 4, None), view(52, 8, Some(4))],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 2, "type": "VEC3"},
            {"bufferView": 1, "componentType": rotation_type, "normalized": true, "count": 2, "type": "VEC4"},
            {"bufferView": 2, "componentType": 5121, "count": 2, "type": "VEC3"},
            {"bufferView": 3, "componentType": 5123, "normalized": true, "count": 2, "type": "SCALAR"},
            {"bufferView": 4, "componentType": 5121, "normalized": true, "count": 2, "type": "VEC3"},
        ],
        "meshes": [{"primitives": [primitive]}],
        "nodes": [node],
        "scenes": [{"nodes": [0]}],
        "scene": 0,
    });
    glb(doc, bin)
}

fn spec_ext() -> Value {
    serde_json::json!({"kernel": "ellipse", "colorSpace": "srgb_rec709_display"})
}

#[test]
fn export_is_y_up_and_color_0_is_linear() {
    let mut set = GaussianSet::empty(0);
    // Up in our frame is -y; sRGB 0.5 grey.
    set.push([0.0, -1.0, 0.0], [0.0; 3], [1.0, 0.0, 0.0, 0.0], 0.0, &[[0.0; 3]]);
    let bytes = encode_glb(&set).unwrap();
    let g = gltf::binary::Glb::from_slice(&bytes).unwrap();
    let doc: json::Root = serde_json::from_slice(&g.json).unwrap();
    let v: Value = serde_json::from_slice(&g.json).unwrap();
    let attr = |name: &str| v["meshes"][0]["primitives"][0]["attributes"][name].as_u64().unwrap() as usize;
    let bin = g.bin.as_deref().unwrap();
    let (pos, _) = read_accessor(&doc, bin, attr("POSITION"), &[3], allowed::FLOAT, "POSITION").unwrap();
    assert!(pos[1] > 0.999 && pos[0].abs() < 1e-6 && pos[2].abs() < 1e-6, "glTF is +Y up: {pos:?}");
    let (col, _) = read_accessor(&doc, bin, attr("COLOR_0"), &[4], allowed::UNIT, "COLOR_0").unwrap();
    assert!((col[0] - 0.214_041_14).abs() < 1e-6, "sRGB 0.5 is linear 0.214: {col:?}");
    assert_eq!(v["meshes"][0]["primitives"][0]["extensions"][EXTENSION]["colorSpace"], "srgb_rec709_display");
    let back = parse_glb(&bytes).unwrap();
    assert!((back.means[0][1] + 1.0).abs() < 1e-6);
}

#[test]
fn a_file_as_other_tools_lay_it_out_reads_with_its_node_transform() {
    // The node moves by (10, 0, 0) and turns half a turn about Z, as if the
    // exporter had put our frame's turn in the node instead of the data.
    let node = serde_json::json!({"mesh": 0, "translation": [10.0, 0.0, 0.0], "rotation": [0.0, 0.0, 1.0, 0.0]});
    let set = parse_glb(&foreign(node, spec_ext(), Some(0), 5122)).unwrap();
    assert_eq!(set.len(), 2);
    // Global: Rz(pi) p + (10, 0, 0); then back to our frame by Rz(pi) again.
    let expect = [[-9.0f32, 2.0, 3.0], [-10.0, 0.0, 0.0]];
    for (m, e) in set.means.iter().zip(&expect) {
        assert!((0..3).all(|a| (m[a] - e[a]).abs() < 1e-5), "{m:?} vs {e:?}");
    }
    assert!((set.log_scales[1][0] - 3f32.ln()).abs() < 1e-6, "u8 scales are raw values");
    assert!((sigmoid(set.opacity_logits[1]) - 32768.0 / 65535.0).abs() < 1e-5);
    // Quantised rotations come back unit length.
    let q = set.rotations[1];
    assert!((q.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-6, "{q:?}");
    // COLOR_0 (linear red) gives the DC term of sRGB red.
    assert!((0.5 + SH_C0 * set.sh[0][0] - 1.0).abs() < 1e-5 && (0.5 + SH_C0 * set.sh[0][1]).abs() < 1e-5);
    // A node matrix does the same as its TRS.
    let m = serde_json::json!({"mesh": 0, "matrix": [-1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 10.0, 0.0, 0.0, 1.0]});
    let by_matrix = parse_glb(&foreign(m, spec_ext(), Some(0), 5122)).unwrap();
    assert!(by_matrix.means.iter().flatten().zip(set.means.iter().flatten()).all(|(a, b)| (a - b).abs() < 1e-5));
}

#[test]
fn what_the_extension_does_not_allow_is_refused_by_name() {
    let node = || serde_json::json!({"mesh": 0});
    let err = |bytes: Vec<u8>| parse_glb(&bytes).unwrap_err().0;
    let e = err(foreign(
        node(),
        serde_json::json!({"kernel": "customShape", "colorSpace": "srgb_rec709_display"}),
        Some(0),
        5122,
    ));
    assert!(e.contains("kernel \"customShape\""), "{e}");
    let e = err(foreign(
        node(),
        serde_json::json!({"kernel": "ellipse", "colorSpace": "lin_rec709_display"}),
        Some(0),
        5122,
    ));
    assert!(e.contains("lin_rec709_display"), "{e}");
    let e = err(foreign(node(), spec_ext(), None, 5122));
    assert!(e.contains("mode is 4"), "{e}");
    let e = err(foreign(node(), spec_ext(), Some(0), 5125));
    assert!(e.contains("ROTATION") && e.contains("unsigned int"), "{e}");
    let scaled = serde_json::json!({"mesh": 0, "scale": [1.0, 2.0, 1.0]});
    assert!(err(foreign(scaled, spec_ext(), Some(0), 5122)).contains("not uniform"));
    // A required extension this reader does not know.
    let bytes = foreign(node(), spec_ext(), Some(0), 5122);
    let g = gltf::binary::Glb::from_slice(&bytes).unwrap();
    let mut v: Value = serde_json::from_slice(&g.json).unwrap();
    v["extensionsRequired"] = serde_json::json!(["KHR_draco_mesh_compression"]);
    let e = err(glb(v, g.bin.unwrap().into_owned()));
    assert!(e.contains("requires the extension KHR_draco_mesh_compression"), "{e}");
}

#[test]
fn every_gaussian_primitive_is_read() {
    let set = ttt_scene::demo::demo_scene(10);
    let bytes = encode_glb(&set).unwrap();
    let g = gltf::binary::Glb::from_slice(&bytes).unwrap();
    let mut v: Value = serde_json::from_slice(&g.json).unwrap();
    // The same primitive twice in the mesh, and the node instanced twice through a parent.
    let p = v["meshes"][0]["primitives"][0].clone();
    v["meshes"][0]["primitives"] = serde_json::json!([p.clone(), p]);
    v["nodes"] = serde_json::json!([{"children": [1, 2]}, {"mesh": 0}, {"mesh": 0, "translation": [0.0, 5.0, 0.0]}]);
    v["scenes"] = serde_json::json!([{"nodes": [0]}]);
    let back = parse_glb(&glb(v, g.bin.unwrap().into_owned())).unwrap();
    assert_eq!(back.len(), 4 * set.len());
}
