//! COLMAP's text model files: `#` comments, whitespace-separated fields.

use std::path::Path;

use super::{check_params, point, CameraModel, ColmapCamera, ColmapImage};
use crate::{DatasetError, ScenePoint};

fn utf8<'a>(bytes: &'a [u8], path: &Path) -> Result<&'a str, DatasetError> {
    std::str::from_utf8(bytes).map_err(|e| DatasetError::malformed(path, format!("not UTF-8 text ({e})")))
}

/// Parses field `i` of a line; errors name the line (1-based) and the field.
fn field<T: std::str::FromStr>(
    fields: &[&str],
    i: usize,
    what: &str,
    line: usize,
    path: &Path,
) -> Result<T, DatasetError> {
    let s = fields.get(i).ok_or_else(|| DatasetError::malformed(path, format!("line {line}: missing {what}")))?;
    s.parse().map_err(|_| DatasetError::malformed(path, format!("line {line}: {what} \"{s}\" is not valid")))
}

/// Lines that are not comments, with their 1-based numbers (empty lines kept: images.txt uses them).
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.starts_with('#'))
}

/// `cameras.txt`: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`.
pub fn parse_cameras(bytes: &[u8], path: &Path) -> Result<Vec<ColmapCamera>, DatasetError> {
    let mut out = Vec::new();
    for (n, line) in data_lines(utf8(bytes, path)?).filter(|(_, l)| !l.is_empty()) {
        let f: Vec<&str> = line.split_whitespace().collect();
        let id = field(&f, 0, "camera id", n, path)?;
        let name: String = field(&f, 1, "camera model", n, path)?;
        let model = CameraModel::from_name(&name)
            .ok_or_else(|| DatasetError::malformed(path, format!("line {n}: unknown camera model \"{name}\"")))?;
        let width = field(&f, 2, "width", n, path)?;
        let height = field(&f, 3, "height", n, path)?;
        let params = (4..f.len()).map(|i| field(&f, i, "parameter", n, path)).collect::<Result<Vec<f64>, _>>()?;
        check_params(model, &params).map_err(|m| DatasetError::malformed(path, format!("line {n}: {m}")))?;
        out.push(ColmapCamera { id, model, width, height, params });
    }
    Ok(out)
}

/// `images.txt`: per image a line `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`
/// and a line of 2D points (possibly empty).
pub fn parse_images(bytes: &[u8], path: &Path) -> Result<Vec<ColmapImage>, DatasetError> {
    let lines: Vec<(usize, &str)> = data_lines(utf8(bytes, path)?).collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let (n, line) = lines[i];
        if line.is_empty() {
            // A blank line where an image line belongs (e.g. trailing newlines).
            i += 1;
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 10 {
            return Err(DatasetError::malformed(
                path,
                format!("line {n}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"),
            ));
        }
        let num = |k: usize, what: &str| field::<f64>(&f, k, what, n, path);
        out.push(ColmapImage {
            id: field(&f, 0, "image id", n, path)?,
            qvec: [num(1, "QW")?, num(2, "QX")?, num(3, "QY")?, num(4, "QZ")?],
            tvec: [num(5, "TX")?, num(6, "TY")?, num(7, "TZ")?],
            camera_id: field(&f, 8, "camera id", n, path)?,
            // Names may contain spaces: everything after the camera id.
            name: f[9..].join(" "),
        });
        i += 2; // skip the points line
    }
    Ok(out)
}

/// `points3D.txt`: `POINT3D_ID X Y Z R G B ERROR TRACK[]`.
pub fn parse_points(bytes: &[u8], path: &Path) -> Result<Vec<ScenePoint>, DatasetError> {
    let mut out = Vec::new();
    for (n, line) in data_lines(utf8(bytes, path)?).filter(|(_, l)| !l.is_empty()) {
        let f: Vec<&str> = line.split_whitespace().collect();
        let xyz = [field(&f, 1, "X", n, path)?, field(&f, 2, "Y", n, path)?, field(&f, 3, "Z", n, path)?];
        let rgb = [field(&f, 4, "R", n, path)?, field(&f, 5, "G", n, path)?, field(&f, 6, "B", n, path)?];
        out.push(point(xyz, rgb));
    }
    Ok(out)
}
