//! `transforms.json` (instant-ngp, nerfstudio, Blender): camera-to-world in
//! OpenGL axes (x right, y up, z backward), converted here to OpenCV by flipping
//! the y and z camera axes. Focal from `fl_x`/`fl_y` or `camera_angle_x`/`_y`;
//! intrinsics global, per frame, or mixed (per-frame values win). A
//! `transforms_train.json` brings its `transforms_test.json` (and `_val`) along.

use std::path::{Path, PathBuf};

use glam::DMat4;
use serde_json::{Map, Value};

use super::{
    camera_from_c2w, image_file, Dataset, DatasetError, DatasetFormat, DatasetFrame, Distortion, LensModel, Split,
};

/// Reads a transforms file; for `transforms_train.json`, its test (and val) siblings too.
/// A `transforms.json` with a `transforms_train.json` beside it gives way to
/// the declared split. Frames whose image is absent are skipped with a note
/// (instant-ngp's own fox sample lists 67 frames and ships 50 images).
pub fn read(path: &Path) -> Result<Dataset, DatasetError> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    let mut notes = Vec::new();
    let train = path.with_file_name("transforms_train.json");
    let (path, name) = if name == "transforms.json" && train.is_file() {
        notes.push(format!(
            "{}: using the split declared by transforms_train.json and transforms_test.json beside it",
            path.display()
        ));
        (train.as_path(), "transforms_train.json")
    } else {
        (path, name)
    };
    let mut frames = Vec::new();
    let mut skipped = Vec::new();
    let mut listed = 0;
    let mut add = |p: &Path, split| -> Result<(), DatasetError> {
        let (f, s, n) = read_file(p, split)?;
        frames.extend(f);
        skipped.extend(s);
        listed += n;
        Ok(())
    };
    if name == "transforms_train.json" {
        add(path, Some(Split::Train))?;
        for (sibling, split) in [("transforms_val.json", Split::Train), ("transforms_test.json", Split::Test)] {
            let p = path.with_file_name(sibling);
            if p.is_file() {
                add(&p, Some(split))?;
            }
        }
    } else {
        add(path, None)?;
    }
    if let Some(first) = skipped.first() {
        if frames.is_empty() {
            return Err(DatasetError::MissingImage { image: first.clone(), listed_in: path.into() });
        }
        notes.push(format!(
            "{}: skipped {} of {listed} frames whose images are missing (the first: {})",
            path.display(),
            skipped.len(),
            first.display()
        ));
    }
    Ok(Dataset { format: DatasetFormat::Transforms, source: path.into(), frames, points: Vec::new(), notes })
}

/// Keys whose per-frame value overrides the file's global one.
fn lookup<'a>(frame: &'a Map<String, Value>, global: &'a Map<String, Value>, key: &str) -> Option<&'a Value> {
    frame.get(key).or_else(|| global.get(key))
}

fn number(frame: &Map<String, Value>, global: &Map<String, Value>, key: &str) -> Result<Option<f64>, String> {
    match lookup(frame, global, key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => v.as_f64().map(Some).ok_or_else(|| format!("\"{key}\" is {v}, expected a number")),
    }
}

/// The frames of one file whose images exist, the images that do not, and how many frames it lists.
fn read_file(path: &Path, split: Option<Split>) -> Result<(Vec<DatasetFrame>, Vec<PathBuf>, usize), DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|error| DatasetError::Io { path: path.into(), error })?;
    let root: Value =
        serde_json::from_str(&text).map_err(|e| DatasetError::malformed(path, format!("not valid JSON ({e})")))?;
    let global = root.as_object().ok_or_else(|| DatasetError::malformed(path, "expected a JSON object at the top"))?;
    let frames = global
        .get("frames")
        .and_then(Value::as_array)
        .ok_or_else(|| DatasetError::malformed(path, "no \"frames\" array"))?;
    if frames.is_empty() {
        return Err(DatasetError::malformed(path, "the file has no frames"));
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut present = Vec::with_capacity(frames.len());
    let mut missing = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        let f = f.as_object().ok_or_else(|| DatasetError::malformed(path, format!("frame {i}: expected an object")))?;
        let problem = |m| match m {
            FrameProblem::Message(m) => DatasetError::malformed(path, format!("frame {i}: {m}")),
            FrameProblem::Dataset(e) => e,
        };
        let rel = f
            .get("file_path")
            .and_then(Value::as_str)
            .ok_or_else(|| problem("no \"file_path\" string".to_string().into()))?;
        let image = resolve_image(dir, rel);
        if !image.is_file() {
            missing.push(image);
            continue;
        }
        let mut frame = read_frame(f, global, image).map_err(problem)?;
        frame.split = split;
        present.push(frame);
    }
    Ok((present, missing, frames.len()))
}

