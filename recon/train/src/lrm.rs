//! Training tttLRM end to end: every weight a `Var`, the forward pass
//! (attention, LaCT updates with their inner loop inside the graph, decoder)
//! and the rasterizer differentiated by candle's autograd.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{Result, Tensor, Var};

use super::losses::{weighted, LossWeights};
use super::refine::DifferentiableRenderer;
use ttt_model::{GaussianTensors, ModelConfig, NsPrecision, SceneViews, Schedule, StateDict, TttLrm, ViewCamera};
use ttt_scene::camera::Camera;

/// The model's weights by official key name: optimisable variables, and the
/// frozen rest (a run that trains one head on a fixed backbone).
pub struct TrainableModel {
    pub config: ModelConfig,
    pub vars: BTreeMap<String, Var>,
    /// Weights kept fixed: plain tensors, so autograd stops at them.
    pub frozen: BTreeMap<String, Tensor>,
}

impl TrainableModel {
    /// Variables initialised from a state dict (random or loaded).
    pub fn from_state_dict(config: ModelConfig, sd: &StateDict) -> Result<Self> {
        Self::from_state_dict_partial(config, sd, None)
    }

    /// Like `from_state_dict`, with only the tensors whose names start with one
    /// of `trainable` optimised (all when `None`).
    pub fn from_state_dict_partial(
        mut config: ModelConfig,
        sd: &StateDict,
        trainable: Option<&[String]>,
    ) -> Result<Self> {
        // Training runs in float32: the bf16 emulation rounds values, which has no gradient.
        config.ns_precision = NsPrecision::F32;
        // The triplane's box and shell are constants of its layout, never weights to learn.
        let trains = |k: &str| {
            k != "triplane.extent"
                && k != ttt_model::triplane::SHELL_KEY
                && trainable.is_none_or(|p| p.iter().any(|p| k.starts_with(p.as_str())))
        };
        let mut vars = BTreeMap::new();
        let mut frozen = BTreeMap::new();
        for (k, t) in sd.tensors() {
            if trains(k) {
                vars.insert(k.clone(), Var::from_tensor(t)?);
            } else {
                frozen.insert(k.clone(), t.clone());
            }
        }
        if vars.is_empty() {
            candle_core::bail!("no weight name starts with {:?}: nothing to train", trainable.unwrap_or_default());
        }
        Ok(Self { config, vars, frozen })
    }

    /// The current weights as a state dict (sharing the variables' storage).
    pub fn state_dict(&self) -> StateDict {
        let tensors = self
            .vars
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .chain(self.frozen.iter().map(|(k, t)| (k.clone(), t.clone())))
            .collect();
        StateDict::from_tensors(PathBuf::from("<training>"), tensors)
    }

    /// The model over the variables; its forward is differentiable.
    pub fn model(&self) -> Result<TttLrm> {
        TttLrm::from_state_dict(self.config.clone(), &self.state_dict(), &candle_core::Device::Cpu)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))
    }

    /// Number of scalar weights (trained and frozen).
    pub fn parameter_count(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum::<usize>()
            + self.frozen.values().map(|t| t.elem_count()).sum::<usize>()
    }

    /// Writes the weights as `.safetensors` with the official key names.
    pub fn save(&self, path: &Path) -> Result<()> {
        let tensors: std::collections::HashMap<String, Tensor> = self.state_dict().tensors().clone();
        ttt_scene::atomic_write::write_atomic_via(path, |tmp| candle_core::safetensors::save(&tensors, tmp))
    }
}

/// The Gaussians as packed `[N, 11 + 3K]` parameters for the rasterizer op (tracked).
pub fn packed_gaussians(g: &GaussianTensors) -> Result<Tensor> {
    if let Some(p) = &g.packed {
        return Ok(p.clone());
    }
    let n = g.xyz.dim(0)?;
    let features = g.features.reshape((n, ()))?;
    Tensor::cat(&[&g.xyz, &g.scaling, &g.rotation, &g.opacity, &features], 1)
}

/// One training example: input views (normalised frame) and target views to render.
pub struct TrainSample {
    /// `[v, 3, H, W]` in [0, 1].
    pub images: Tensor,
    pub cameras: Vec<ViewCamera>,
    /// Cameras and `[H, W, 3]` images the loss compares against.
    pub targets: Vec<(Camera, Tensor)>,
    /// Where the scene is known (procedural scenes): the surface each input pixel sees.
    pub points: Option<SurfaceTargets>,
}

