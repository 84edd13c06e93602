//! `opencv_cameras.json`, the camera file of the official tttLRM / LaCT release:
//! `{"frames": [{"file_path", "w", "h", "fx", "fy", "cx", "cy", "w2c": 4x4}]}`.

use std::path::{Path, PathBuf};

use glam::Mat4;
use serde::Deserialize;

use ttt_scene::camera::{Camera, Intrinsics};

/// One frame of an `opencv_cameras.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFrame {
    /// Image path as written in the file (relative to the file's folder).
    pub file_path: Option<String>,
    pub camera: Camera,
}

/// A camera file could not be used: which file, which frame, what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum CamerasError {
    // Fields are not named `source`: the message already carries the cause, and a
    // `source` would make anyhow's `{:#}` print it twice.
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{}: not a valid opencv_cameras.json ({error})", path.display())]
    Json { path: PathBuf, error: serde_json::Error },
    #[error("{}: the file has no frames", path.display())]
    NoFrames { path: PathBuf },
    #[error("{}: frame {frame}: {message}", path.display())]
    Frame { path: PathBuf, frame: usize, message: String },
}

#[derive(Deserialize)]
struct RawFile {
    frames: Vec<RawFrame>,
}

#[derive(Deserialize)]
struct RawFrame {
    file_path: Option<String>,
    w: u32,
    h: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    w2c: [[f32; 4]; 4],
}

/// Reads the frames of an `opencv_cameras.json` file.
pub fn read_cameras_json(path: &Path) -> Result<Vec<CameraFrame>, CamerasError> {
    let text = std::fs::read_to_string(path).map_err(|error| CamerasError::Io { path: path.into(), error })?;
    parse_cameras_json(&text, path)
}

/// Parses `opencv_cameras.json` text; `path` is used in error messages.
pub fn parse_cameras_json(text: &str, path: &Path) -> Result<Vec<CameraFrame>, CamerasError> {
    // Either `{"frames": [...]}` or the bare list of frames that LaCT's GSO renders ship.
    let frames = if text.trim_start().starts_with('[') {
        serde_json::from_str::<Vec<RawFrame>>(text)
    } else {
        serde_json::from_str::<RawFile>(text).map(|raw| raw.frames)
    }
    .map_err(|error| CamerasError::Json { path: path.into(), error })?;
    if frames.is_empty() {
        return Err(CamerasError::NoFrames { path: path.into() });
    }
    frames
        .into_iter()
        .enumerate()
        .map(|(i, f)| {
            let err = |message: String| CamerasError::Frame { path: path.into(), frame: i, message };
            if f.w == 0 || f.h == 0 {
                return Err(err(format!("image size {}x{} is empty", f.w, f.h)));
            }
            let k = [f.fx, f.fy, f.cx, f.cy];
            if k.iter().any(|v| !v.is_finite()) || f.fx <= 0.0 || f.fy <= 0.0 {
                return Err(err(format!("intrinsics fx={} fy={} cx={} cy={} are not usable", f.fx, f.fy, f.cx, f.cy)));
            }
            // The JSON holds rows; glam is column-major.
            let w2c = Mat4::from_cols_array_2d(&f.w2c).transpose();
            if w2c.to_cols_array().iter().any(|v| !v.is_finite()) {
                return Err(err("w2c has non-finite entries".into()));
            }
            let det = glam::Mat3::from_mat4(w2c).determinant();
            if (det - 1.0).abs() > 1e-2 {
                return Err(err(format!("w2c rotation is not a rotation (determinant {det:.4})")));
            }
            let intrinsics = Intrinsics { fx: f.fx, fy: f.fy, cx: f.cx, cy: f.cy };
            Ok(CameraFrame { file_path: f.file_path, camera: Camera::new(f.w, f.h, intrinsics, w2c) })
        })
        .collect()
}

