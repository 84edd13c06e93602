//! From a `Dataset` to model inputs, as the official data pipeline does it:
//! split off the held-out views, choose input views (k-means), resize and
//! crop every image to the model resolution, and normalise the poses.

pub mod normalize;
pub mod resize_crop;
pub mod select;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use image::Rgb32FImage;
use rayon::prelude::*;

pub use normalize::{Normalization, SceneTransform};
pub use resize_crop::CropPlan;

use crate::{image_file, Dataset, DatasetError, DatasetFrame};
use ttt_scene::camera::Camera;
use ttt_scene::Resolution;

/// How to turn a dataset into model inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct PrepareOptions {
    /// Model resolution.
    pub resolution: Resolution,
    /// Number of input views (k-means over the non-held-out frames); all when `None`.
    pub views: Option<usize>,
    /// Number of virtual views (k-means over the inputs); one per input when `None`.
    pub virtual_views: Option<usize>,
    pub normalization: Normalization,
    /// Hold out every 8th frame (or the declared test split) from the inputs.
    pub holdout: bool,
    /// Seed of the k-means selections.
    pub seed: u64,
}

impl Default for PrepareOptions {
    fn default() -> Self {
        Self {
            resolution: Resolution::new(48, 32),
            views: None,
            virtual_views: None,
            normalization: Normalization::MeanCamera,
            holdout: true,
            seed: 0,
        }
    }
}

/// One view at the model resolution.
#[derive(Clone, Debug)]
pub struct PreparedView {
    /// Index of the frame in the dataset.
    pub frame: usize,
    pub image_path: PathBuf,
    /// The cropped camera in the original world frame.
    pub camera: Camera,
    /// RGB in [0, 1], alpha composited on white.
    pub rgb: Rgb32FImage,
}

/// The model's inputs for one dataset.
#[derive(Clone, Debug)]
pub struct PreparedScene {
    pub inputs: Vec<PreparedView>,
    /// Held-out views (empty without hold-out).
    pub tests: Vec<PreparedView>,
    /// For each virtual view, the input it carries (its camera and image).
    pub virtual_of: Vec<usize>,
    /// Normalised frame to original world.
    pub transform: SceneTransform,
}

/// Why a dataset could not be prepared.
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{0}")]
    Options(String),
    /// The preparation was superseded (another set was opened) and stopped.
    #[error("cancelled")]
    Cancelled,
}

/// Loads one frame at the target size (cover, centre crop).
pub fn load_view(frame: &DatasetFrame, index: usize, target: Resolution) -> Result<PreparedView, DatasetError> {
    let mut img = image_file::load_rgb(&frame.image_path)?;
    if let Some(d) = &frame.distortion {
        img = crate::distortion::undistort_image(&img, &frame.camera.intrinsics, d);
    }
    let plan = CropPlan::cover(img.dimensions(), (target.width, target.height));
    Ok(PreparedView {
        frame: index,
        image_path: frame.image_path.clone(),
        camera: plan.camera(&frame.camera),
        rgb: plan.image(&img),
    })
}

/// Loads frames in parallel, calling `progress(done, total)` as each finishes;
/// stops early (`None`) once `cancel` is set.
fn load_views(
    dataset: &Dataset,
    indices: &[usize],
    target: Resolution,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Result<Option<Vec<PreparedView>>, DatasetError> {
    let done = AtomicUsize::new(0);
    let views: Vec<Option<PreparedView>> = indices
        .par_iter()
        .map(|&i| {
            if cancel.load(Ordering::Relaxed) {
                return Ok(None);
            }
            let v = load_view(&dataset.frames[i], i, target)?;
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, indices.len());
            Ok(Some(v))
        })
        .collect::<Result<_, DatasetError>>()?;
    Ok((!cancel.load(Ordering::Relaxed)).then(|| views.into_iter().flatten().collect()))
}

/// Splits, selects, loads and normalises.
pub fn prepare(
    dataset: &Dataset,
    opts: &PrepareOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<PreparedScene, PrepareError> {
    prepare_until(dataset, opts, progress, &AtomicBool::new(false))
}

/// `prepare` that gives up with `PrepareError::Cancelled` once `cancel` is set (a superseded open).
pub fn prepare_until(
    dataset: &Dataset,
    opts: &PrepareOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Result<PreparedScene, PrepareError> {
    let _span = tracing::info_span!("prepare", frames = dataset.frames.len()).entered();
    let resolution = opts.resolution;
    if resolution.is_empty() {
        return Err(PrepareError::Options(format!("resolution {resolution} is empty")));
    }
    let tests = if opts.holdout { select::test_indices(&dataset.frames) } else { Vec::new() };
    let rest: Vec<usize> = (0..dataset.frames.len()).filter(|i| !tests.contains(i)).collect();
    if rest.is_empty() {
        return Err(PrepareError::Options(format!(
            "{}: {} frame(s), all held out as test views; nothing is left to reconstruct from",
            dataset.source.display(),
            dataset.frames.len()
        )));
    }
    let inputs: Vec<usize> = match opts.views {
        Some(0) => return Err(PrepareError::Options("--views must be at least 1".into())),
        Some(k) if k < rest.len() => {
            let cams: Vec<Camera> = rest.iter().map(|&i| dataset.frames[i].camera).collect();
            select::kmeans_select(&select::pose_features(&cams), k, opts.seed).into_iter().map(|j| rest[j]).collect()
        }
        _ => rest,
    };
    let mut all = inputs.clone();
    all.extend(&tests);
    let mut views = load_views(dataset, &all, resolution, progress, cancel)?.ok_or(PrepareError::Cancelled)?;
    let test_views = views.split_off(inputs.len());
    let virtual_of = match opts.virtual_views {
        Some(0) => return Err(PrepareError::Options("--virtual-views must be at least 1".into())),
        Some(k) if k < views.len() => {
            let cams: Vec<Camera> = views.iter().map(|v| v.camera).collect();
            select::kmeans_select(&select::pose_features(&cams), k, opts.seed)
        }
        _ => (0..views.len()).collect(),
    };
    let input_cams: Vec<Camera> = views.iter().map(|v| v.camera).collect();
    let transform = SceneTransform::fit(&input_cams, opts.normalization);
    tracing::info!(
        inputs = views.len(),
        tests = test_views.len(),
        virtual_views = virtual_of.len(),
        scale = transform.scale,
        "prepared"
    );
    Ok(PreparedScene { inputs: views, tests: test_views, virtual_of, transform })
}