/// For every input pixel, in the decoder's patch-major order (normalised frame):
/// its ray origin `[G, 3]`, the distance along the ray to the surface it sees
/// `[G, 1]`, and 1 where it sees one (0 for background) `[G, 1]`.
#[derive(Clone, Debug)]
pub struct SurfaceTargets {
    pub origins: Tensor,
    pub distances: Tensor,
    pub known: Tensor,
}

/// The point loss: the mean over pixels with known geometry of the L1 error of
/// the log distance from the camera of the pixel's Gaussian to that of the
/// surface it sees. The decoder's distance is `sigmoid(x) * max_dist`, so the
/// log error is about linear in the raw output and bounded where the relative
/// error is not. An auxiliary signal for the small model (not in the paper):
/// procedural scenes know their geometry, and the photometric loss alone lets
/// the model park unneeded Gaussians far away instead of on the surface.
pub fn point_loss(xyz: &Tensor, t: &SurfaceTargets) -> Result<Tensor> {
    let count = t.known.sum_all()?.to_scalar::<f32>()?.max(1.0);
    let dist = (xyz - &t.origins)?.sqr()?.sum_keepdim(1)?.sqrt()?;
    let err = ((dist + 1e-6)?.log()? - t.distances.log()?)?.abs()?;
    (err * &t.known)?.sum_all()? / count as f64
}

/// What a training step optimises.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// The Gaussians of the input views rendered at the targets (tttLRM).
    #[default]
    Gaussians,
    /// The targets rendered directly by the novel-view head (TTT-LVSM
    /// pretraining): no virtual views, no rasterizer.
    NovelView,
    /// Both losses, summed, from one pass (the novel-view tokens are apply-only
    /// so they do not change the Gaussians): fine-tuning that keeps the head usable.
    Both,
    /// The triplane decoder's field volume-rendered at the targets (no virtual views).
    Triplane,
}

impl Objective {
    /// The name on the command line and in the model card.
    pub fn name(self) -> &'static str {
        match self {
            Objective::Gaussians => "gaussians",
            Objective::NovelView => "novel-view",
            Objective::Both => "gaussians + novel-view",
            Objective::Triplane => "triplane",
        }
    }
}

/// The loss of one sample for `objective`: the model's Gaussians rendered at
/// every target and/or the targets rendered by the novel-view head, averaged
/// over targets; virtual views are the input views (the official training
/// setup). Also returns the images the loss compared (Gaussian renders when
/// there are any, else the novel views, else the triplane's pixels), each with
/// what it was compared against.
pub fn sample_loss(
    model: &TttLrm,
    sample: &TrainSample,
    schedule: Schedule,
    renderer: &dyn DifferentiableRenderer,
    weights: &LossWeights,
    objective: Objective,
) -> Result<(Tensor, Vec<(Tensor, Tensor)>)> {
    if sample.targets.is_empty() {
        candle_core::bail!("a training sample needs target views");
    }
    if objective == Objective::Triplane {
        return triplane_loss(model, sample, schedule, weights);
    }
    let v = sample.cameras.len();
    let gaussians_wanted = objective != Objective::NovelView;
    let virtual_indices: Vec<usize> = if gaussians_wanted { (0..v).collect() } else { Vec::new() };
    let virtual_cameras: &[ViewCamera] = if gaussians_wanted { &sample.cameras } else { &[] };
    let novel: Vec<ViewCamera> = if objective == Objective::Gaussians {
        Vec::new()
    } else {
        let (_, _, h, w) = sample.images.dims4()?;
        for (cam, _) in &sample.targets {
            if (cam.height as usize, cam.width as usize) != (h, w) {
                candle_core::bail!(
                    "novel-view targets must have the input size {h}x{w}, a target is {}x{}",
                    cam.height,
                    cam.width
                );
            }
        }
        sample.targets.iter().map(|(cam, _)| ViewCamera::from_camera(cam)).collect()
    };
    let scene = SceneViews {
        images: &sample.images,
        cameras: &sample.cameras,
        virtual_cameras,
        virtual_indices: &virtual_indices,
    };
    let out = model.forward_views(&scene, &novel, schedule, &mut None)?;
    let mean_over_targets = |images: &[Tensor]| -> Result<Tensor> {
        let mut total: Option<Tensor> = None;
        for (img, (_, target)) in images.iter().zip(&sample.targets) {
            let l = weighted(img, target, weights)?;
            total = Some(match total {
                None => l,
                Some(t) => (t + l)?,
            });
        }
        total.expect("targets checked non-empty") / sample.targets.len() as f64
    };
    let mut total: Option<Tensor> = None;
    let mut renders = Vec::new();
    if let Some(gaussians) = &out.gaussians {
        let packed = packed_gaussians(gaussians)?;
        let cameras: Vec<Camera> = sample.targets.iter().map(|(cam, _)| *cam).collect();
        renders = renderer.render_views(&packed, &cameras, model.config.sh_degree)?;
        let mut l = mean_over_targets(&renders)?;
        if let (Some(targets), true) = (&sample.points, weights.points > 0.0) {
            l = (l + (point_loss(&gaussians.xyz, targets)? * weights.points as f64)?)?;
        }
        total = Some(l);
    }
    if let Some(images) = &out.novel_views {
        let images: Vec<Tensor> = (0..novel.len()).map(|i| images.get(i)).collect::<Result<_>>()?;
        let l = mean_over_targets(&images)?;
        total = Some(match total {
            None => l,
            Some(t) => (t + l)?,
        });
        if renders.is_empty() {
            renders = images;
        }
    }
    let pairs = renders.into_iter().zip(sample.targets.iter().map(|(_, t)| t.clone())).collect();
    match total {
        Some(t) => Ok((t, pairs)),
        None => candle_core::bail!("the objective produced no loss"),
    }
}