enum FrameProblem {
    Message(String),
    Dataset(DatasetError),
}

impl From<String> for FrameProblem {
    fn from(m: String) -> Self {
        Self::Message(m)
    }
}

/// `file_path` as written, with Blender's missing extension filled in when the file exists.
fn resolve_image(dir: &Path, rel: &str) -> PathBuf {
    let p = dir.join(rel);
    if p.extension().is_none() && !p.is_file() {
        for ext in ["png", "jpg", "jpeg", "PNG", "JPG"] {
            let candidate = p.with_extension(ext);
            if candidate.is_file() {
                return candidate;
            }
        }
    }
    p
}

fn read_frame(
    f: &Map<String, Value>,
    global: &Map<String, Value>,
    image_path: PathBuf,
) -> Result<DatasetFrame, FrameProblem> {
    let m = f
        .get("transform_matrix")
        .and_then(Value::as_array)
        .filter(|rows| rows.len() == 4 || rows.len() == 3)
        .ok_or_else(|| "no 4x4 \"transform_matrix\"".to_string())?;
    let mut rows = [[0.0f64; 4]; 4];
    rows[3] = [0.0, 0.0, 0.0, 1.0];
    for (r, row) in m.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|c| c.len() == 4)
            .ok_or_else(|| format!("transform_matrix row {r} does not have 4 numbers"))?;
        for (c, v) in row.iter().enumerate() {
            // Non-finite values arrive as null (JSON has no NaN); keep them so the pose check names them.
            rows[r][c] = v.as_f64().unwrap_or(f64::NAN);
        }
    }
    // OpenGL -> OpenCV: negate the camera's y and z axes (columns 1 and 2).
    let gl = DMat4::from_cols_array_2d(&rows).transpose();
    let c2w = DMat4::from_cols(gl.x_axis, -gl.y_axis, -gl.z_axis, gl.w_axis);

    let (w, h) = match (number(f, global, "w")?, number(f, global, "h")?) {
        (Some(w), Some(h)) => (w as u32, h as u32),
        // Blender files give no size: it is the image's (which exists: frames without one are skipped).
        _ => image_file::oriented_dimensions(&image_path).map_err(FrameProblem::Dataset)?,
    };
    let focal_from_angle = |angle: Option<f64>, size: u32| angle.map(|a| 0.5 * size as f64 / (0.5 * a).tan());
    let fx = number(f, global, "fl_x")?.or(focal_from_angle(number(f, global, "camera_angle_x")?, w));
    let fy = number(f, global, "fl_y")?.or(focal_from_angle(number(f, global, "camera_angle_y")?, h));
    let (fx, fy) = match (fx, fy) {
        (Some(x), Some(y)) => (x, y),
        (Some(x), None) => (x, x),
        (None, Some(y)) => (y, y),
        (None, None) => {
            return Err("no focal length (fl_x, fl_y, camera_angle_x or camera_angle_y)".to_string().into())
        }
    };
    let cx = number(f, global, "cx")?.unwrap_or(0.5 * w as f64);
    let cy = number(f, global, "cy")?.unwrap_or(0.5 * h as f64);
    let camera = camera_from_c2w(w, h, [fx, fy, cx, cy], c2w)?;
    Ok(DatasetFrame { image_path, camera, distortion: distortion(f, global)?, split: None })
}

/// nerfstudio / instant-ngp distortion keys; `None` when all are zero or absent.
fn distortion(f: &Map<String, Value>, global: &Map<String, Value>) -> Result<Option<Distortion>, String> {
    let keys = ["k1", "k2", "k3", "k4", "p1", "p2"];
    let mut params = Vec::with_capacity(keys.len());
    for k in keys {
        params.push(number(f, global, k)?.unwrap_or(0.0));
    }
    if params.iter().all(|v| *v == 0.0) {
        return Ok(None);
    }
    match lookup(f, global, "camera_model").and_then(Value::as_str).unwrap_or("OPENCV") {
        "OPENCV" | "PERSPECTIVE" => Ok(Some(Distortion { model: LensModel::NerfstudioOpencv, params })),
        // nerfstudio's fisheye keeps k1..k4 on the angle; p1, p2 are unused.
        "OPENCV_FISHEYE" | "FISHEYE" => {
            Ok(Some(Distortion { model: LensModel::OpencvFisheye, params: params[..4].to_vec() }))
        }
        other => {
            Err(format!("camera_model \"{other}\" with distortion keys is not supported (OPENCV or OPENCV_FISHEYE)"))
        }
    }
}
