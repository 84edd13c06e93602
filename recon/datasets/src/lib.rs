//! Posed image sets on disk: the formats users arrive with, read into one
//! `Dataset` of OpenCV-convention cameras (x right, y down, z forward).
//!
//! Readers: `opencv_cameras.json` (official tttLRM / LaCT), `transforms.json`
//! (instant-ngp, nerfstudio, Blender) and COLMAP sparse models (text or binary).
//! `open_dataset` detects which one a folder holds. `prepare` turns a dataset
//! into views at the model resolution with normalised poses.

pub mod cameras_json;
pub mod colmap;
pub mod distortion;
pub mod image_file;
pub mod opencv;
pub mod prepare;
pub mod transforms;

use std::path::{Path, PathBuf};

use ttt_scene::camera::Camera;

pub use distortion::{Distortion, LensModel};

/// Which split a dataset file put a frame in, when it says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    Train,
    Test,
}

/// One posed image.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetFrame {
    /// The image file (resolved against the dataset folder).
    pub image_path: PathBuf,
    /// Pinhole camera; `width` x `height` is the image size the camera was calibrated at.
    pub camera: Camera,
    /// Set when the source camera model has distortion: the image is undistorted to the pinhole `camera` on load.
    pub distortion: Option<Distortion>,
    /// Declared split (transforms_train/test.json), if any.
    pub split: Option<Split>,
}

/// A sparse 3D point with its colour (COLMAP `points3D`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScenePoint {
    pub xyz: [f64; 3],
    pub rgb: [u8; 3],
}

/// The formats a dataset folder can hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatasetFormat {
    OpencvCameras,
    Transforms,
    ColmapBinary,
    ColmapText,
}

impl std::fmt::Display for DatasetFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::OpencvCameras => "opencv_cameras.json",
            Self::Transforms => "transforms.json",
            Self::ColmapBinary => "COLMAP (binary)",
            Self::ColmapText => "COLMAP (text)",
        })
    }
}

/// A posed image set in its original world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub format: DatasetFormat,
    /// The file (or COLMAP model folder) the cameras came from.
    pub source: PathBuf,
    pub frames: Vec<DatasetFrame>,
    /// Sparse points, where the format has them (COLMAP).
    pub points: Vec<ScenePoint>,
    /// What the reader did that the user should know (frames skipped, a split chosen).
    pub notes: Vec<String>,
}

impl Dataset {
    /// The reader's notes, then one line per distorted camera model found, for the user.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = self.notes.clone();
        let distorted: Vec<&DatasetFrame> = self.frames.iter().filter(|f| f.distortion.is_some()).collect();
        if let Some(first) = distorted.first() {
            let d = first.distortion.as_ref().map(|d| d.model.name()).unwrap_or_default();
            out.push(format!(
                "{}: {} of {} cameras have lens distortion (model {d}); their images are undistorted to pinhole \
                 (same focal length and principal point) as they load",
                self.source.display(),
                distorted.len(),
                self.frames.len()
            ));
        }
        out
    }
}

/// Why a dataset could not be read: always names the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{}: no such file or folder", path.display())]
    NotFound { path: PathBuf },
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    /// The file exists but its content is not what the format says.
    #[error("{}: {message}", path.display())]
    Malformed { path: PathBuf, message: String },
    #[error("{}: no recognisable dataset here (looked for opencv_cameras.json, transforms.json, transforms_train.json, \
             a COLMAP model in sparse/0, sparse or the folder itself)", path.display())]
    Unrecognised { path: PathBuf },
    #[error("{}: the image is missing (listed in {})", image.display(), listed_in.display())]
    MissingImage { image: PathBuf, listed_in: PathBuf },
    #[error("{}: the image is {found_w}x{found_h} but its camera in {} says {cam_w}x{cam_h}", image.display(), listed_in.display())]
    SizeMismatch { image: PathBuf, listed_in: PathBuf, found_w: u32, found_h: u32, cam_w: u32, cam_h: u32 },
    #[error("{}: {message}", path.display())]
    Image { path: PathBuf, message: String },
}

impl DatasetError {
    pub(crate) fn malformed(path: &Path, message: impl Into<String>) -> Self {
        Self::Malformed { path: path.into(), message: message.into() }
    }
}

