//! Binary glTF 2.0 (.glb) with the KHR_gaussian_splatting extension: a POINTS
//! primitive whose attributes are POSITION, KHR_gaussian_splatting:ROTATION
//! (unit quaternion, x y z w), :SCALE (linear standard deviations, as this
//! project's issue specifies the ratified extension), :OPACITY (0..1) and the
//! SH coefficients one attribute per coefficient (:SH_DEGREE_l_COEF_n, raw,
//! the DC term too), plus COLOR_0 (diffuse rgb and opacity) as the fallback
//! for viewers without the extension. Coordinates are written as they are
//! (the scene's own world frame; glTF's y-up is not imposed).
//!
//! gltf-json 1.4.1 has no semantic for `prefix:NAME` attributes, so the
//! document is built with its types and those attributes are added to the
//! serialised JSON; the container is written and read with `gltf::binary::Glb`.

use std::borrow::Cow;
use std::path::Path;

use gltf_json as json;
use json::validation::Checked::Valid;
use serde_json::Value;

use ttt_scene::gaussians::{logit, normalize_quat, sigmoid, GaussianSet};
use ttt_scene::sh::sh_coeff_count;

/// The extension's name.
pub const EXTENSION: &str = "KHR_gaussian_splatting";
const SH_C0: f32 = 0.282_094_8;

/// A .glb problem (the caller adds the path).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct GlbProblem(pub String);

fn problem(m: impl Into<String>) -> GlbProblem {
    GlbProblem(m.into())
}

/// The attribute name of SH coefficient `k` (0-based over all bands).
pub fn sh_attribute(k: usize) -> String {
    let l = (k as f64).sqrt() as usize;
    format!("{EXTENSION}:SH_DEGREE_{l}_COEF_{}", k - l * l)
}

