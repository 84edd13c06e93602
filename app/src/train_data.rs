//! Training samples for `ttt-studio train`: procedural scenes rendered by the
//! CPU rasterizer, or random view subsets of a real posed dataset; cameras
//! normalised to the mean input camera as at inference.

use candle_core::{Device, Result, Tensor};
use image::Rgb32FImage;
use ttt_recon::camera::Camera;
use ttt_recon::demo::SplitMix64;
use ttt_recon::model::ViewCamera;
use ttt_recon::prepare::{images_tensor, Normalization, PreparedView, SceneTransform};
use ttt_recon::train::lrm::TrainSample;
use ttt_recon::train::procedural::{generate, SceneKind};
use ttt_render::RenderSettings;

/// Where samples come from.
pub enum TrainData {
    /// Procedural scenes; seed of scene `i` is `seed * 1_000_003 + i`.
    Procedural { seed: u64 },
    /// Views of a real dataset, prepared once at the model resolution.
    Views(Vec<PreparedView>),
}

/// The official white background.
pub const WHITE: RenderSettings = RenderSettings { background: [1.0; 3], sh_degree_cap: 3 };

/// `[H, W, 3]` tensor of an image.
pub fn hwc(img: &Rgb32FImage) -> Result<Tensor> {
    let (w, h) = img.dimensions();
    Tensor::from_vec(img.as_raw().clone(), (h as usize, w as usize, 3), &Device::Cpu)
}

fn render(set: &ttt_recon::GaussianSet, cam: &Camera) -> Rgb32FImage {
    let img = ttt_render::cpu::render(set, cam, &WHITE);
    Rgb32FImage::from_raw(cam.width, cam.height, img.rgb.into_iter().flatten().collect()).expect("image size")
}

/// The procedural scene `index` with `views` views: which kind, the views
/// rendered, in trajectory order.
pub fn procedural_views(seed: u64, index: u64, views: usize, (w, h): (u32, u32)) -> Vec<PreparedView> {
    let kind = if index % 3 == 2 { SceneKind::Room } else { SceneKind::Objects };
    let scene = generate(seed.wrapping_mul(1_000_003).wrapping_add(index), kind, views, w, h);
    scene
        .cameras
        .iter()
        .enumerate()
        .map(|(i, cam)| PreparedView { frame: i, image_path: format!("procedural-{index}-{i}").into(), camera: *cam, rgb: render(&scene.gaussians, cam) })
        .collect()
}

/// A sample from `views`: `inputs` (normalised frame) and `targets`.
pub fn sample_from(views: &[PreparedView], inputs: &[usize], targets: &[usize]) -> Result<TrainSample> {
    let input_views: Vec<PreparedView> = inputs.iter().map(|&i| views[i].clone()).collect();
    let cams: Vec<Camera> = input_views.iter().map(|v| v.camera).collect();
    let t = SceneTransform::fit(&cams, Normalization::MeanCamera);
    let cameras: Vec<ViewCamera> = cams.iter().map(|c| ViewCamera::from_camera(&t.camera_to_normalized(c))).collect();
    let targets = targets.iter().map(|&i| Ok((t.camera_to_normalized(&views[i].camera), hwc(&views[i].rgb)?))).collect::<Result<Vec<_>>>()?;
    Ok(TrainSample { images: images_tensor(&input_views, &Device::Cpu)?, cameras, targets })
}

/// Evenly spread `k` of `0..n`, and the rest.
pub fn split_even(n: usize, k: usize) -> (Vec<usize>, Vec<usize>) {
    let inputs: Vec<usize> = (0..k).map(|i| (i * n) / k).collect();
    let rest = (0..n).filter(|i| !inputs.contains(i)).collect();
    (inputs, rest)
}

impl TrainData {
    /// The sample of `step`: `inputs` input views, `targets` other views (plus inputs when none are left).
    pub fn sample(&self, step: usize, inputs: usize, targets: usize, resolution: (u32, u32)) -> Result<TrainSample> {
        match self {
            Self::Procedural { seed } => {
                let views = procedural_views(*seed, step as u64, inputs + targets, resolution);
                let (inp, rest) = split_even(views.len(), inputs);
                sample_from(&views, &inp, &rest)
            }
            Self::Views(all) => {
                let mut rng = SplitMix64::new(step as u64 ^ 0xA5A5);
                let mut idx: Vec<usize> = (0..all.len()).collect();
                for i in (1..idx.len()).rev() {
                    idx.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
                }
                let k = inputs.min(all.len().saturating_sub(1)).max(1);
                let mut inp: Vec<usize> = idx[..k].to_vec();
                inp.sort_unstable();
                let mut tgt: Vec<usize> = idx[k..(k + targets).min(idx.len())].to_vec();
                if tgt.is_empty() {
                    tgt = inp.clone();
                }
                sample_from(all, &inp, &tgt)
            }
        }
    }
}
