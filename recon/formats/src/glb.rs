//! Binary glTF 2.0 (.glb) with KHR_gaussian_splatting, as its Release
//! Candidate text specifies it (not yet ratified; checked against the
//! KhronosGroup/glTF text of July 2026): a POINTS primitive with `kernel`
//! "ellipse" and `colorSpace` "srgb_rec709_display", whose attributes are
//! POSITION, KHR_gaussian_splatting:ROTATION (unit quaternion, x y z w),
//! :SCALE (linear), :OPACITY (0..1) and the SH coefficients one attribute per
//! coefficient (:SH_DEGREE_l_COEF_n, the DC term too), plus COLOR_0 as the
//! point-cloud fallback: the diffuse colour clamped to [0, 1] and decoded from
//! sRGB to linear (glTF's COLOR_0 is linear), with opacity as alpha.
//!
//! Frames: glTF is +Y up; our scenes keep the PLY/COLMAP convention (+Y
//! down). Export turns the data by half a turn about Z, the turn PlayCanvas's
//! tools (SuperSplat, splat-transform) apply to PLY-convention data, so the
//! file opens upright there; import applies every node's transform down to
//! the primitive and then turns back. Means, rotations and SH are all turned.
//!
//! Reading takes every Gaussian primitive of the default scene (or of all
//! root nodes), accepts the accessor component types the extension allows
//! (normalized i8/i16 rotations, renormalised; u8/u16 scales normalized or
//! not; normalized u8/u16 opacity; COLOR_0 VEC3 or VEC4) and rejects others,
//! other kernels and colour spaces, non-POINTS modes and required extensions
//! it does not know, each with a message naming what was found.
//!
//! gltf-json 1.4.1 has no semantic for `prefix:NAME` attributes, so the
//! document is built with its types and those attributes are added to the
//! serialised JSON; the container is written and read with `gltf::binary::Glb`.

use std::borrow::Cow;
use std::path::Path;

use gltf_json as json;
use json::validation::Checked::Valid;
use serde_json::Value;

use glam::{DMat4, DQuat, DVec3};
use ttt_scene::gaussians::{logit, normalize_quat, sigmoid, GaussianSet};
use ttt_scene::sh::sh_coeff_count;
use ttt_scene::similarity::Similarity;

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

/// Half a turn about Z: our +Y-down scene frame to glTF's +Y up.
pub fn to_gltf_frame() -> Similarity {
    Similarity::rotation(DQuat::from_rotation_z(std::f64::consts::PI))
}

/// Back from glTF's frame: the inverse turn, so a round trip gives every quaternion back with its sign.
pub fn from_gltf_frame() -> Similarity {
    Similarity::rotation(DQuat::from_rotation_z(-std::f64::consts::PI))
}

/// sRGB transfer function, encoded value to linear (IEC 61966-2-1).
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear to sRGB-encoded.
pub fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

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
    container(&doc, bin)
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

/// The component types an attribute may use: (type, normalized).
type Allowed = &'static [(json::accessor::ComponentType, bool)];

mod allowed {
    use super::json::accessor::ComponentType as C;
    use super::Allowed;
    pub const FLOAT: Allowed = &[(C::F32, false)];
    pub const ROTATION: Allowed = &[(C::F32, false), (C::I8, true), (C::I16, true)];
    pub const SCALE: Allowed = &[(C::F32, false), (C::U8, false), (C::U8, true), (C::U16, false), (C::U16, true)];
    pub const UNIT: Allowed = &[(C::F32, false), (C::U8, true), (C::U16, true)];
}

fn type_name(ct: json::accessor::ComponentType, normalized: bool) -> String {
    use json::accessor::ComponentType as C;
    let base = match ct {
        C::F32 => "float",
        C::I8 => "signed byte",
        C::U8 => "unsigned byte",
        C::I16 => "signed short",
        C::U16 => "unsigned short",
        C::U32 => "unsigned int",
    };
    if normalized && ct != C::F32 {
        format!("{base} normalized")
    } else {
        base.to_string()
    }
}

