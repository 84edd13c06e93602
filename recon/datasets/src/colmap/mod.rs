//! COLMAP sparse models (`cameras`, `images`, `points3D`), binary or text.
//! `images` holds world-to-camera as a quaternion (qw, qx, qy, qz) and a
//! translation: x_cam = R x_world + t; the camera frame is OpenCV's.

pub mod binary;
pub mod text;

use std::path::{Path, PathBuf};

use glam::{DMat3, DMat4, DQuat, DVec3};

use super::{camera_from_c2w, Dataset, DatasetError, DatasetFormat, DatasetFrame, Distortion, LensModel, ScenePoint};

/// A camera of `cameras.bin` / `cameras.txt`.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCamera {
    pub id: u32,
    pub model: CameraModel,
    pub width: u64,
    pub height: u64,
    pub params: Vec<f64>,
}

/// A registered image of `images.bin` / `images.txt` (2D points are skipped).
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapImage {
    pub id: u32,
    /// World-to-camera rotation (qw, qx, qy, qz).
    pub qvec: [f64; 4],
    pub tvec: [f64; 3],
    pub camera_id: u32,
    pub name: String,
}

/// COLMAP's camera models: id, name and parameter count are COLMAP's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraModel {
    SimplePinhole,
    Pinhole,
    SimpleRadial,
    Radial,
    Opencv,
    OpencvFisheye,
    FullOpencv,
    Fov,
    SimpleRadialFisheye,
    RadialFisheye,
    ThinPrismFisheye,
}

const MODELS: [(CameraModel, i32, &str, usize); 11] = [
    (CameraModel::SimplePinhole, 0, "SIMPLE_PINHOLE", 3),
    (CameraModel::Pinhole, 1, "PINHOLE", 4),
    (CameraModel::SimpleRadial, 2, "SIMPLE_RADIAL", 4),
    (CameraModel::Radial, 3, "RADIAL", 5),
    (CameraModel::Opencv, 4, "OPENCV", 8),
    (CameraModel::OpencvFisheye, 5, "OPENCV_FISHEYE", 8),
    (CameraModel::FullOpencv, 6, "FULL_OPENCV", 12),
    (CameraModel::Fov, 7, "FOV", 5),
    (CameraModel::SimpleRadialFisheye, 8, "SIMPLE_RADIAL_FISHEYE", 4),
    (CameraModel::RadialFisheye, 9, "RADIAL_FISHEYE", 5),
    (CameraModel::ThinPrismFisheye, 10, "THIN_PRISM_FISHEYE", 12),
];

impl CameraModel {
    pub fn from_id(id: i32) -> Option<Self> {
        MODELS.iter().find(|m| m.1 == id).map(|m| m.0)
    }

    pub fn from_name(name: &str) -> Option<Self> {
        MODELS.iter().find(|m| m.2 == name).map(|m| m.0)
    }

    pub fn name(self) -> &'static str {
        MODELS.iter().find(|m| m.0 == self).map_or("?", |m| m.2)
    }

    /// Number of parameters COLMAP stores for this model.
    pub fn param_count(self) -> usize {
        MODELS.iter().find(|m| m.0 == self).map_or(0, |m| m.3)
    }

    /// Models whose parameters start `f, cx, cy` (one focal) rather than `fx, fy, cx, cy`.
    fn single_focal(self) -> bool {
        matches!(
            self,
            Self::SimplePinhole | Self::SimpleRadial | Self::Radial | Self::SimpleRadialFisheye | Self::RadialFisheye
        )
    }

    /// The lens model of a model with distortion; `None` for the pinhole ones.
    pub fn lens(self) -> Option<LensModel> {
        Some(match self {
            Self::SimplePinhole | Self::Pinhole => return None,
            Self::SimpleRadial => LensModel::SimpleRadial,
            Self::Radial => LensModel::Radial,
            Self::Opencv => LensModel::Opencv,
            Self::OpencvFisheye => LensModel::OpencvFisheye,
            Self::FullOpencv => LensModel::FullOpencv,
            Self::Fov => LensModel::Fov,
            Self::SimpleRadialFisheye => LensModel::SimpleRadialFisheye,
            Self::RadialFisheye => LensModel::RadialFisheye,
            Self::ThinPrismFisheye => LensModel::ThinPrismFisheye,
        })
    }

    /// The COLMAP model of a lens model; `None` for nerfstudio's OPENCV variant.
    pub fn from_lens(lens: LensModel) -> Option<Self> {
        MODELS.iter().map(|m| m.0).find(|m| m.lens() == Some(lens))
    }

    /// How many of the parameters are focal lengths and principal point.
    pub fn intrinsic_count(self) -> usize {
        if self.single_focal() {
            3
        } else {
            4
        }
    }

    /// (fx, fy, cx, cy) and the remaining distortion parameters.
    pub fn split_params(self, p: &[f64]) -> ([f64; 4], &[f64]) {
        if self.single_focal() {
            ([p[0], p[0], p[1], p[2]], &p[3..])
        } else {
            ([p[0], p[1], p[2], p[3]], &p[4..])
        }
    }
}

