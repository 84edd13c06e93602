//! Composite views in front of tttLRM: a folder's frames, in name order, through
//! IncVGGT's registration and composition, and the composites as model inputs.
//!
//! A composite is the reference camera with the canvas as its image. tttLRM takes
//! views of one size, so a composite wider than the model's aspect enters as
//! several tiles of the model resolution side by side (each an exact pinhole crop
//! of the canvas): the token count still follows the canvas area.

use std::path::{Path, PathBuf};
use std::time::Instant;

use image::{imageops, Rgb32FImage};
use ttt_composite::{tokens, Composite, CompositeOptions, Compositor, PairRecord, WindowRecord};
use ttt_datasets::prepare::{PreparedScene, PreparedView};
use ttt_datasets::{image_file, Dataset, DatasetError};
use ttt_scene::{Camera, Intrinsics, Resolution};

/// One frame of the stream: its file and, for a posed folder, its camera.
#[derive(Clone, Debug)]
pub struct StreamFrame {
    pub path: PathBuf,
    pub camera: Option<Camera>,
    /// Index of the frame in its dataset (stream order otherwise).
    pub index: usize,
}

/// The composites of a stream with everything the report needs.
#[derive(Clone, Debug)]
pub struct CompositeRun {
    pub frames: Vec<StreamFrame>,
    pub composites: Vec<Composite>,
    /// The composites' cameras (posed input only), at the working size.
    pub cameras: Option<Vec<Camera>>,
    pub pairs: Vec<PairRecord>,
    pub windows: Vec<WindowRecord>,
    /// The size the first frame was registered and composed at.
    pub working_size: (u32, u32),
    /// Every frame's size as registered (frames may differ by a pixel or more).
    pub frame_sizes: Vec<(u32, u32)>,
    /// Seconds spent on features, matching and homographies, and on composition.
    pub register_s: f64,
    pub compose_s: f64,
}

impl CompositeRun {
    /// Tokens of the raw frames and of the composites, in patches of `patch` at the working size.
    pub fn tokens(&self, patch: u32) -> (usize, usize) {
        let raw = self.frame_sizes.iter().map(|&s| tokens(s, patch)).sum();
        let fused = self.composites.iter().map(|c| tokens(c.image.size(), patch)).sum();
        (raw, fused)
    }
}

