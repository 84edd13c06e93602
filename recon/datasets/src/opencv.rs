//! `opencv_cameras.json` folders (the official tttLRM / LaCT layout): image
//! paths are relative to the file's folder.

use std::path::Path;

use super::{Dataset, DatasetError, DatasetFormat, DatasetFrame};
use crate::cameras_json::{read_cameras_json, CamerasError};

/// Reads an `opencv_cameras.json` and resolves its images.
pub fn read(path: &Path) -> Result<Dataset, DatasetError> {
    let frames = read_cameras_json(path).map_err(|e| match e {
        CamerasError::Io { path, error } => DatasetError::Io { path, error },
        other => DatasetError::malformed(path, strip_path(&other.to_string(), path)),
    })?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let frames = frames
        .into_iter()
        .enumerate()
        .map(|(i, f)| {
            let rel = f.file_path.ok_or_else(|| DatasetError::malformed(path, format!("frame {i}: no file_path")))?;
            Ok(DatasetFrame { image_path: dir.join(rel), camera: f.camera, distortion: None, split: None })
        })
        .collect::<Result<Vec<_>, DatasetError>>()?;
    Ok(Dataset {
        format: DatasetFormat::OpencvCameras,
        source: path.into(),
        frames,
        points: Vec::new(),
        notes: Vec::new(),
    })
}

/// `CamerasError` messages start with the path; `DatasetError` adds it again.
fn strip_path(message: &str, path: &Path) -> String {
    let prefix = format!("{}: ", path.display());
    message.strip_prefix(&prefix).unwrap_or(message).to_string()
}