/// `<root>` of a `<root>/sparse/0` or `<root>/sparse` model; the folder the user named otherwise.
pub fn dataset_root(model: &Path, given: &Path) -> PathBuf {
    let mut root = model.to_path_buf();
    if root.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.chars().all(|c| c.is_ascii_digit())) {
        root.pop();
    }
    if root.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("sparse")) {
        root.pop();
        return root;
    }
    given.to_path_buf()
}

/// The three files of a model, binary or text (whichever `cameras.*` is present, binary first).
fn model_files(model: &Path) -> Result<(bool, [PathBuf; 3]), DatasetError> {
    let binary = model.join("cameras.bin").is_file();
    let ext = if binary { "bin" } else { "txt" };
    let files = ["cameras", "images", "points3D"].map(|n| model.join(format!("{n}.{ext}")));
    for f in &files[..2] {
        if !f.is_file() {
            return Err(DatasetError::Io {
                path: f.clone(),
                error: std::io::Error::new(std::io::ErrorKind::NotFound, "missing from the COLMAP model"),
            });
        }
    }
    Ok((binary, files))
}

/// Reads the model in `model` (binary or text) with images in `images_dir`;
/// frames sorted by image name.
pub fn read(model: &Path, images_dir: &Path) -> Result<Dataset, DatasetError> {
    let (binary, [cam_path, img_path, pts_path]) = model_files(model)?;
    let read = |p: &Path| std::fs::read(p).map_err(|error| DatasetError::Io { path: p.into(), error });
    let (cameras, images) = if binary {
        (binary::parse_cameras(&read(&cam_path)?, &cam_path)?, binary::parse_images(&read(&img_path)?, &img_path)?)
    } else {
        (text::parse_cameras(&read(&cam_path)?, &cam_path)?, text::parse_images(&read(&img_path)?, &img_path)?)
    };
    let points = if !pts_path.is_file() {
        Vec::new()
    } else if binary {
        binary::parse_points(&read(&pts_path)?, &pts_path)?
    } else {
        text::parse_points(&read(&pts_path)?, &pts_path)?
    };
    if images.is_empty() {
        return Err(DatasetError::malformed(&img_path, "the model has no registered images"));
    }
    let mut frames = images
        .iter()
        .map(|im| {
            frame(im, &cameras, images_dir)
                .map_err(|m| DatasetError::malformed(&img_path, format!("image {} ({}): {m}", im.id, im.name)))
        })
        .collect::<Result<Vec<_>, _>>()?;
    frames.sort_by(|a, b| a.image_path.cmp(&b.image_path));
    let format = if binary { DatasetFormat::ColmapBinary } else { DatasetFormat::ColmapText };
    Ok(Dataset { format, source: model.into(), frames, points, notes: Vec::new() })
}

fn frame(im: &ColmapImage, cameras: &[ColmapCamera], images_dir: &Path) -> Result<DatasetFrame, String> {
    let cam = cameras
        .iter()
        .find(|c| c.id == im.camera_id)
        .ok_or_else(|| format!("camera {} is not in the cameras file", im.camera_id))?;
    let [qw, qx, qy, qz] = im.qvec;
    let qn = (qw * qw + qx * qx + qy * qy + qz * qz).sqrt();
    if !(qn.is_finite() && qn > 1e-6) {
        return Err(format!("rotation quaternion ({qw}, {qx}, {qy}, {qz}) is singular or non-finite"));
    }
    if im.tvec.iter().any(|v| !v.is_finite()) {
        return Err("translation has non-finite entries".into());
    }
    let r = DMat3::from_quat(DQuat::from_xyzw(qx / qn, qy / qn, qz / qn, qw / qn));
    let w2c = DMat4::from_cols(
        r.x_axis.extend(0.0),
        r.y_axis.extend(0.0),
        r.z_axis.extend(0.0),
        DVec3::from(im.tvec).extend(1.0),
    );
    let (k, rest) = cam.model.split_params(&cam.params);
    let width = u32::try_from(cam.width).map_err(|_| format!("camera width {} is too large", cam.width))?;
    let height = u32::try_from(cam.height).map_err(|_| format!("camera height {} is too large", cam.height))?;
    let camera = camera_from_c2w(width, height, k, w2c.inverse())?;
    let distortion = cam.model.lens().map(|model| Distortion { model, params: rest.to_vec() });
    Ok(DatasetFrame { image_path: images_dir.join(&im.name), camera, distortion, split: None })
}

/// Checks a camera's parameter count against its model.
pub(crate) fn check_params(model: CameraModel, params: &[f64]) -> Result<(), String> {
    if params.len() != model.param_count() {
        return Err(format!("model {} needs {} parameters, found {}", model.name(), model.param_count(), params.len()));
    }
    Ok(())
}

/// Points to `ScenePoint`s.
pub(crate) fn point(xyz: [f64; 3], rgb: [u8; 3]) -> ScenePoint {
    ScenePoint { xyz, rgb }
}