/// Why the frames could not be composed.
#[derive(Debug, thiserror::Error)]
pub enum CompositeError {
    #[error(transparent)]
    Image(#[from] DatasetError),
    #[error("no frames to compose")]
    Empty,
}

/// Loads a frame (undistorted where its dataset says so) at most `max_side` pixels on its longer side.
fn load_frame(path: &Path, max_side: Option<u32>) -> Result<Rgb32FImage, DatasetError> {
    let img = image_file::load_rgb(path)?;
    let (w, h) = img.dimensions();
    match max_side {
        Some(m) if w.max(h) > m => {
            let s = m as f64 / w.max(h) as f64;
            let size = (((w as f64 * s).round() as u32).max(1), ((h as f64 * s).round() as u32).max(1));
            Ok(imageops::resize(&img, size.0, size.1, imageops::FilterType::Triangle))
        }
        _ => Ok(img),
    }
}

/// Runs the compositor over `frames` in order; `progress(done, total)` after each frame.
pub fn compose_frames(
    frames: &[StreamFrame],
    dataset: Option<&Dataset>,
    opts: &CompositeOptions,
    max_side: Option<u32>,
    progress: &dyn Fn(usize, usize),
) -> Result<CompositeRun, CompositeError> {
    if frames.is_empty() {
        return Err(CompositeError::Empty);
    }
    let mut compositor = Compositor::new(*opts);
    let mut composites = Vec::new();
    let mut frame_sizes = Vec::with_capacity(frames.len());
    let start = Instant::now();
    for (n, f) in frames.iter().enumerate() {
        let mut img = load_frame(&f.path, max_side)?;
        // The dataset's camera, at the size loaded, undistorts the frame where its model has distortion.
        if let Some(df) = dataset.and_then(|d| d.frames.get(f.index)) {
            if let Some(d) = &df.distortion {
                let (w, h) = img.dimensions();
                img = ttt_datasets::distortion::undistort_image(&img, &df.camera.resized(w, h).intrinsics, d);
            }
        }
        frame_sizes.push(img.dimensions());
        composites.extend(compositor.push(img));
        progress(n + 1, frames.len());
    }
    composites.extend(compositor.finish());
    let total_s = start.elapsed().as_secs_f64();
    let working_size = frame_sizes[0];
    let cameras: Option<Vec<Camera>> = composites
        .iter()
        .map(|c| {
            frames[c.reference()].camera.map(|cam| {
                let (w, h) = frame_sizes[c.reference()];
                c.camera(&cam.resized(w, h))
            })
        })
        .collect();
    let compose_s = compositor.compose_seconds();
    Ok(CompositeRun {
        frames: frames.to_vec(),
        composites,
        cameras,
        pairs: compositor.pairs().to_vec(),
        windows: compositor.windows().to_vec(),
        working_size,
        frame_sizes,
        register_s: (total_s - compose_s).max(0.0),
        compose_s,
    })
}

/// The dataset's frames in file-name order (a video's frame order).
pub fn stream_order(dataset: &Dataset, indices: &[usize]) -> Vec<StreamFrame> {
    let mut frames: Vec<StreamFrame> = indices
        .iter()
        .map(|&i| StreamFrame {
            path: dataset.frames[i].image_path.clone(),
            camera: Some(dataset.frames[i].camera),
            index: i,
        })
        .collect();
    frames.sort_by(|a, b| a.path.file_name().cmp(&b.path.file_name()));
    frames
}

/// Tiles of the model resolution covering a composite: scaled to the model height, then
/// `ceil(width / model width)` evenly spaced crops (overlapping where the width is not a multiple).
pub fn tiles(image: &Rgb32FImage, camera: &Camera, target: Resolution) -> Vec<(Rgb32FImage, Camera)> {
    let (w, h) = image.dimensions();
    let s = target.height as f64 / h as f64;
    let scaled_w = ((w as f64 * s).round() as u32).max(target.width);
    let scaled = imageops::resize(image, scaled_w, target.height, imageops::FilterType::Lanczos3);
    let cam = camera.resized(scaled_w, target.height);
    let n = scaled_w.div_ceil(target.width);
    (0..n)
        .map(|t| {
            let left = if n == 1 { (scaled_w - target.width) / 2 } else { t * (scaled_w - target.width) / (n - 1) };
            let mut rgb = imageops::crop_imm(&scaled, left, 0, target.width, target.height).to_image();
            for v in rgb.iter_mut() {
                *v = v.clamp(0.0, 1.0);
            }
            let k = cam.intrinsics;
            let intrinsics = Intrinsics { cx: k.cx - left as f32, ..k };
            (rgb, Camera::new(target.width, target.height, intrinsics, cam.w2c))
        })
        .collect()
}

/// What `composite_inputs` did: the run, and how the new inputs map to it.
#[derive(Clone, Debug)]
pub struct CompositeInputs {
    pub run: CompositeRun,
    /// For every new input view (a tile), its composite's index.
    pub composite_of: Vec<usize>,
    /// Tiles of each composite.
    pub tiles: Vec<usize>,
}

impl CompositeInputs {
    /// Raw frames each new input view stands for: its composite's frames shared among its tiles.
    pub fn frames_per_view(&self) -> Vec<f64> {
        self.composite_of
            .iter()
            .map(|&c| self.run.composites[c].frames.len() as f64 / self.tiles[c].max(1) as f64)
            .collect()
    }
}

/// Replaces a prepared scene's inputs by tiles of composites of those inputs (held-out views
/// stay raw frames, so scores compare with a reconstruction from every frame). Every tile is
/// also a virtual view.
pub fn composite_inputs(
    prepared: &mut PreparedScene,
    dataset: &Dataset,
    opts: &CompositeOptions,
    max_side: Option<u32>,
    progress: &dyn Fn(usize, usize),
) -> Result<CompositeInputs, CompositeError> {
    let target = Resolution::new(prepared.inputs[0].rgb.width(), prepared.inputs[0].rgb.height());
    let indices: Vec<usize> = prepared.inputs.iter().map(|v| v.frame).collect();
    let frames = stream_order(dataset, &indices);
    let run = compose_frames(&frames, Some(dataset), opts, max_side, progress)?;
    let cameras = run.cameras.clone().unwrap_or_default();
    let (mut inputs, mut composite_of, mut counts) = (Vec::new(), Vec::new(), Vec::new());
    for (i, (c, cam)) in run.composites.iter().zip(&cameras).enumerate() {
        let reference = &run.frames[c.reference()];
        let t = tiles(&c.image.image, cam, target);
        counts.push(t.len());
        for (rgb, camera) in t {
            inputs.push(PreparedView { frame: reference.index, image_path: reference.path.clone(), camera, rgb });
            composite_of.push(i);
        }
    }
    prepared.virtual_of = (0..inputs.len()).collect();
    prepared.inputs = inputs;
    Ok(CompositeInputs { run, composite_of, tiles: counts })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Mat4;

    #[test]
    fn tiles_cover_a_wide_composite_as_pinhole_crops() {
        // 300x100 at the model's 96x64: scaled to 192x64, two tiles side by side.
        let img = Rgb32FImage::from_fn(300, 100, |x, _| image::Rgb([x as f32 / 300.0, 0.5, 0.5]));
        let cam = Camera::new(300, 100, Intrinsics { fx: 120.0, fy: 120.0, cx: 150.0, cy: 50.0 }, Mat4::IDENTITY);
        let t = tiles(&img, &cam, Resolution::new(96, 64));
        assert_eq!(t.len(), 2);
        for (rgb, c) in &t {
            assert_eq!(rgb.dimensions(), (96, 64));
            assert_eq!((c.width, c.height), (96, 64));
            assert!((c.intrinsics.fx - 120.0 * 0.64).abs() < 1e-3);
        }
        // The second tile starts 96 px into the scaled canvas: its principal point moves left by that.
        assert!((t[0].1.intrinsics.cx - 150.0 * 0.64).abs() < 1e-3);
        assert!((t[1].1.intrinsics.cx - (150.0 * 0.64 - 96.0)).abs() < 1e-3);
        // The left tile shows the left of the canvas, the right tile its right.
        assert!(t[0].0.get_pixel(5, 30)[0] < 0.1 && t[1].0.get_pixel(90, 30)[0] > 0.9);
        // A composite no wider than the model's aspect is one centred tile.
        let narrow = Rgb32FImage::new(150, 100);
        let one = tiles(&narrow, &cam.resized(150, 100), Resolution::new(96, 64));
        assert_eq!(one.len(), 1);
    }
}
