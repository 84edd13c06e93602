//! Cameras for image folders that have none: the geometry backbone (StreamVGGT,
//! streaming under a cache policy) estimates them before the stream opens, and
//! what it saw (depth and point maps, cache size and latency per frame) goes to the UI.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use image::Rgb32FImage;
use ttt_geometry::{CacheBudget, StreamVggt};

/// The geometry model's cache while it streams the frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum GeometryMemory {
    /// StreamVGGT: every frame's keys and values.
    Full,
    /// IncVGGT: the 5 most relevant frames and the newest.
    #[default]
    TopK,
    /// The newest 6 frames.
    Window,
}

impl GeometryMemory {
    /// The cache budget.
    pub fn budget(self) -> CacheBudget {
        match self {
            GeometryMemory::Full => CacheBudget::FULL,
            GeometryMemory::TopK => CacheBudget::incvggt(5),
            GeometryMemory::Window => CacheBudget::window(5),
        }
    }

    /// A short name for status lines.
    pub fn label(self) -> &'static str {
        match self {
            GeometryMemory::Full => "full cache",
            GeometryMemory::TopK => "top-5 + newest",
            GeometryMemory::Window => "window of 6",
        }
    }
}

/// The geometry model to estimate cameras with.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GeometryChoice {
    pub weights: PathBuf,
    pub config: PathBuf,
    pub memory: GeometryMemory,
}

impl GeometryChoice {
    /// Weights with `config.json` beside them.
    pub fn beside(weights: PathBuf) -> Self {
        let config = weights.parent().unwrap_or(Path::new(".")).join("config.json");
        Self { weights, config, memory: GeometryMemory::default() }
    }
}

/// What estimating the cameras gave, for the UI.
#[derive(Clone, Debug)]
pub struct GeometrySummary {
    /// The dataset written (opencv_cameras.json, depth/, points.ply).
    pub folder: PathBuf,
    pub memory: GeometryMemory,
    pub seconds: f64,
    /// Per frame: seconds, and the cache's bytes after it.
    pub frame_seconds: Vec<f64>,
    pub cache_bytes: Vec<usize>,
    /// Per frame, at the network's size: depth (near warm, far cool) and points (x, y, z as r, g, b).
    pub depth_previews: Vec<Rgb32FImage>,
    pub point_previews: Vec<Rgb32FImage>,
    /// The frames' file names.
    pub names: Vec<String>,
}

/// A folder of its own under the temporary directory for the cameras of `input`.
pub fn cameras_folder(input: &Path) -> PathBuf {
    let name: String = input
        .file_name()
        .map(|n| n.to_string_lossy().chars().map(|c| if c.is_alphanumeric() { c } else { '_' }).collect())
        .unwrap_or_else(|| "images".into());
    std::env::temp_dir().join("ttt-studio-cameras").join(format!("{name}-{}", std::process::id()))
}

/// Estimates the cameras of the images in `input` into a fresh folder; `progress(done, total)`.
pub fn estimate(
    input: &Path,
    choice: &GeometryChoice,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<GeometrySummary> {
    let model = StreamVggt::load(&choice.weights, &choice.config, &candle_core::Device::Cpu)
        .with_context(|| format!("loading the geometry model {}", choice.weights.display()))?;
    let folder = cameras_folder(input);
    let _ = std::fs::remove_dir_all(&folder);
    let summary = ttt_pipeline::poses::estimate_poses(&model, input, &folder, Some(choice.memory.budget()), progress)
        .with_context(|| format!("estimating the cameras of {}", input.display()))?;
    let names = ttt_pipeline::poses::list_images(input)?
        .iter()
        .map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default())
        .collect();
    Ok(GeometrySummary {
        folder,
        memory: choice.memory,
        seconds: summary.seconds,
        frame_seconds: summary.frame_seconds,
        cache_bytes: summary.cache_bytes,
        depth_previews: summary.depth_previews,
        point_previews: summary.point_previews,
        names,
    })
}