/// Reads one accessor as floats, `comps` of the listed counts per element, of an allowed component type.
fn read_accessor(
    doc: &json::Root,
    bin: &[u8],
    index: usize,
    comps: &[usize],
    allowed: Allowed,
    what: &str,
) -> Result<(Vec<f32>, usize), GlbProblem> {
    use json::accessor::ComponentType as C;
    let acc = doc.accessors.get(index).ok_or_else(|| problem(format!("{what}: accessor {index} does not exist")))?;
    let count = acc.count.0 as usize;
    let got = match acc.type_ {
        Valid(t) => t.multiplicity(),
        _ => 0,
    };
    if !comps.contains(&got) {
        return Err(problem(format!("{what}: accessor {index} has {got} components, expected {comps:?}")));
    }
    let ct = match acc.component_type {
        Valid(c) => c.0,
        _ => return Err(problem(format!("{what}: accessor {index} has an invalid component type"))),
    };
    let normalized = acc.normalized && ct != C::F32;
    if !allowed.contains(&(ct, normalized)) {
        let list: Vec<String> = allowed.iter().map(|&(c, n)| type_name(c, n)).collect();
        return Err(problem(format!(
            "{what}: component type {} is not allowed (the extension allows {})",
            type_name(ct, normalized),
            list.join(", ")
        )));
    }
    let view_index = acc.buffer_view.ok_or_else(|| {
        problem(format!("{what}: accessor {index} has no buffer view (sparse-only accessors are not supported)"))
    })?;
    let view = doc
        .buffer_views
        .get(view_index.value())
        .ok_or_else(|| problem(format!("{what}: buffer view {} does not exist", view_index.value())))?;
    let size = ct.size();
    let stride = view.byte_stride.map_or(size * got, |s| s.0);
    let view_start = view.byte_offset.map_or(0, |o| o.0 as usize);
    let start = view_start.saturating_add(acc.byte_offset.map_or(0, |o| o.0 as usize));
    // Checked arithmetic: a huge count in a hostile file must not wrap or allocate.
    let end = if count == 0 {
        Some(start)
    } else {
        (count - 1).checked_mul(stride).and_then(|v| v.checked_add(start)).and_then(|v| v.checked_add(size * got))
    };
    let view_end = view_start.saturating_add(view.byte_length.0 as usize);
    match end {
        Some(end) if end <= bin.len() && end <= view_end => {}
        _ => return Err(problem(format!("{what}: accessor {index} reaches past its buffer"))),
    }
    let mut out = Vec::with_capacity(count * got);
    for e in 0..count {
        for c in 0..got {
            let o = start + e * stride + c * size;
            let b = &bin[o..o + size];
            let v = match (ct, normalized) {
                (C::F32, _) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                (C::I8, _) => (b[0] as i8 as f32 / 127.0).max(-1.0),
                (C::U8, true) => b[0] as f32 / 255.0,
                (C::U8, false) => b[0] as f32,
                (C::I16, _) => (i16::from_le_bytes([b[0], b[1]]) as f32 / 32767.0).max(-1.0),
                (C::U16, true) => u16::from_le_bytes([b[0], b[1]]) as f32 / 65535.0,
                (C::U16, false) => u16::from_le_bytes([b[0], b[1]]) as f32,
                (C::U32, _) => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32,
            };
            out.push(v);
        }
    }
    Ok((out, got))
}

/// A node's local transform as a similarity (matrix or TRS); non-uniform or negative scale is refused.
fn node_transform(node: &Value, index: usize) -> Result<Similarity, GlbProblem> {
    let nums = |key: &str, n: usize| -> Result<Option<Vec<f64>>, GlbProblem> {
        match node.get(key) {
            None => Ok(None),
            Some(v) => {
                let a: Option<Vec<f64>> = v.as_array().map(|a| a.iter().filter_map(Value::as_f64).collect());
                match a {
                    Some(a) if a.len() == n && a.iter().all(|x| x.is_finite()) => Ok(Some(a)),
                    _ => Err(problem(format!("node {index}: \"{key}\" is not {n} finite numbers"))),
                }
            }
        }
    };
    let (t, r, s) = if let Some(m) = nums("matrix", 16)? {
        let m = DMat4::from_cols_array(&m.try_into().unwrap_or([0.0; 16]));
        let (s, r, t) = m.to_scale_rotation_translation();
        if !m.is_finite() || m.determinant() <= 0.0 {
            return Err(problem(format!("node {index}: the matrix is not a rotation with positive scale")));
        }
        (t, r, s)
    } else {
        let t = nums("translation", 3)?.map_or(DVec3::ZERO, |v| DVec3::new(v[0], v[1], v[2]));
        let r = nums("rotation", 4)?.map_or(DQuat::IDENTITY, |v| DQuat::from_xyzw(v[0], v[1], v[2], v[3]).normalize());
        let s = nums("scale", 3)?.map_or(DVec3::ONE, |v| DVec3::new(v[0], v[1], v[2]));
        (t, r, s)
    };
    if s.min_element() <= 0.0 || (s.max_element() - s.min_element()) > 1e-5 * s.max_element() {
        return Err(problem(format!(
            "node {index}: scale {:?} is not uniform and positive (splats cannot follow a non-uniform node scale)",
            s.to_array()
        )));
    }
    Ok(Similarity { rotation: r, scale: s.x, translation: t })
}