/// Writes frames (image path as it should appear in the file, camera) as an
/// `opencv_cameras.json`, atomically.
pub fn write_cameras_json(path: &Path, frames: &[(String, Camera)]) -> std::io::Result<()> {
    let frames: Vec<serde_json::Value> = frames
        .iter()
        .map(|(file_path, cam)| {
            let k = cam.intrinsics;
            let rows = cam.w2c.transpose().to_cols_array_2d();
            serde_json::json!({
                "file_path": file_path, "w": cam.width, "h": cam.height,
                "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "w2c": rows,
            })
        })
        .collect();
    let text = serde_json::to_string_pretty(&serde_json::json!({ "frames": frames })).map_err(std::io::Error::other)?;
    ttt_scene::atomic_write::write_atomic(path, |w| std::io::Write::write_all(w, text.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const ONE: &str = r#"{"frames":[{"file_path":"images/a.png","w":64,"h":32,"fx":50,"fy":51,"cx":32,"cy":16,
        "w2c":[[1,0,0,0.5],[0,1,0,-1],[0,0,1,3],[0,0,0,1]]}]}"#;

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        /// Any rigid pose and intrinsics: write -> read gives every value back to 1e-6.
        #[test]
        fn any_cameras_round_trip(
            poses in proptest::collection::vec(
                ([-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0], [-50.0f32..50.0, -50.0f32..50.0, -50.0f32..50.0],
                 (1u32..8000, 1u32..8000), [1.0f32..5000.0, 1.0f32..5000.0, -100.0f32..5000.0, -100.0f32..5000.0]),
                1..6,
            )
        ) {
            let frames: Vec<(String, Camera)> = poses
                .iter()
                .filter(|(q, ..)| q.iter().map(|v| v * v).sum::<f32>() > 0.01)
                .enumerate()
                .map(|(i, (q, t, (w, h), k))| {
                    let rotation = glam::Quat::from_xyzw(q[0], q[1], q[2], q[3]).normalize();
                    let w2c = Mat4::from_rotation_translation(rotation, glam::Vec3::from(*t));
                    let intrinsics = Intrinsics { fx: k[0], fy: k[1], cx: k[2], cy: k[3] };
                    (format!("images/{i:03}.png"), Camera::new(*w, *h, intrinsics, w2c))
                })
                .collect();
            proptest::prop_assume!(!frames.is_empty());
            let dir = std::env::temp_dir().join(format!("ttt-cams-prop-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let path = dir.join("opencv_cameras.json");
            write_cameras_json(&path, &frames).unwrap();
            let back = read_cameras_json(&path).unwrap();
            proptest::prop_assert_eq!(back.len(), frames.len());
            for ((name, cam), got) in frames.iter().zip(&back) {
                proptest::prop_assert_eq!(got.file_path.as_deref(), Some(name.as_str()));
                proptest::prop_assert_eq!((got.camera.width, got.camera.height), (cam.width, cam.height));
                let (a, b) = (cam.w2c.to_cols_array(), got.camera.w2c.to_cols_array());
                proptest::prop_assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= 1e-6 * (1.0 + x.abs())));
                let (k, g) = (cam.intrinsics, got.camera.intrinsics);
                proptest::prop_assert_eq!([k.fx, k.fy, k.cx, k.cy], [g.fx, g.fy, g.cx, g.cy]);
            }
        }
    }

    #[test]
    fn reads_rows_as_rows() {
        let f = parse_cameras_json(ONE, Path::new("c.json")).unwrap();
        let cam = f[0].camera;
        assert_eq!((cam.width, cam.height), (64, 32));
        assert_eq!(cam.intrinsics.fy, 51.0);
        assert!((cam.center() - glam::Vec3::new(-0.5, 1.0, -3.0)).length() < 1e-6);
        assert_eq!(f[0].file_path.as_deref(), Some("images/a.png"));
    }

    #[test]
    fn bad_files_name_file_and_frame() {
        let p = Path::new("cams.json");
        let e = parse_cameras_json("{", p).unwrap_err().to_string();
        assert!(e.starts_with("cams.json: not a valid"), "{e}");
        let e = parse_cameras_json(r#"{"frames":[]}"#, p).unwrap_err().to_string();
        assert!(e.contains("no frames"), "{e}");
        let singular = ONE.replace("[0,0,1,3]", "[0,0,0,3]");
        let e = parse_cameras_json(&singular, p).unwrap_err().to_string();
        assert!(e.contains("frame 0") && e.contains("determinant"), "{e}");
        let zero_f = ONE.replace("\"fx\":50", "\"fx\":0");
        assert!(parse_cameras_json(&zero_f, p).unwrap_err().to_string().contains("intrinsics"));
    }

    #[test]
    fn a_bare_list_of_frames_reads_like_the_frames_object() {
        let p = Path::new("c.json");
        let list = ONE.trim_start_matches(r#"{"frames":"#).trim_end_matches('}');
        assert!(list.starts_with('[') && list.ends_with(']'), "{list}");
        assert_eq!(parse_cameras_json(list, p).unwrap(), parse_cameras_json(ONE, p).unwrap());
        let e = parse_cameras_json("[]", p).unwrap_err().to_string();
        assert!(e.contains("no frames"), "{e}");
        let e = parse_cameras_json("[{\"w\": 3}]", p).unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
    }

    #[test]
    fn written_file_reads_back() {
        let frames = parse_cameras_json(ONE, Path::new("c.json")).unwrap();
        let p = std::env::temp_dir().join(format!("ttt-camjson-{}.json", std::process::id()));
        write_cameras_json(&p, &[("images/a.png".into(), frames[0].camera)]).unwrap();
        let back = read_cameras_json(&p).unwrap();
        assert_eq!(back, frames);
        std::fs::remove_file(&p).unwrap();
    }
}
