//! Decoding a .glb: every Gaussian primitive of the default scene, with its node transforms.

use gltf_json as json;
use json::validation::Checked::Valid;
use serde_json::Value;

use glam::{DMat4, DQuat, DVec3};
use ttt_scene::gaussians::{logit, normalize_quat, GaussianSet};
use ttt_scene::sh::sh_coeff_count;
use ttt_scene::similarity::Similarity;

use super::*;

/// The component types an attribute may use: (type, normalized).
pub(super) type Allowed = &'static [(json::accessor::ComponentType, bool)];

pub(super) mod allowed {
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
pub(super) fn read_accessor(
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
