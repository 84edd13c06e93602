//! Encoding a Gaussian set as a .glb.

use std::borrow::Cow;
use std::path::Path;

use gltf_json as json;
use json::validation::Checked::Valid;
use serde_json::Value;

use ttt_scene::gaussians::{normalize_quat, sigmoid, GaussianSet};
use ttt_scene::sh::sh_coeff_count;

use super::*;

/// Encodes `set` (our +Y-down frame) as a .glb (glTF's +Y-up frame).
pub fn encode_glb(set: &GaussianSet) -> Result<Vec<u8>, GlbProblem> {
    set.validate().map_err(|e| problem(e.to_string()))?;
    let set = &to_gltf_frame().apply(set);
    let n = set.len();
    let k = sh_coeff_count(set.sh_degree);
    // (name, components, data): every attribute a tightly packed float accessor.
    let mut attrs: Vec<(String, usize, Vec<f32>)> = Vec::new();
    attrs.push(("POSITION".into(), 3, set.means.iter().flatten().copied().collect()));
    let color: Vec<f32> = (0..n)
        .flat_map(|i| {
            let dc = set.sh[i * k];
            let rgb = [0, 1, 2].map(|c| srgb_to_linear((0.5 + SH_C0 * dc[c]).clamp(0.0, 1.0)));
            rgb.into_iter().chain([sigmoid(set.opacity_logits[i])])
        })
        .collect();
    attrs.push(("COLOR_0".into(), 4, color));
    let rot: Vec<f32> = set
        .rotations
        .iter()
        .flat_map(|&q| {
            let [w, x, y, z] = normalize_quat(q);
            [x, y, z, w]
        })
        .collect();
    attrs.push((format!("{EXTENSION}:ROTATION"), 4, rot));
    attrs.push((format!("{EXTENSION}:SCALE"), 3, set.log_scales.iter().flat_map(|s| s.map(f32::exp)).collect()));
    attrs.push((format!("{EXTENSION}:OPACITY"), 1, set.opacity_logits.iter().map(|&o| sigmoid(o)).collect()));
    for c in 0..k {
        attrs.push((sh_attribute(c), 3, (0..n).flat_map(|i| set.sh[i * k + c]).collect()));
    }

    let mut root = json::Root::default();
    root.asset.generator = Some(format!("ttt-studio {}", env!("CARGO_PKG_VERSION")));
    root.extensions_used = vec![EXTENSION.into()];
    let mut bin: Vec<u8> = Vec::new();
    for (name, comps, data) in &attrs {
        let offset = bin.len();
        bin.extend(data.iter().flat_map(|v| v.to_le_bytes()));
        let view = root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: json::validation::USize64::from(data.len() * 4),
            byte_offset: Some(json::validation::USize64::from(offset)),
            byte_stride: None,
            extensions: None,
            extras: Default::default(),
            name: None,
            target: Some(Valid(json::buffer::Target::ArrayBuffer)),
        });
        let (min, max) = if name == "POSITION" {
            let mut lo = [f32::INFINITY; 3];
            let mut hi = [f32::NEG_INFINITY; 3];
            for p in data.chunks_exact(3) {
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
            (Some(serde_json::json!(lo)), Some(serde_json::json!(hi)))
        } else {
            (None, None)
        };
        root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: json::validation::USize64::from(n),
            component_type: Valid(json::accessor::GenericComponentType(json::accessor::ComponentType::F32)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(match comps {
                1 => json::accessor::Type::Scalar,
                3 => json::accessor::Type::Vec3,
                _ => json::accessor::Type::Vec4,
            }),
            min,
            max,
            name: Some(name.clone()),
            normalized: false,
            sparse: None,
        });
    }
    let mut ext = serde_json::Map::new();
    ext.insert(
        EXTENSION.into(),
        serde_json::json!({"kernel": "ellipse", "colorSpace": "srgb_rec709_display", "projection": "perspective", "sortingMethod": "cameraDistance"}),
    );
    let primitive = json::mesh::Primitive {
        attributes: Default::default(),
        extensions: Some(json::extensions::mesh::Primitive { others: ext }),
        extras: Default::default(),
        indices: None,
        material: None,
        mode: Valid(json::mesh::Mode::Points),
        targets: None,
    };
    let names = attrs.iter().enumerate().map(|(i, (name, _, _))| (name.clone(), i as u32)).collect();
    let doc = single_mesh_document(root, bin.len(), primitive, "gaussians", names)?;
    container(&doc, bin)
}

/// The document of one buffer (`bin_len` bytes) and one mesh of one primitive on the scene's
/// only node, with the primitive's attributes as `(name, accessor)`: gltf-json keys attributes
/// by a semantic enum, so our extension's names are written into the JSON directly.
pub(crate) fn single_mesh_document(
    mut root: json::Root,
    bin_len: usize,
    primitive: json::mesh::Primitive,
    name: &str,
    attributes: Vec<(String, u32)>,
) -> Result<Value, GlbProblem> {
    root.push(json::Buffer {
        byte_length: json::validation::USize64::from(bin_len),
        extensions: None,
        extras: Default::default(),
        name: None,
        uri: None,
    });
    let mesh = root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        name: Some(name.into()),
        primitives: vec![primitive],
        weights: None,
    });
    let node = root.push(json::Node { mesh: Some(mesh), ..Default::default() });
    let scene = root.push(json::Scene { extensions: None, extras: Default::default(), name: None, nodes: vec![node] });
    root.scene = Some(scene);
    let mut doc = serde_json::to_value(&root).map_err(|e| problem(e.to_string()))?;
    let map: serde_json::Map<String, Value> = attributes.into_iter().map(|(n, i)| (n, Value::from(i))).collect();
    doc["meshes"][0]["primitives"][0]["attributes"] = Value::Object(map);
    Ok(doc)
}

/// The binary container of a JSON document and its buffer.
pub(crate) fn container(doc: &Value, bin: Vec<u8>) -> Result<Vec<u8>, GlbProblem> {
    let json_bytes = serde_json::to_vec(doc).map_err(|e| problem(e.to_string()))?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: Cow::Owned(json_bytes),
        bin: Some(Cow::Owned(bin)),
    };
    glb.to_vec().map_err(|e| problem(e.to_string()))
}

/// Writes `set` as a .glb, atomically.
pub fn write_glb(path: &Path, set: &GaussianSet) -> Result<(), crate::scene_file::SceneFileError> {
    let bytes = encode_glb(set).map_err(|e| crate::scene_file::SceneFileError::format(path, e.0))?;
    ttt_scene::atomic_write::write_atomic(path, |w| std::io::Write::write_all(w, &bytes))
        .map_err(|error| crate::scene_file::SceneFileError::Io { path: path.into(), error })
}