/// Detects the format of `dir` (or a camera file given directly).
pub fn detect_format(dir: &Path) -> Result<(DatasetFormat, PathBuf), DatasetError> {
    if !dir.exists() {
        return Err(DatasetError::NotFound { path: dir.into() });
    }
    if dir.is_file() {
        let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        return match name {
            _ if name.starts_with("transforms") && name.ends_with(".json") => {
                Ok((DatasetFormat::Transforms, dir.into()))
            }
            _ if name.ends_with(".json") => Ok((DatasetFormat::OpencvCameras, dir.into())),
            _ => Err(DatasetError::Unrecognised { path: dir.into() }),
        };
    }
    if !dir.is_dir() {
        return Err(DatasetError::Io {
            path: dir.into(),
            error: std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder"),
        });
    }
    let opencv = dir.join("opencv_cameras.json");
    if opencv.is_file() {
        return Ok((DatasetFormat::OpencvCameras, opencv));
    }
    for name in ["transforms.json", "transforms_train.json"] {
        if dir.join(name).is_file() {
            return Ok((DatasetFormat::Transforms, dir.join(name)));
        }
    }
    for model in [dir.join("sparse/0"), dir.join("sparse"), dir.to_path_buf()] {
        if model.join("cameras.bin").is_file() {
            return Ok((DatasetFormat::ColmapBinary, model));
        }
        if model.join("cameras.txt").is_file() {
            return Ok((DatasetFormat::ColmapText, model));
        }
    }
    Err(DatasetError::Unrecognised { path: dir.into() })
}

/// Reads the dataset in `dir` (format detected), checking that every image
/// exists and has its camera's size.
pub fn open_dataset(dir: &Path) -> Result<Dataset, DatasetError> {
    let (format, source) = detect_format(dir)?;
    let _span = tracing::info_span!("open_dataset", format = %format, source = %source.display()).entered();
    let dataset = match format {
        DatasetFormat::OpencvCameras => opencv::read(&source)?,
        DatasetFormat::Transforms => transforms::read(&source)?,
        DatasetFormat::ColmapBinary | DatasetFormat::ColmapText => {
            // COLMAP models live in <root>/sparse/0; images in <root>/images.
            let root = colmap::dataset_root(&source, dir);
            colmap::read(&source, &root.join("images"))?
        }
    };
    check_images(&dataset)?;
    tracing::info!(frames = dataset.frames.len(), points = dataset.points.len(), "dataset read");
    Ok(dataset)
}

/// Every image exists and its (orientation-corrected) size is its camera's.
pub fn check_images(dataset: &Dataset) -> Result<(), DatasetError> {
    for f in &dataset.frames {
        if !f.image_path.is_file() {
            return Err(DatasetError::MissingImage { image: f.image_path.clone(), listed_in: dataset.source.clone() });
        }
        let (w, h) = image_file::oriented_dimensions(&f.image_path)?;
        if (w, h) != (f.camera.width, f.camera.height) {
            return Err(DatasetError::SizeMismatch {
                image: f.image_path.clone(),
                listed_in: dataset.source.clone(),
                found_w: w,
                found_h: h,
                cam_w: f.camera.width,
                cam_h: f.camera.height,
            });
        }
    }
    Ok(())
}

/// Checks a camera-to-world pose: finite, rotation part orthonormal with det +1.
pub(crate) fn check_pose(c2w: &glam::DMat4) -> Result<(), String> {
    if c2w.to_cols_array().iter().any(|v| !v.is_finite()) {
        return Err("the pose has non-finite entries".into());
    }
    let r = glam::DMat3::from_mat4(*c2w);
    let det = r.determinant();
    if (det - 1.0).abs() > 1e-2 {
        return Err(format!("the pose's rotation is singular or not a rotation (determinant {det:.4})"));
    }
    let off = (r.transpose() * r - glam::DMat3::IDENTITY).to_cols_array().iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if off > 1e-2 {
        return Err(format!("the pose's rotation is not orthonormal (|R^T R - I| = {off:.4})"));
    }
    Ok(())
}

/// A `Camera` from double-precision camera-to-world and intrinsics, after checking both.
pub(crate) fn camera_from_c2w(width: u32, height: u32, k: [f64; 4], c2w: glam::DMat4) -> Result<Camera, String> {
    if width == 0 || height == 0 {
        return Err(format!("image size {width}x{height} is empty"));
    }
    if k.iter().any(|v| !v.is_finite()) || k[0] <= 0.0 || k[1] <= 0.0 {
        return Err(format!("intrinsics fx={} fy={} cx={} cy={} are not usable", k[0], k[1], k[2], k[3]));
    }
    check_pose(&c2w)?;
    let w2c = c2w.inverse().as_mat4();
    let intrinsics =
        ttt_scene::camera::Intrinsics { fx: k[0] as f32, fy: k[1] as f32, cx: k[2] as f32, cy: k[3] as f32 };
    Ok(Camera::new(width, height, intrinsics, w2c))
}

#[cfg(test)]
mod tests;
