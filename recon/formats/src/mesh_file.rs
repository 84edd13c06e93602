//! Triangle meshes (a triplane field's iso-surface) as `.glb` and `.ply`.
//!
//! glTF: one TRIANGLES primitive with POSITION, NORMAL, COLOR_0 (linear RGB,
//! float) and u32 indices; the same half turn about Z as the Gaussian export
//! (our +Y-down frame to glTF's +Y up), so a mesh and its Gaussians line up
//! and open upright. PLY: binary little endian, vertices `x y z nx ny nz red
//! green blue` (colours as sRGB bytes, as mesh viewers read them) and faces
//! `list uchar int vertex_indices`, in our own frame like the Gaussian PLYs.

use std::io::{BufRead, Read, Write};
use std::path::Path;

use gltf_json as json;
use json::validation::Checked::Valid;
use serde_json::Value;
use ttt_scene::mesh::TriangleMesh;

use crate::glb::{linear_to_srgb, srgb_to_linear};
use crate::scene_file::SceneFileError;

/// Half a turn about Z: (x, y, z) -> (-x, -y, z), its own inverse.
fn turn(p: [f32; 3]) -> [f32; 3] {
    [-p[0], -p[1], p[2]]
}

/// The mesh as a `.glb` file's bytes.
pub fn encode_mesh_glb(mesh: &TriangleMesh) -> Result<Vec<u8>, String> {
    let n = mesh.positions.len();
    if mesh.normals.len() != n || mesh.colors.len() != n || mesh.indices.iter().any(|&i| i as usize >= n) {
        return Err("the mesh's normals, colours and indices do not match its vertices".into());
    }
    let attrs: [(&str, Vec<f32>); 3] = [
        ("POSITION", mesh.positions.iter().flat_map(|&p| turn(p)).collect()),
        ("NORMAL", mesh.normals.iter().flat_map(|&p| turn(p)).collect()),
        ("COLOR_0", mesh.colors.iter().flatten().map(|c| c.clamp(0.0, 1.0)).collect()),
    ];
    let mut root = json::Root::default();
    root.asset.generator = Some(format!("ttt-studio {}", env!("CARGO_PKG_VERSION")));
    let mut bin: Vec<u8> = Vec::new();
    let view = |root: &mut json::Root, bin: &mut Vec<u8>, bytes: Vec<u8>, target: json::buffer::Target| {
        let offset = bin.len();
        let len = bytes.len();
        bin.extend(bytes);
        root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: json::validation::USize64::from(len),
            byte_offset: Some(json::validation::USize64::from(offset)),
            byte_stride: None,
            extensions: None,
            extras: Default::default(),
            name: None,
            target: Some(Valid(target)),
        })
    };
    let accessor = |view, count: usize, component, type_, min: Option<Value>, max: Option<Value>| json::Accessor {
        buffer_view: Some(view),
        byte_offset: None,
        count: json::validation::USize64::from(count),
        component_type: Valid(json::accessor::GenericComponentType(component)),
        extensions: None,
        extras: Default::default(),
        type_: Valid(type_),
        min,
        max,
        name: None,
        normalized: false,
        sparse: None,
    };
    let mut ids = Vec::new();
    for (name, data) in &attrs {
        let v = view(
            &mut root,
            &mut bin,
            data.iter().flat_map(|f| f.to_le_bytes()).collect(),
            json::buffer::Target::ArrayBuffer,
        );
        let (min, max) = if *name == "POSITION" && n > 0 {
            let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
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
        ids.push(root.push(accessor(v, n, json::accessor::ComponentType::F32, json::accessor::Type::Vec3, min, max)));
    }
    let v = view(
        &mut root,
        &mut bin,
        mesh.indices.iter().flat_map(|i| i.to_le_bytes()).collect(),
        json::buffer::Target::ElementArrayBuffer,
    );
    let indices = root.push(accessor(
        v,
        mesh.indices.len(),
        json::accessor::ComponentType::U32,
        json::accessor::Type::Scalar,
        None,
        None,
    ));
    let primitive = json::mesh::Primitive {
        attributes: Default::default(),
        extensions: None,
        extras: Default::default(),
        indices: Some(indices),
        material: None,
        mode: Valid(json::mesh::Mode::Triangles),
        targets: None,
    };
    let names = attrs.iter().zip(&ids).map(|((name, _), id)| (name.to_string(), id.value() as u32)).collect();
    let doc =
        crate::glb::single_mesh_document(root, bin.len(), primitive, "triplane surface", names).map_err(|e| e.0)?;
    crate::glb::container(&doc, bin).map_err(|e| e.0)
}