/// Ray samples per target pixel when training the triplane (stratified; evaluation uses 64 fixed).
pub const TRIPLANE_TRAIN_SAMPLES: usize = 48;
/// Ray samples in the contracted shell beyond the box when training a field that has one.
pub const TRIPLANE_TRAIN_SHELL_SAMPLES: usize = 16;
/// Of every target's pixels, one in this many is rendered per step (a random subset, as
/// NeRFs train on rays: the L2 loss over it is the image's in expectation).
pub const TRIPLANE_RAY_FRACTION: usize = 4;

/// The triplane objective: the field of the input views rendered at a random quarter of every
/// target's pixels (stratified samples and the subset seeded by the target's pose, so a step's
/// forward and backward agree), L2 (the only term of `weights` used: the subset has no
/// neighbourhoods for SSIM), averaged over targets. The returned renders are those pixels `[n, 3]`.
fn triplane_loss(
    model: &TttLrm,
    sample: &TrainSample,
    schedule: Schedule,
    weights: &LossWeights,
) -> Result<(Tensor, Vec<(Tensor, Tensor)>)> {
    let head = model.triplane.as_ref().ok_or_else(|| {
        candle_core::Error::Msg("the triplane objective needs a model with the triplane decoder".into())
    })?;
    let packed = model.forward_triplane(&sample.images, &sample.cameras, schedule)?;
    let s = head.shape;
    let mut total: Option<Tensor> = None;
    let mut renders = Vec::new();
    for (cam, target) in &sample.targets {
        let seed = cam.w2c.to_cols_array().iter().fold(0u64, |h, v| h.rotate_left(5) ^ v.to_bits() as u64);
        let (h, w) = (cam.height as usize, cam.width as usize);
        let mut rng = ttt_scene::demo::SplitMix64::new(seed);
        let pixels: Vec<u32> = (0..h * w)
            .filter(|_| rng.next_u64().is_multiple_of(TRIPLANE_RAY_FRACTION as u64))
            .map(|p| p as u32)
            .collect();
        let index = Tensor::new(pixels.as_slice(), target.device())?;
        let target = target.reshape((h * w, 3))?.index_select(&index, 0)?;
        let op = ttt_volume::RenderFieldOp {
            pixels: Some(std::sync::Arc::new(pixels)),
            camera: *cam,
            settings: ttt_volume::VolumeSettings {
                samples: TRIPLANE_TRAIN_SAMPLES,
                shell_samples: TRIPLANE_TRAIN_SHELL_SAMPLES,
                stratified: Some(seed),
                background: [1.0; 3],
                stop_below: 0.0,
            },
            resolution: s.resolution,
            channels: s.channels,
            hidden: s.hidden,
            extent: s.extent,
            shell: s.shell,
        };
        let img = ttt_volume::render_packed(&packed, op)?;
        let l = ((&img - &target)?.sqr()?.mean_all()? * weights.l2 as f64)?;
        total = Some(match total {
            None => l,
            Some(t) => (t + l)?,
        });
        renders.push((img, target));
    }
    let total = total.expect("targets checked non-empty") / sample.targets.len() as f64;
    Ok((total?, renders))
}
