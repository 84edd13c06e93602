//! Poses for an unposed image folder with StreamVGGT: the frames in name
//! order, prepared as the official loader does ("crop" mode: width
//! `img_size`, height scaled and rounded to the patch size, centre-cropped
//! above `img_size`; resampled with Catmull-Rom where the official code uses
//! PIL's bicubic, so inputs differ slightly), streamed (or all at once), and
//! written as a dataset tttLRM reads: `opencv_cameras.json` (intrinsics
//! mapped back to each image's own pixels), per-frame depth and confidence as
//! `.npy`, and the confident points as a coloured point-cloud PLY. VGGT's
//! world frame is the first camera's.

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use glam::Mat4;
use ttt_geometry::pose::pose_to_camera;
use ttt_geometry::{CacheBudget, StreamVggt, VggtOutput};
use ttt_scene::atomic_write::write_atomic;
use ttt_scene::camera::{Camera, Intrinsics};

/// Why poses could not be estimated.
#[derive(Debug, thiserror::Error)]
pub enum PosesError {
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{}: no .png or .jpg images", dir.display())]
    NoImages { dir: PathBuf },
    #[error(transparent)]
    Image(#[from] ttt_datasets::DatasetError),
    #[error(transparent)]
    Model(#[from] ttt_geometry::GeometryError),
    #[error(transparent)]
    Tensor(#[from] candle_core::Error),
    #[error("{}: the model gives no usable camera (pose encoding {pose:?})", path.display())]
    Camera { path: PathBuf, pose: Vec<f32> },
}

/// One frame as the network saw it.
pub struct PreparedFrame {
    pub path: PathBuf,
    /// The file's own size.
    pub original: (u32, u32),
    /// `[3, H, W]` in [0, 1].
    pub image: Tensor,
    /// Network pixels per original pixel, across and down (the height is
    /// rounded to the patch size, so the two differ slightly), and the crop's
    /// top offset (network pixels).
    pub scale: (f32, f32),
    pub crop_top: u32,
}

/// What `estimate_poses` wrote.
#[derive(Debug)]
pub struct PosesSummary {
    pub frames: usize,
    pub network_size: (usize, usize),
    pub points: usize,
    pub cameras_file: PathBuf,
    pub seconds: f64,
    /// Streaming only: each frame's seconds and the cache's bytes after it.
    pub frame_seconds: Vec<f64>,
    pub cache_bytes: Vec<usize>,
    /// Per frame, at the network's size: the depth map coloured (near warm, far cool) and the
    /// point map with x, y, z as red, green, blue over the whole set's extent.
    pub depth_previews: Vec<image::Rgb32FImage>,
    pub point_previews: Vec<image::Rgb32FImage>,
}

/// A depth map `[H, W]` as colours: near red through yellow and green to far blue, over the
/// 2nd to 98th percentile of its finite values.
fn depth_preview(depth: &[f32], w: usize, h: usize) -> image::Rgb32FImage {
    let mut sorted: Vec<f32> = depth.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f32::total_cmp);
    let at = |q: f64| sorted.get(((sorted.len().max(1) - 1) as f64 * q) as usize).copied().unwrap_or(0.0);
    let (lo, hi) = (at(0.02), at(0.98));
    image::Rgb32FImage::from_fn(w as u32, h as u32, |x, y| {
        let v = depth[y as usize * w + x as usize];
        let t = if hi > lo { ((v - lo) / (hi - lo)).clamp(0.0, 1.0) } else { 0.5 };
        // A four-stop ramp: red, yellow, green, blue.
        let stops = [[0.85, 0.2, 0.15], [0.95, 0.85, 0.2], [0.3, 0.75, 0.35], [0.15, 0.35, 0.85]];
        let f = t * 3.0;
        let i = (f.floor() as usize).min(2);
        let u = f - i as f32;
        image::Rgb(std::array::from_fn(|k| stops[i][k] + (stops[i + 1][k] - stops[i][k]) * u))
    })
}

/// The images of `dir` (png, jpg, jpeg), sorted by name.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>, PosesError> {
    let entries = std::fs::read_dir(dir).map_err(|error| PosesError::Io { path: dir.into(), error })?;
    let mut images: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| ["png", "jpg", "jpeg"].contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    images.sort();
    if images.is_empty() {
        return Err(PosesError::NoImages { dir: dir.into() });
    }
    Ok(images)
}

/// Loads and prepares one frame for a model trained at `width` with patches of `patch`.
pub fn prepare_frame(path: &Path, width: u32, patch: u32, device: &Device) -> Result<PreparedFrame, PosesError> {
    let img = ttt_datasets::image_file::load_rgb(path)?;
    let (w0, h0) = img.dimensions();
    let sx = width as f32 / w0 as f32;
    let h = (((h0 as f32 * sx) / patch as f32).round() as u32).max(1) * patch;
    let resized = image::imageops::resize(&img, width, h, image::imageops::FilterType::CatmullRom);
    let crop_top = h.saturating_sub(width) / 2;
    let out_h = h.min(width);
    let mut data = vec![0f32; (3 * width * out_h) as usize];
    for y in 0..out_h {
        for x in 0..width {
            let p = resized.get_pixel(x, y + crop_top);
            for c in 0..3 {
                data[(c as u32 * out_h * width + y * width + x) as usize] = p[c].clamp(0.0, 1.0);
            }
        }
    }
    let image = Tensor::from_vec(data, (3, out_h as usize, width as usize), device)?;
    Ok(PreparedFrame { path: path.into(), original: (w0, h0), image, scale: (sx, h as f32 / h0 as f32), crop_top })
}

/// The camera of one frame in its own pixels from the network's pose encoding.
pub fn frame_camera(pose: &[f32], frame: &PreparedFrame, net: (usize, usize)) -> Camera {
    let (ext, k) = pose_to_camera(pose, net.0, net.1);
    let (sx, sy) = frame.scale;
    let intrinsics =
        Intrinsics { fx: k[0][0] / sx, fy: k[1][1] / sy, cx: k[0][2] / sx, cy: (k[1][2] + frame.crop_top as f32) / sy };
    let rows = [ext[0], ext[1], ext[2], [0.0, 0.0, 0.0, 1.0]];
    let w2c = Mat4::from_cols_array_2d(&rows).transpose();
    Camera::new(frame.original.0, frame.original.1, intrinsics, w2c)
}

/// Estimates the poses of the images in `input` and writes the dataset into `out`.
pub fn estimate_poses(
    model: &StreamVggt,
    input: &Path,
    out: &Path,
    budget: Option<CacheBudget>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<PosesSummary, PosesError> {
    estimate_poses_at(model, input, out, budget, None, progress)
}

/// `estimate_poses` with every image prepared at one scale: that which brings an image
/// `frame_width` pixels wide to the model's width (so a composite wider than its frames
/// keeps their resolution and costs tokens in proportion to its area). Images of different
/// sizes then need the streaming mode (`budget`).
pub fn estimate_poses_at(
    model: &StreamVggt,
    input: &Path,
    out: &Path,
    budget: Option<CacheBudget>,
    frame_width: Option<u32>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<PosesSummary, PosesError> {
    let start = std::time::Instant::now();
    let device = model.device().clone();
    let paths = list_images(input)?;
    let c = &model.config;
    let (size, patch) = (c.img_size as u32, c.patch_size as u32);
    let width_of = |p: &Path| -> Result<u32, PosesError> {
        let Some(fw) = frame_width else { return Ok(size) };
        let (w, _) = ttt_datasets::image_file::oriented_dimensions(p)?;
        Ok(((w as f64 * size as f64 / fw.max(1) as f64 / patch as f64).round() as u32).max(1) * patch)
    };
    let frames: Vec<PreparedFrame> =
        paths.iter().map(|p| prepare_frame(p, width_of(p)?, patch, &device)).collect::<Result<_, _>>()?;
    // Every frame must share the first's size (the official loader's "crop" mode gives that for one
    // aspect ratio) unless it streams: one frame at a time takes any size.
    let (_, h, w) = frames[0].image.dims3()?;
    for f in frames.iter().filter(|_| budget.is_none()) {
        if f.image.dims3()? != (3, h, w) {
            return Err(PosesError::Image(ttt_datasets::DatasetError::Image {
                path: f.path.clone(),
                message: format!(
                    "its aspect ratio gives {:?}, the first image's {}x{}: every frame must match",
                    f.image.dims(),
                    w,
                    h
                ),
            }));
        }
    }
    let mkdir = |d: &Path| std::fs::create_dir_all(d).map_err(|error| PosesError::Io { path: d.into(), error });
    mkdir(&out.join("depth"))?;
    let mut outputs: Vec<VggtOutput> = Vec::with_capacity(frames.len());
    let (mut frame_seconds, mut cache_bytes) = (Vec::new(), Vec::new());
    match budget {
        Some(b) => {
            let mut stream = model.stream_with(b);
            for (i, f) in frames.iter().enumerate() {
                let t = std::time::Instant::now();
                outputs.push(stream.step(&f.image.unsqueeze(0)?)?);
                frame_seconds.push(t.elapsed().as_secs_f64());
                cache_bytes.push(stream.cache.bytes());
                progress(i + 1, frames.len());
            }
        }
        None => {
            let batch = Tensor::stack(&frames.iter().map(|f| f.image.clone()).collect::<Vec<_>>(), 0)?;
            let all = model.forward(&batch)?;
            progress(frames.len(), frames.len());
            outputs.push(all);
        }
    }
    // Per frame: pose `[9]`, depth `[H, W]`, confidence, points `[H, W, 3]`, their confidence.
    let mut per_frame = Vec::with_capacity(frames.len());
    for o in &outputs {
        let n = o.pose_enc().dim(0)?;
        for i in 0..n {
            per_frame.push((
                o.pose_enc().get(i)?.to_vec1::<f32>()?,
                o.depth.get(i)?.squeeze(2)?,
                o.depth_conf.get(i)?,
                o.world_points.get(i)?,
                o.world_points_conf.get(i)?,
            ));
        }
    }
    let mut cameras = Vec::with_capacity(frames.len());
    let mut cloud: Vec<([f32; 3], [u8; 3], f32)> = Vec::new();
    let (mut depth_previews, mut point_maps) = (Vec::new(), Vec::new());
    for (f, (pose, depth, conf, points, points_conf)) in frames.iter().zip(&per_frame) {
        let stem = f.path.file_stem().map_or_else(|| "frame".into(), |s| s.to_string_lossy().into_owned());
        write_npy(&out.join("depth").join(format!("{stem}.npy")), depth)?;
        write_npy(&out.join("depth").join(format!("{stem}_conf.npy")), conf)?;
        let rel = pathdiff(out, &f.path);
        let (_, fh, fw) = f.image.dims3()?;
        let camera = frame_camera(pose, f, (fh, fw));
        let k = camera.intrinsics;
        let usable = [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) && k.fx > 0.0 && k.fy > 0.0;
        if !usable || !camera.w2c.is_finite() {
            return Err(PosesError::Camera { path: f.path.clone(), pose: pose.clone() });
        }
        cameras.push((rel, camera));
        let d: Vec<f32> = depth.flatten_all()?.to_vec1()?;
        depth_previews.push(depth_preview(&d, fw, fh));
        let xyz: Vec<f32> = points.flatten_all()?.to_vec1()?;
        point_maps.push((xyz.clone(), fw, fh));
        let pc: Vec<f32> = points_conf.flatten_all()?.to_vec1()?;
        let rgb: Vec<f32> = f.image.permute((1, 2, 0))?.flatten_all()?.to_vec1()?;
        for (j, &c) in pc.iter().enumerate() {
            let p = [xyz[3 * j], xyz[3 * j + 1], xyz[3 * j + 2]];
            let col = [0, 1, 2].map(|k| (rgb[3 * j + k] * 255.0).round().clamp(0.0, 255.0) as u8);
            cloud.push((p, col, c));
        }
    }
    let cameras_file = out.join("opencv_cameras.json");
    ttt_datasets::cameras_json::write_cameras_json(&cameras_file, &cameras)
        .map_err(|error| PosesError::Io { path: cameras_file.clone(), error })?;
    // The confident half of the points (VGGT's demo keeps a confidence percentile too).
    let mut confs: Vec<f32> = cloud.iter().map(|c| c.2).collect();
    confs.sort_by(f32::total_cmp);
    let threshold = confs.get(confs.len() / 2).copied().unwrap_or(0.0);
    cloud.retain(|c| c.2 >= threshold && c.0.iter().all(|v| v.is_finite()));
    write_point_cloud(&out.join("points.ply"), &cloud)?;
    // Point maps share one colour frame: the set's 2nd to 98th percentile per axis.
    let axis_range = |k: usize| {
        let mut v: Vec<f32> = point_maps
            .iter()
            .flat_map(|(xyz, _, _)| xyz.chunks_exact(3).map(move |p| p[k]))
            .filter(|x| x.is_finite())
            .collect();
        v.sort_by(f32::total_cmp);
        let at = |q: f64| v.get(((v.len().max(1) - 1) as f64 * q) as usize).copied().unwrap_or(0.0);
        (at(0.02), at(0.98))
    };
    let ranges = [axis_range(0), axis_range(1), axis_range(2)];
    let point_previews = point_maps
        .iter()
        .map(|(xyz, w, h)| {
            image::Rgb32FImage::from_fn(*w as u32, *h as u32, |x, y| {
                let p = &xyz[3 * (y as usize * w + x as usize)..][..3];
                image::Rgb(std::array::from_fn(|k| {
                    let (lo, hi) = ranges[k];
                    if hi > lo {
                        ((p[k] - lo) / (hi - lo)).clamp(0.0, 1.0)
                    } else {
                        0.5
                    }
                }))
            })
        })
        .collect();
    Ok(PosesSummary {
        frames: frames.len(),
        network_size: (w, h),
        points: cloud.len(),
        cameras_file,
        seconds: start.elapsed().as_secs_f64(),
        frame_seconds,
        cache_bytes,
        depth_previews,
        point_previews,
    })
}

/// `target` relative to `base` where it lies below it, else absolute (opencv_cameras.json resolves either).
fn pathdiff(base: &Path, target: &Path) -> String {
    let (b, t) =
        (std::path::absolute(base).unwrap_or(base.into()), std::path::absolute(target).unwrap_or(target.into()));
    t.strip_prefix(&b).map_or_else(|_| t.display().to_string(), |r| r.display().to_string())
}

/// A float32 `.npy` (format 1.0) of a 2D tensor, atomically.
fn write_npy(path: &Path, t: &Tensor) -> Result<(), PosesError> {
    let (h, w) = t.dims2()?;
    let values: Vec<f32> = t.flatten_all()?.to_vec1()?;
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({h}, {w}), }}");
    // Magic (6) + version (2) + length (2) + header, padded with spaces to a multiple of 64, ending in a newline.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    write_atomic(path, |f| {
        use std::io::Write;
        f.write_all(b"\x93NUMPY\x01\x00")?;
        f.write_all(&(header.len() as u16).to_le_bytes())?;
        f.write_all(header.as_bytes())?;
        for v in &values {
            f.write_all(&v.to_le_bytes())?;
        }
        Ok(())
    })
    .map_err(|error| PosesError::Io { path: path.into(), error })
}

/// A binary PLY point cloud: float x y z, uchar red green blue.
fn write_point_cloud(path: &Path, points: &[([f32; 3], [u8; 3], f32)]) -> Result<(), PosesError> {
    write_atomic(path, |f| {
        use std::io::Write;
        write!(
            f,
            "ply\nformat binary_little_endian 1.0\ncomment StreamVGGT points, first camera's frame\nelement vertex {}\n\
             property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n\
             property uchar blue\nend_header\n",
            points.len()
        )?;
        for (p, c, _) in points {
            for v in p {
                f.write_all(&v.to_le_bytes())?;
            }
            f.write_all(c)?;
        }
        Ok(())
    })
    .map_err(|error| PosesError::Io { path: path.into(), error })
}