/// Encodes `set` as a .glb.
pub fn encode_glb(set: &GaussianSet) -> Result<Vec<u8>, GlbProblem> {
    set.validate().map_err(|e| problem(e.to_string()))?;
    let n = set.len();
    let k = sh_coeff_count(set.sh_degree);
    // (name, components, data): every attribute a tightly packed float accessor.
    let mut attrs: Vec<(String, usize, Vec<f32>)> = Vec::new();
    attrs.push(("POSITION".into(), 3, set.means.iter().flatten().copied().collect()));
    let color: Vec<f32> = (0..n)
        .flat_map(|i| {
            let dc = set.sh[i * k];
            [0, 1, 2].map(|c| (0.5 + SH_C0 * dc[c]).clamp(0.0, 1.0)).into_iter().chain([sigmoid(set.opacity_logits[i])])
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
    root.push(json::Buffer {
        byte_length: json::validation::USize64::from(bin.len()),
        extensions: None,
        extras: Default::default(),
        name: None,
        uri: None,
    });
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
    let mesh = root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        name: Some("gaussians".into()),
        primitives: vec![primitive],
        weights: None,
    });
    let node = root.push(json::Node { mesh: Some(mesh), ..Default::default() });
    let scene = root.push(json::Scene { extensions: None, extras: Default::default(), name: None, nodes: vec![node] });
    root.scene = Some(scene);

    let mut doc = serde_json::to_value(&root).map_err(|e| problem(e.to_string()))?;
    let map: serde_json::Map<String, Value> =
        attrs.iter().enumerate().map(|(i, (name, _, _))| (name.clone(), Value::from(i))).collect();
    doc["meshes"][0]["primitives"][0]["attributes"] = Value::Object(map);
    let json_bytes = serde_json::to_vec(&doc).map_err(|e| problem(e.to_string()))?;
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

/// Reads one accessor as floats (float, or normalised integer types), `comps` per element.
fn read_accessor(doc: &json::Root, bin: &[u8], index: usize, comps: usize, what: &str) -> Result<Vec<f32>, GlbProblem> {
    use json::accessor::ComponentType as C;
    let acc = doc.accessors.get(index).ok_or_else(|| problem(format!("{what}: accessor {index} does not exist")))?;
    let count = acc.count.0 as usize;
    let got = match acc.type_ {
        Valid(t) => t.multiplicity(),
        _ => 0,
    };
    if got != comps {
        return Err(problem(format!("{what}: accessor {index} has {got} components, expected {comps}")));
    }
    let ct = match acc.component_type {
        Valid(c) => c.0,
        _ => return Err(problem(format!("{what}: accessor {index} has an invalid component type"))),
    };
    let view_index = acc.buffer_view.ok_or_else(|| {
        problem(format!("{what}: accessor {index} has no buffer view (sparse-only accessors are not supported)"))
    })?;
    let view = doc
        .buffer_views
        .get(view_index.value())
        .ok_or_else(|| problem(format!("{what}: buffer view {} does not exist", view_index.value())))?;
    let size = ct.size();
    let stride = view.byte_stride.map_or(size * comps, |s| s.0);
    let start = view.byte_offset.map_or(0, |o| o.0 as usize) + acc.byte_offset.map_or(0, |o| o.0 as usize);
    let end = if count == 0 { start } else { start + (count - 1) * stride + size * comps };
    if end > bin.len() || end > view.byte_offset.map_or(0, |o| o.0 as usize) + view.byte_length.0 as usize {
        return Err(problem(format!("{what}: accessor {index} reaches past its buffer")));
    }
    let mut out = Vec::with_capacity(count * comps);
    for e in 0..count {
        for c in 0..comps {
            let o = start + e * stride + c * size;
            let b = &bin[o..o + size];
            let v = match ct {
                C::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                C::I8 => (b[0] as i8 as f32 / 127.0).max(-1.0),
                C::U8 => b[0] as f32 / 255.0,
                C::I16 => (i16::from_le_bytes([b[0], b[1]]) as f32 / 32767.0).max(-1.0),
                C::U16 => u16::from_le_bytes([b[0], b[1]]) as f32 / 65535.0,
                C::U32 => return Err(problem(format!("{what}: 32-bit integer attributes are not allowed"))),
            };
            if !acc.normalized && ct != C::F32 {
                return Err(problem(format!("{what}: integer attributes must be normalized")));
            }
            out.push(v);
        }
    }
    Ok(out)
}

/// Decodes the first KHR_gaussian_splatting primitive of a .glb.
pub fn parse_glb(bytes: &[u8]) -> Result<GaussianSet, GlbProblem> {
    let glb = gltf::binary::Glb::from_slice(bytes).map_err(|e| problem(format!("not a binary glTF file ({e})")))?;
    let bin = glb.bin.as_deref().ok_or_else(|| problem("the file has no binary chunk"))?;
    let value: Value =
        serde_json::from_slice(&glb.json).map_err(|e| problem(format!("the JSON chunk is not valid JSON ({e})")))?;
    let doc: json::Root = serde_json::from_value(value.clone())
        .map_err(|e| problem(format!("the JSON chunk is not a glTF document ({e})")))?;
    let primitive = value["meshes"]
        .as_array()
        .into_iter()
        .flatten()
        .flat_map(|m| m["primitives"].as_array().into_iter().flatten())
        .find(|p| p["extensions"].get(EXTENSION).is_some())
        .ok_or_else(|| problem(format!("no mesh primitive uses {EXTENSION}")))?;
    let attrs = primitive["attributes"].as_object().ok_or_else(|| problem("the primitive has no attributes"))?;
    let index = |name: &str| attrs.get(name).and_then(Value::as_u64).map(|i| i as usize);
    let required = |name: String, comps| {
        let i = index(&name).ok_or_else(|| problem(format!("the primitive has no {name} attribute")))?;
        read_accessor(&doc, bin, i, comps, &name)
    };
    let pos = required("POSITION".into(), 3)?;
    let rot = required(format!("{EXTENSION}:ROTATION"), 4)?;
    let scale = required(format!("{EXTENSION}:SCALE"), 3)?;
    let opacity = required(format!("{EXTENSION}:OPACITY"), 1)?;
    let degree = (0..=3u32).rev().find(|&d| index(&sh_attribute(sh_coeff_count(d) - 1)).is_some()).unwrap_or(0);
    let k = sh_coeff_count(degree);
    let n = pos.len() / 3;
    let mut sh = vec![[0.0f32; 3]; n * k];
    for c in 0..k {
        let name = sh_attribute(c);
        let data = match index(&name) {
            Some(i) => read_accessor(&doc, bin, i, 3, &name)?,
            // No SH at all: the fallback colour gives the DC term.
            None if c == 0 => match index("COLOR_0") {
                Some(i) => read_accessor(&doc, bin, i, 4, "COLOR_0")?
                    .chunks_exact(4)
                    .flat_map(|p| [0, 1, 2].map(|ch| (p[ch] - 0.5) / SH_C0))
                    .collect(),
                None => return Err(problem(format!("the primitive has neither {name} nor COLOR_0"))),
            },
            None => return Err(problem(format!("SH degree {degree} is incomplete: {name} is missing"))),
        };
        if data.len() != n * 3 {
            return Err(problem(format!("{name} has {} entries, POSITION has {n}", data.len() / 3)));
        }
        for i in 0..n {
            sh[i * k + c] = [data[3 * i], data[3 * i + 1], data[3 * i + 2]];
        }
    }
    for (name, len, per) in [("ROTATION", rot.len(), 4), ("SCALE", scale.len(), 3), ("OPACITY", opacity.len(), 1)] {
        if len != n * per {
            return Err(problem(format!("{EXTENSION}:{name} has {} entries, POSITION has {n}", len / per)));
        }
    }
    let mut set = GaussianSet::empty(degree);
    for i in 0..n {
        let s = [0, 1, 2].map(|a| scale[3 * i + a].max(1e-30).ln());
        let q = [rot[4 * i + 3], rot[4 * i], rot[4 * i + 1], rot[4 * i + 2]];
        let o = logit(opacity[i].clamp(1e-7, 1.0 - 1e-7));
        set.push([pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]], s, q, o, &sh[i * k..(i + 1) * k]);
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_every_parameter() {
        let mut set = ttt_scene::demo::demo_scene(50);
        // Unit quaternions: the format stores them normalised.
        set.rotations = set.rotations.iter().map(|&q| normalize_quat(q)).collect();
        let bytes = encode_glb(&set).unwrap();
        let back = parse_glb(&bytes).unwrap();
        assert_eq!(back.len(), set.len());
        assert_eq!(back.sh_degree, set.sh_degree);
        let close =
            |a: &[f32], b: &[f32], tol: f32| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol * (1.0 + x.abs()));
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
}