/// A mesh `.glb` back (the first triangle primitive of the file), in our frame.
pub fn parse_mesh_glb(bytes: &[u8]) -> Result<TriangleMesh, String> {
    let gltf = gltf::Gltf::from_slice(bytes).map_err(|e| e.to_string())?;
    let blob = gltf.blob.as_deref().ok_or("the .glb has no binary chunk")?;
    let primitive = gltf
        .document
        .meshes()
        .flat_map(|m| m.primitives().collect::<Vec<_>>())
        .find(|p| p.mode() == gltf::mesh::Mode::Triangles)
        .ok_or("no triangle primitive in the file")?;
    let reader = primitive.reader(|b| (b.index() == 0).then_some(blob));
    let positions: Vec<[f32; 3]> = reader.read_positions().ok_or("no POSITION")?.map(turn).collect();
    let normals: Vec<[f32; 3]> =
        reader.read_normals().map(|n| n.map(turn).collect()).unwrap_or_else(|| vec![[0.0; 3]; positions.len()]);
    let colors: Vec<[f32; 3]> =
        reader.read_colors(0).map(|c| c.into_rgb_f32().collect()).unwrap_or_else(|| vec![[1.0; 3]; positions.len()]);
    let indices: Vec<u32> = match reader.read_indices() {
        Some(i) => i.into_u32().collect(),
        None => (0..positions.len() as u32).collect(),
    };
    Ok(TriangleMesh { positions, normals, colors, indices })
}

/// Writes the mesh as `.glb` or `.ply` (by extension), atomically.
pub fn write_mesh(path: &Path, mesh: &TriangleMesh) -> Result<(), SceneFileError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let bytes = match ext.as_deref() {
        Some("glb") => encode_mesh_glb(mesh).map_err(|m| SceneFileError::format(path, m))?,
        Some("ply") => encode_mesh_ply(mesh),
        _ => return Err(SceneFileError::format(path, "a mesh is written as .glb or .ply")),
    };
    ttt_scene::atomic_write::write_atomic(path, |w| w.write_all(&bytes))
        .map_err(|error| SceneFileError::Io { path: path.into(), error })
}

/// Reads a mesh written by [`write_mesh`] (`.glb` with a triangle primitive, or this binary PLY layout).
pub fn read_mesh(path: &Path) -> Result<TriangleMesh, SceneFileError> {
    let bytes = std::fs::read(path).map_err(|error| SceneFileError::Io { path: path.into(), error })?;
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("glb") => parse_mesh_glb(&bytes).map_err(|m| SceneFileError::format(path, m)),
        Some("ply") => parse_mesh_ply(&bytes).map_err(|m| SceneFileError::format(path, m)),
        _ => Err(SceneFileError::format(path, "a mesh is read from .glb or .ply")),
    }
}

/// The binary PLY of a mesh.
pub fn encode_mesh_ply(mesh: &TriangleMesh) -> Vec<u8> {
    let mut out = format!(
        "ply\nformat binary_little_endian 1.0\ncomment ttt-studio triplane surface\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nelement face {}\n\
         property list uchar int vertex_indices\nend_header\n",
        mesh.positions.len(),
        mesh.triangle_count()
    )
    .into_bytes();
    for i in 0..mesh.positions.len() {
        for v in mesh.positions[i].iter().chain(&mesh.normals[i]) {
            out.extend(v.to_le_bytes());
        }
        out.extend(mesh.colors[i].map(|c| (linear_to_srgb(c.clamp(0.0, 1.0)) * 255.0).round() as u8));
    }
    for t in mesh.indices.chunks_exact(3) {
        out.push(3);
        for &i in t {
            out.extend((i as i32).to_le_bytes());
        }
    }
    out
}