/// Decodes every KHR_gaussian_splatting primitive of the scene, in our +Y-down frame.
pub fn parse_glb(bytes: &[u8]) -> Result<GaussianSet, GlbProblem> {
    let glb = gltf::binary::Glb::from_slice(bytes).map_err(|e| problem(format!("not a binary glTF file ({e})")))?;
    let bin = glb.bin.as_deref().ok_or_else(|| problem("the file has no binary chunk"))?;
    let value: Value =
        serde_json::from_slice(&glb.json).map_err(|e| problem(format!("the JSON chunk is not valid JSON ({e})")))?;
    let doc: json::Root = serde_json::from_value(value.clone())
        .map_err(|e| problem(format!("the JSON chunk is not a glTF document ({e})")))?;
    for req in value["extensionsRequired"].as_array().into_iter().flatten() {
        let name = req.as_str().unwrap_or_default();
        if name != EXTENSION {
            return Err(problem(format!("the file requires the extension {name}, which ttt-studio does not support")));
        }
    }
    let nodes = value["nodes"].as_array().cloned().unwrap_or_default();
    let meshes = value["meshes"].as_array().cloned().unwrap_or_default();
    // Roots: the default scene's nodes, else the first scene's, else every node no other node lists as a child.
    let scene = value["scene"].as_u64().map(|s| s as usize).unwrap_or(0);
    let roots: Vec<usize> = match value["scenes"].get(scene).and_then(|s| s["nodes"].as_array()) {
        Some(list) => list.iter().filter_map(Value::as_u64).map(|i| i as usize).collect(),
        None => {
            let children: std::collections::HashSet<u64> = nodes
                .iter()
                .flat_map(|n| n["children"].as_array().into_iter().flatten().filter_map(Value::as_u64))
                .collect();
            (0..nodes.len()).filter(|i| !children.contains(&(*i as u64))).collect()
        }
    };
    let mut stack: Vec<(usize, Similarity, usize)> = roots.into_iter().map(|r| (r, Similarity::IDENTITY, 0)).collect();
    let mut parts: Vec<GaussianSet> = Vec::new();
    while let Some((i, parent, depth)) = stack.pop() {
        let node = nodes.get(i).ok_or_else(|| problem(format!("node {i} does not exist")))?;
        if depth > 64 {
            return Err(problem("the node hierarchy is deeper than 64 levels (a cycle?)"));
        }
        let global = parent.after(&node_transform(node, i)?);
        if let Some(m) = node["mesh"].as_u64() {
            let mesh = meshes.get(m as usize).ok_or_else(|| problem(format!("node {i}: mesh {m} does not exist")))?;
            for (p, primitive) in mesh["primitives"].as_array().into_iter().flatten().enumerate() {
                if primitive["extensions"].get(EXTENSION).is_some() {
                    let local = parse_primitive(&doc, bin, primitive)
                        .map_err(|e| problem(format!("mesh {m} primitive {p}: {}", e.0)))?;
                    parts.push(from_gltf_frame().after(&global).apply(&local));
                }
            }
        }
        for c in node["children"].as_array().into_iter().flatten().filter_map(Value::as_u64) {
            stack.push((c as usize, global, depth + 1));
        }
    }
    if parts.is_empty() {
        return Err(problem(format!("no mesh primitive of the scene uses {EXTENSION}")));
    }
    let degree = parts.iter().map(|s| s.sh_degree).min().unwrap_or(0);
    let mut set = GaussianSet::empty(degree);
    let k = sh_coeff_count(degree);
    for part in &parts {
        for i in 0..part.len() {
            set.push(part.means[i], part.log_scales[i], part.rotations[i], part.opacity_logits[i], &part.sh_of(i)[..k]);
        }
    }
    Ok(set)
}

