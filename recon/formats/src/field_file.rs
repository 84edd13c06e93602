//! A placed triplane field (`ttt_scene::triplane::PlacedField`) as a file:
//! `.triplane`, safetensors inside (readable by any safetensors tool), with
//! `planes` `[3, R, R, C]`, `mlp.w1` `[H, C]`, `mlp.b1` `[H]`, `mlp.w2`
//! `[4, H]`, `mlp.b2` `[4]` (float32), `extent` `[1]`, `shell` `[1]` (the
//! contracted band beyond the box; absent in older files: none), and where the field sits
//! in the dataset's world: `frame` `[4, 4]` (column-major, float64) and
//! `scale` `[1]` (float64); metadata `format: ttt-studio triplane 1`.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use ttt_scene::triplane::{FieldMlp, PlacedField, TriplaneField};

use crate::scene_file::SceneFileError;

const FORMAT: &str = "ttt-studio triplane 1";

fn bytes_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn bytes_f64(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// The file's bytes.
pub fn encode_field(placed: &PlacedField) -> Result<Vec<u8>, String> {
    let f = &placed.field;
    let (r, c, h) = (f.resolution, f.channels, f.mlp.hidden);
    let tensors: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        ("planes", Dtype::F32, vec![3, r, r, c], bytes_f32(&f.planes)),
        ("mlp.w1", Dtype::F32, vec![h, c], bytes_f32(&f.mlp.w1)),
        ("mlp.b1", Dtype::F32, vec![h], bytes_f32(&f.mlp.b1)),
        ("mlp.w2", Dtype::F32, vec![4, h], bytes_f32(&f.mlp.w2)),
        ("mlp.b2", Dtype::F32, vec![4], bytes_f32(&f.mlp.b2)),
        ("extent", Dtype::F32, vec![1], bytes_f32(&[f.extent])),
        ("shell", Dtype::F32, vec![1], bytes_f32(&[f.shell])),
        ("frame", Dtype::F64, vec![4, 4], bytes_f64(&placed.frame.to_cols_array())),
        ("scale", Dtype::F64, vec![1], bytes_f64(&[placed.scale])),
    ];
    let views: Vec<(&str, TensorView<'_>)> = tensors
        .iter()
        .map(|(name, dtype, shape, data)| {
            TensorView::new(*dtype, shape.clone(), data).map(|v| (*name, v)).map_err(|e| e.to_string())
        })
        .collect::<Result<_, _>>()?;
    let meta = HashMap::from([("format".to_string(), FORMAT.to_string())]);
    safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
}

/// A field file's contents back, with what is wrong named.
pub fn parse_field(bytes: &[u8]) -> Result<PlacedField, String> {
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| format!("not a safetensors file ({e})"))?;
    if meta.metadata().as_ref().and_then(|m| m.get("format")).map(String::as_str) != Some(FORMAT) {
        return Err(format!("not a triplane file (its metadata lacks format: {FORMAT})"));
    }
    let st = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    let get = |name: &str, dtype: Dtype| -> Result<(Vec<usize>, Vec<u8>), String> {
        let t = st.tensor(name).map_err(|_| format!("no tensor {name}"))?;
        if t.dtype() != dtype {
            return Err(format!("{name} is {:?}, expected {dtype:?}", t.dtype()));
        }
        Ok((t.shape().to_vec(), t.data().to_vec()))
    };
    let f32s = |b: &[u8]| b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect::<Vec<f32>>();
    let f64s =
        |b: &[u8]| b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8]))).collect::<Vec<f64>>();
    let (ps, planes) = get("planes", Dtype::F32)?;
    let [three, r, r2, c] = ps[..] else { return Err(format!("planes is {ps:?}, expected [3, R, R, C]")) };
    if three != 3 || r != r2 {
        return Err(format!("planes is {ps:?}, expected [3, R, R, C]"));
    }
    let (ws, w1) = get("mlp.w1", Dtype::F32)?;
    let [h, c1] = ws[..] else { return Err(format!("mlp.w1 is {ws:?}, expected [H, C]")) };
    if c1 != c {
        return Err(format!("mlp.w1 is {ws:?}, the planes have {c} channels"));
    }
    let want = |name: &str, shape: &[usize], dtype: Dtype| -> Result<Vec<u8>, String> {
        let (s, d) = get(name, dtype)?;
        if s != shape {
            return Err(format!("{name} is {s:?}, expected {shape:?}"));
        }
        Ok(d)
    };
    let mlp = FieldMlp {
        hidden: h,
        w1: f32s(&w1),
        b1: f32s(&want("mlp.b1", &[h], Dtype::F32)?),
        w2: f32s(&want("mlp.w2", &[4, h], Dtype::F32)?),
        b2: f32s(&want("mlp.b2", &[4], Dtype::F32)?),
    };
    let extent = f32s(&want("extent", &[1], Dtype::F32)?)[0];
    let shell = if st.names().contains(&"shell") { f32s(&want("shell", &[1], Dtype::F32)?)[0] } else { 0.0 };
    let frame = f64s(&want("frame", &[4, 4], Dtype::F64)?);
    let scale = f64s(&want("scale", &[1], Dtype::F64)?)[0];
    if !(extent > 0.0 && scale > 0.0) {
        return Err(format!("extent {extent} and scale {scale} must be positive"));
    }
    if !(0.0..=16.0).contains(&shell) {
        return Err(format!("shell {shell} is not in [0, 16]"));
    }
    let frame_array: [f64; 16] = frame.try_into().map_err(|_| "frame is not 16 values".to_string())?;
    Ok(PlacedField {
        field: TriplaneField { resolution: r, channels: c, extent, shell, planes: f32s(&planes), mlp },
        frame: glam::DMat4::from_cols_array(&frame_array),
        scale,
    })
}

/// Writes a field file atomically.
pub fn write_field(path: &Path, placed: &PlacedField) -> Result<(), SceneFileError> {
    let bytes = encode_field(placed).map_err(|m| SceneFileError::format(path, m))?;
    ttt_scene::atomic_write::write_atomic(path, |w| std::io::Write::write_all(w, &bytes))
        .map_err(|error| SceneFileError::Io { path: path.into(), error })
}

/// Reads a field file.
pub fn read_field(path: &Path) -> Result<PlacedField, SceneFileError> {
    let bytes = std::fs::read(path).map_err(|error| SceneFileError::Io { path: path.into(), error })?;
    parse_field(&bytes).map_err(|m| SceneFileError::format(path, m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_field_round_trips_and_a_wrong_file_says_why() {
        let (r, c, h) = (4, 3, 5);
        let packed: Vec<f32> = (0..TriplaneField::packed_len(r, c, h)).map(|i| i as f32 * 0.01).collect();
        let placed = PlacedField {
            field: TriplaneField::from_packed(&packed, r, c, h, 1.5).with_shell(0.5),
            frame: glam::DMat4::from_translation(glam::DVec3::new(1.0, 2.0, 3.0)),
            scale: 2.5,
        };
        assert_eq!(parse_field(&encode_field(&placed).unwrap()).unwrap(), placed);
        assert!(parse_field(b"nonsense").unwrap_err().contains("not a safetensors"));
        let other = safetensors::serialize(Vec::<(&str, TensorView<'_>)>::new(), None).unwrap();
        assert!(parse_field(&other).unwrap_err().contains("not a triplane file"));
    }
}