/// A PLY in [`encode_mesh_ply`]'s layout back.
pub fn parse_mesh_ply(bytes: &[u8]) -> Result<TriangleMesh, String> {
    let mut cursor = std::io::Cursor::new(bytes);
    let mut header = Vec::new();
    loop {
        let mut line = String::new();
        if cursor.read_line(&mut line).map_err(|e| e.to_string())? == 0 {
            return Err("the header has no end_header".into());
        }
        let line = line.trim_end().to_string();
        if line == "end_header" {
            break;
        }
        header.push(line);
    }
    let count = |what: &str| -> Result<usize, String> {
        header
            .iter()
            .find_map(|l| l.strip_prefix(&format!("element {what} ")))
            .and_then(|n| n.trim().parse().ok())
            .ok_or(format!("no element {what}"))
    };
    let (nv, nf) = (count("vertex")?, count("face")?);
    let props: Vec<&str> = header.iter().filter_map(|l| l.strip_prefix("property ")).collect();
    let expected =
        ["float x", "float y", "float z", "float nx", "float ny", "float nz", "uchar red", "uchar green", "uchar blue"];
    if props.len() < 10 || props[..9] != expected || !header.iter().any(|l| l == "format binary_little_endian 1.0") {
        return Err("not a ttt-studio mesh PLY (binary little endian, x y z nx ny nz red green blue)".into());
    }
    let mut mesh = TriangleMesh::default();
    let mut f = [0u8; 4];
    let mut float = |c: &mut std::io::Cursor<&[u8]>| -> Result<f32, String> {
        c.read_exact(&mut f).map_err(|_| "the file ends inside the vertices".to_string())?;
        Ok(f32::from_le_bytes(f))
    };
    for _ in 0..nv {
        let v: Vec<f32> = (0..6).map(|_| float(&mut cursor)).collect::<Result<_, _>>()?;
        let mut rgb = [0u8; 3];
        cursor.read_exact(&mut rgb).map_err(|_| "the file ends inside the vertices")?;
        mesh.positions.push([v[0], v[1], v[2]]);
        mesh.normals.push([v[3], v[4], v[5]]);
        mesh.colors.push(rgb.map(|c| srgb_to_linear(c as f32 / 255.0)));
    }
    for _ in 0..nf {
        let mut k = [0u8; 1];
        cursor.read_exact(&mut k).map_err(|_| "the file ends inside the faces")?;
        if k[0] != 3 {
            return Err(format!("a face with {} vertices (only triangles are written)", k[0]));
        }
        for _ in 0..3 {
            let mut b = [0u8; 4];
            cursor.read_exact(&mut b).map_err(|_| "the file ends inside the faces")?;
            let i = i32::from_le_bytes(b);
            if i < 0 || i as usize >= nv {
                return Err(format!("face index {i} outside the {nv} vertices"));
            }
            mesh.indices.push(i as u32);
        }
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mesh() -> TriangleMesh {
        TriangleMesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            normals: vec![[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            colors: vec![[0.2, 0.4, 0.6], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 0.5]],
            indices: vec![0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3],
        }
    }

    #[test]
    fn glb_and_ply_round_trip() {
        let m = mesh();
        let back = parse_mesh_glb(&encode_mesh_glb(&m).unwrap()).unwrap();
        assert_eq!(back, m);
        let back = parse_mesh_ply(&encode_mesh_ply(&m)).unwrap();
        assert_eq!(
            (back.positions.clone(), back.normals.clone(), back.indices.clone()),
            (m.positions.clone(), m.normals.clone(), m.indices.clone())
        );
        for (a, b) in back.colors.iter().flatten().zip(m.colors.iter().flatten()) {
            assert!((a - b).abs() < 0.01, "{a} vs {b}");
        }
    }

    #[test]
    fn the_glb_is_y_up_and_valid_gltf() {
        let bytes = encode_mesh_glb(&mesh()).unwrap();
        let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
        let blob = gltf.blob.clone().unwrap();
        let p = gltf.document.meshes().next().unwrap().primitives().next().unwrap();
        let r = p.reader(|_| Some(&blob[..]));
        // Our +Y down: the vertex at y = 1 is at glTF y = -1.
        assert_eq!(r.read_positions().unwrap().nth(2).unwrap(), [0.0, -1.0, 0.0]);
        assert!(parse_mesh_ply(b"ply\nformat ascii 1.0\nend_header\n").is_err());
    }
}