/// One Gaussian primitive in its node's local frame.
fn parse_primitive(doc: &json::Root, bin: &[u8], primitive: &Value) -> Result<GaussianSet, GlbProblem> {
    let ext = &primitive["extensions"][EXTENSION];
    match ext["kernel"].as_str() {
        Some("ellipse") => {}
        Some(k) => return Err(problem(format!("kernel \"{k}\" is not supported (only \"ellipse\")"))),
        None => return Err(problem("the extension object has no \"kernel\" (required; \"ellipse\")")),
    }
    match ext["colorSpace"].as_str() {
        // Older drafts wrote no colour space; their colours are sRGB as in 3DGS.
        Some("srgb_rec709_display") | None => {}
        Some(c) => {
            return Err(problem(format!(
                "colorSpace \"{c}\" is not supported (only \"srgb_rec709_display\", the colour space 3DGS trains in)"
            )))
        }
    }
    // glTF's default mode is 4 (triangles).
    let mode = primitive.get("mode").and_then(Value::as_u64).unwrap_or(4);
    if mode != 0 {
        return Err(problem(format!("mode is {mode}; Gaussian primitives must be POINTS (0)")));
    }
    let attrs = primitive["attributes"].as_object().ok_or_else(|| problem("the primitive has no attributes"))?;
    let index = |name: &str| attrs.get(name).and_then(Value::as_u64).map(|i| i as usize);
    let required = |name: String, comps: usize, allowed| {
        let i = index(&name).ok_or_else(|| problem(format!("the primitive has no {name} attribute")))?;
        Ok::<_, GlbProblem>(read_accessor(doc, bin, i, &[comps], allowed, &name)?.0)
    };
    let pos = required("POSITION".into(), 3, allowed::FLOAT)?;
    let rot = required(format!("{EXTENSION}:ROTATION"), 4, allowed::ROTATION)?;
    let scale = required(format!("{EXTENSION}:SCALE"), 3, allowed::SCALE)?;
    let opacity = required(format!("{EXTENSION}:OPACITY"), 1, allowed::UNIT)?;
    let degree = (0..=3u32).rev().find(|&d| index(&sh_attribute(sh_coeff_count(d) - 1)).is_some()).unwrap_or(0);
    let k = sh_coeff_count(degree);
    let n = pos.len() / 3;
    let mut sh = vec![[0.0f32; 3]; n * k];
    for c in 0..k {
        let name = sh_attribute(c);
        let data = match index(&name) {
            Some(i) => read_accessor(doc, bin, i, &[3], allowed::FLOAT, &name)?.0,
            // No SH at all: the fallback colour (linear, VEC3 or VEC4) gives the DC term.
            None if c == 0 => match index("COLOR_0") {
                Some(i) => {
                    let (rgb, comps) = read_accessor(doc, bin, i, &[3, 4], allowed::UNIT, "COLOR_0")?;
                    rgb.chunks_exact(comps)
                        .flat_map(|p| [0, 1, 2].map(|ch| (linear_to_srgb(p[ch]) - 0.5) / SH_C0))
                        .collect()
                }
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
        // Quantised quaternions are renormalised (x y z w in the file).
        let q = normalize_quat([rot[4 * i + 3], rot[4 * i], rot[4 * i + 1], rot[4 * i + 2]]);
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
        v["nodes"] =
            serde_json::json!([{"children": [1, 2]}, {"mesh": 0}, {"mesh": 0, "translation": [0.0, 5.0, 0.0]}]);
        v["scenes"] = serde_json::json!([{"nodes": [0]}]);
        let back = parse_glb(&glb(v, g.bin.unwrap().into_owned())).unwrap();
        assert_eq!(back.len(), 4 * set.len());
    }
}
