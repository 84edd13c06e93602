//! Test-time refinement: Adam on the Gaussian parameters against posed
//! images for a number of steps (the paper's post-optimisation), with
//! per-parameter learning rates, opacity pruning, progress and cancellation.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::{Device, Result, Tensor, Var, D};

pub use ttt_raster::diff::DifferentiableRenderer;

use super::adam::Adam;
use super::losses::{weighted, LossWeights};
use ttt_scene::camera::Camera;
use ttt_scene::demo::SplitMix64;
use ttt_scene::gaussians::GaussianSet;
use ttt_scene::sh::sh_coeff_count;

/// One training image with its camera.
#[derive(Clone, Debug)]
pub struct RefineView {
    pub camera: Camera,
    /// `[H, W, 3]` RGB in [0, 1], matching the camera's size.
    pub image: Tensor,
}

/// Learning rates per parameter group (3DGS's defaults, the centre rate
/// scaled by the scene extent).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearningRates {
    pub means: f64,
    pub log_scales: f64,
    pub rotations: f64,
    pub opacity: f64,
    pub sh_dc: f64,
    pub sh_rest: f64,
}

impl LearningRates {
    /// 3DGS's rates for a scene whose cameras span `extent` units.
    pub fn for_extent(extent: f64) -> Self {
        Self {
            means: 1.6e-4 * extent.max(1e-6),
            log_scales: 5e-3,
            rotations: 1e-3,
            opacity: 5e-2,
            sh_dc: 2.5e-3,
            sh_rest: 2.5e-3 / 20.0,
        }
    }
}

/// How to refine.
#[derive(Clone, Debug, PartialEq)]
pub struct RefineOptions {
    pub steps: usize,
    pub lr: LearningRates,
    pub loss: LossWeights,
    /// Remove Gaussians below `prune_opacity` every this many steps (0: never).
    pub prune_every: usize,
    pub prune_opacity: f32,
    /// Seed of the view order.
    pub seed: u64,
}

impl RefineOptions {
    /// Defaults for `steps` steps on a scene of the given camera extent.
    pub fn new(steps: usize, extent: f64) -> Self {
        Self {
            steps,
            lr: LearningRates::for_extent(extent),
            loss: LossWeights::default(),
            prune_every: 100,
            prune_opacity: 0.005,
            seed: 0,
        }
    }
}

/// Progress after a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineProgress {
    pub step: usize,
    pub total: usize,
    pub loss: f32,
    pub gaussians: usize,
}

/// What refinement produced.
#[derive(Clone, Debug)]
pub struct RefineResult {
    pub scene: GaussianSet,
    pub steps_done: usize,
    pub cancelled: bool,
    pub seconds: f64,
    /// Loss of each step.
    pub losses: Vec<f32>,
}

/// Column ranges of the parameter groups in the packed layout.
fn groups(sh_degree: u32) -> Vec<(usize, usize)> {
    let k = sh_coeff_count(sh_degree);
    let mut g = vec![(0, 3), (3, 6), (6, 10), (10, 11), (11, 14)];
    if k > 1 {
        g.push((14, 11 + 3 * k));
    }
    g
}

/// Refines `init` against `views`; stops early (keeping the progress so far) when `cancel` is set.
pub fn refine(
    init: &GaussianSet,
    views: &[RefineView],
    renderer: &dyn DifferentiableRenderer,
    opts: &RefineOptions,
    progress: &mut dyn FnMut(RefineProgress),
    cancel: &AtomicBool,
) -> Result<RefineResult> {
    let _span =
        tracing::info_span!("refine", gaussians = init.len(), views = views.len(), steps = opts.steps).entered();
    if views.is_empty() {
        candle_core::bail!("refinement needs at least one view");
    }
    let start = Instant::now();
    let device = Device::Cpu;
    let degree = init.sh_degree;
    let packed = ttt_raster::packed::pack(init, &device)?;
    let lrs = [opts.lr.means, opts.lr.log_scales, opts.lr.rotations, opts.lr.opacity, opts.lr.sh_dc, opts.lr.sh_rest];
    let params = groups(degree)
        .into_iter()
        .zip(lrs)
        .map(|((a, b), lr)| Ok((Var::from_tensor(&packed.narrow(1, a, b - a)?.contiguous()?)?, lr)))
        .collect::<Result<Vec<_>>>()?;
    let mut adam = Adam::new(params)?;
    let mut rng = SplitMix64::new(opts.seed);
    let mut order: Vec<usize> = Vec::new();
    let mut losses = Vec::with_capacity(opts.steps);
    let mut cancelled = false;
    for step in 0..opts.steps {
        if cancel.load(Ordering::Relaxed) {
            cancelled = true;
            break;
        }
        // A fresh shuffled pass over the views whenever the last one is used up.
        if order.is_empty() {
            order = (0..views.len()).collect();
            for i in (1..order.len()).rev() {
                order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
            }
        }
        let view = &views[order.pop().unwrap_or(0)];
        let tensors: Vec<&Tensor> = adam.params.iter().map(|p| p.var.as_tensor()).collect();
        let packed = Tensor::cat(&tensors, 1)?;
        let image = renderer.render(&packed, &view.camera, degree)?;
        let loss = weighted(&image, &view.image, &opts.loss)?;
        let grads = loss.backward()?;
        adam.step(&grads)?;
        let value = loss.to_scalar::<f32>()?;
        losses.push(value);
        if opts.prune_every > 0 && (step + 1) % opts.prune_every == 0 && step + 1 < opts.steps {
            prune(&mut adam, opts.prune_opacity)?;
        }
        let n = adam.params[0].var.as_tensor().dim(0)?;
        tracing::debug!(step, loss = value, gaussians = n, "refine step");
        progress(RefineProgress { step: step + 1, total: opts.steps, loss: value, gaussians: n });
    }
    let tensors: Vec<&Tensor> = adam.params.iter().map(|p| p.var.as_tensor()).collect();
    let scene = ttt_raster::packed::unpack(&Tensor::cat(&tensors, 1)?, degree)?;
    let seconds = start.elapsed().as_secs_f64();
    tracing::info!(steps = losses.len(), seconds, gaussians = scene.len(), "refined");
    Ok(RefineResult { scene, steps_done: losses.len(), cancelled, seconds, losses })
}

/// Drops Gaussians whose opacity fell below `threshold` (keeps at least one).
fn prune(adam: &mut Adam, threshold: f32) -> Result<()> {
    let logits: Vec<f32> = adam.params[3].var.as_tensor().squeeze(D::Minus1)?.to_vec1()?;
    let cut = ttt_scene::gaussians::logit(threshold);
    let mut keep: Vec<u32> = (0..logits.len() as u32).filter(|&i| logits[i as usize] >= cut).collect();
    if keep.len() == logits.len() {
        return Ok(());
    }
    if keep.is_empty() {
        keep.push(0);
    }
    tracing::debug!(before = logits.len(), after = keep.len(), "pruned by opacity");
    let idx = Tensor::new(keep.as_slice(), &Device::Cpu)?;
    adam.select_rows(&idx)
}
