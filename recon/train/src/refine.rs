//! Test-time refinement: Adam on the Gaussian parameters against posed
//! images for a number of steps (the paper's post-optimisation), with
//! per-parameter learning rates, 3DGS's adaptive density control
//! (`crate::densify`), an SH degree that grows during the run, opacity
//! pruning, progress with periodic snapshots of the scene, and cancellation.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Result, Tensor, Var, D};

pub use ttt_raster::diff::DifferentiableRenderer;

use super::adam::Adam;
use super::densify::{densify, reset_opacity, DensifyOptions};
use super::exposure::ViewExposure;
use super::losses::{weighted, LossWeights};
use ttt_raster::diff::ScreenGradients;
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

/// The opacity regulariser's weight in the densifying recipe: over five
/// seeds of the view order on the real capture, with `EXPOSURE_LR`, 1000
/// steps ended 0.8 dB above the recipe without either, higher on every seed
/// (docs/benchmarks.md).
pub const OPACITY_REG: f64 = 0.01;

/// The per-view exposures' learning rate in the densifying recipe (see `OPACITY_REG`).
pub const EXPOSURE_LR: f64 = 0.005;

/// How to refine.
#[derive(Clone, Debug, PartialEq)]
pub struct RefineOptions {
    pub steps: usize,
    pub lr: LearningRates,
    pub loss: LossWeights,
    /// Remove Gaussians below `prune_opacity` every this many steps (0: never).
    pub prune_every: usize,
    pub prune_opacity: f32,
    /// Seed of the view order (and of the split samples).
    pub seed: u64,
    /// Spread of the cameras (what the centre rate and the densification's sizes are relative to).
    pub extent: f64,
    /// Clone, split, prune and reset as 3DGS does; `None` keeps the count (but for `prune_every`).
    pub densify: Option<DensifyOptions>,
    /// Raise the SH degree used in the renders by one every this many steps,
    /// from 0 to the scene's degree (3DGS: 1000); 0 uses the scene's degree throughout.
    pub sh_degree_every: usize,
    /// Progress carries a copy of the scene every this many steps (0: never).
    pub snapshot_every: usize,
    /// The centres' learning rate decays exponentially to this fraction of
    /// `lr.means` by the last step (3DGS: 0.01); 1 keeps it constant.
    pub means_lr_final: f64,
    /// Weight of the mean opacity added to the loss (3DGS-MCMC's opacity
    /// regulariser: Gaussians that do not earn their opacity fade and are
    /// pruned); 0 turns it off.
    pub opacity_reg: f64,
    /// Learning rate of a per-view affine colour (`crate::exposure`: the
    /// captures' changing exposure and white balance); 0 turns it off.
    pub exposure_lr: f64,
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
            extent,
            densify: None,
            sh_degree_every: 0,
            snapshot_every: 0,
            means_lr_final: 1.0,
            opacity_reg: 0.0,
            exposure_lr: 0.0,
        }
    }

    /// The full 3DGS recipe for `steps` steps: densification on (it prunes by
    /// itself), the SH degree growing over the first half of the run, in runs
    /// under 3000 steps twice 3DGS's learning rates (tuned for 30000 steps; on
    /// the real capture twice them gained 0.8 dB in 600 steps), the opacity
    /// regulariser and per-view exposures.
    pub fn densifying(steps: usize, extent: f64) -> Self {
        let mut lr = LearningRates::for_extent(extent);
        if steps < 3000 {
            for v in
                [&mut lr.means, &mut lr.log_scales, &mut lr.rotations, &mut lr.opacity, &mut lr.sh_dc, &mut lr.sh_rest]
            {
                *v *= 2.0;
            }
        }
        Self {
            lr,
            densify: Some(DensifyOptions::for_steps(steps)),
            prune_every: 0,
            sh_degree_every: (steps / 6).clamp(1, 1000),
            means_lr_final: 0.01,
            opacity_reg: OPACITY_REG,
            exposure_lr: EXPOSURE_LR,
            ..Self::new(steps, extent)
        }
    }
}

/// Progress after a step.
#[derive(Clone, Debug, PartialEq)]
pub struct RefineProgress {
    pub step: usize,
    pub total: usize,
    pub loss: f32,
    pub gaussians: usize,
    /// Seconds since the start.
    pub seconds: f64,
    /// The scene after this step, every `snapshot_every` steps.
    pub scene: Option<GaussianSet>,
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
    /// The learnt exposure of each input view, `[gain r, g, b, bias r, g, b]` (empty when off).
    pub exposures: Vec<[f32; 6]>,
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
    let mut split_rng = SplitMix64::new(opts.seed ^ 0x5EED_5711);
    let mut order: Vec<usize> = Vec::new();
    let mut losses = Vec::with_capacity(opts.steps);
    let mut cancelled = false;
    let mut screen = opts.densify.map(|_| Arc::new(ScreenGradients::new(init.len())));
    let mut exposure =
        if opts.exposure_lr > 0.0 { Some(ViewExposure::new(views.len(), opts.exposure_lr)?) } else { None };
    let mut active_degree = if opts.sh_degree_every > 0 { 0 } else { degree };
    let current = |adam: &Adam| -> Result<GaussianSet> {
        let tensors: Vec<&Tensor> = adam.params.iter().map(|p| p.var.as_tensor()).collect();
        ttt_raster::packed::unpack(&Tensor::cat(&tensors, 1)?, degree)
    };
    for step in 0..opts.steps {
        if cancel.load(Ordering::Relaxed) {
            cancelled = true;
            break;
        }
        if opts.sh_degree_every > 0 && step > 0 && step.is_multiple_of(opts.sh_degree_every) {
            active_degree = (active_degree + 1).min(degree);
        }
        // A fresh shuffled pass over the views whenever the last one is used up.
        if order.is_empty() {
            order = (0..views.len()).collect();
            for i in (1..order.len()).rev() {
                order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
            }
        }
        let index = order.pop().unwrap_or(0);
        let view = &views[index];
        let t = step as f64 / opts.steps.saturating_sub(1).max(1) as f64;
        adam.params[0].lr = opts.lr.means * opts.means_lr_final.max(1e-12).powf(t);
        let tensors: Vec<&Tensor> = adam.params.iter().map(|p| p.var.as_tensor()).collect();
        let packed = Tensor::cat(&tensors, 1)?;
        let image = renderer.render_tracked(&packed, &view.camera, degree, active_degree, screen.clone())?;
        let image = match &exposure {
            Some(e) => e.apply(&image, index)?,
            None => image,
        };
        let loss = regularised(weighted(&image, &view.image, &opts.loss)?, &adam, opts)?;
        let grads = loss.backward()?;
        adam.step(&grads)?;
        if let Some(e) = &mut exposure {
            e.step(&grads)?;
        }
        let value = loss.to_scalar::<f32>()?;
        losses.push(value);
        let done = step + 1;
        if opts.prune_every > 0 && done.is_multiple_of(opts.prune_every) && done < opts.steps {
            prune(&mut adam, opts.prune_opacity)?;
        }
        if let (Some(d), Some(acc)) = (&opts.densify, &screen) {
            if d.densifies_at(done) && done < opts.steps {
                let (sums, counts) = acc.snapshot();
                // Oversized Gaussians are pruned once opacities have been reset (3DGS).
                let prune_large = d.reset_every > 0 && done > d.reset_every;
                let r = densify(&mut adam, &sums, &counts, opts.extent as f32, d, prune_large, &mut split_rng)?;
                tracing::debug!(step = done, ?r, "densified");
                screen = Some(Arc::new(ScreenGradients::new(r.after)));
            }
            if d.resets_at(done) && done < opts.steps {
                reset_opacity(&mut adam, 0.01)?;
            }
        }
        let n = adam.params[0].var.as_tensor().dim(0)?;
        tracing::debug!(step, loss = value, gaussians = n, "refine step");
        let snapshot = opts.snapshot_every > 0 && (done.is_multiple_of(opts.snapshot_every) || done == opts.steps);
        progress(RefineProgress {
            step: done,
            total: opts.steps,
            loss: value,
            gaussians: n,
            seconds: start.elapsed().as_secs_f64(),
            scene: if snapshot { Some(current(&adam)?) } else { None },
        });
    }
    let scene = current(&adam)?;
    let seconds = start.elapsed().as_secs_f64();
    tracing::info!(steps = losses.len(), seconds, gaussians = scene.len(), "refined");
    let exposures = match &exposure {
        Some(e) => (0..views.len()).map(|v| e.values(v)).collect::<Result<Vec<_>>>()?,
        None => Vec::new(),
    };
    Ok(RefineResult { scene, steps_done: losses.len(), cancelled, seconds, losses, exposures })
}

/// `loss` plus the opacity regulariser of `opts` on the current parameters.
fn regularised(mut loss: Tensor, adam: &Adam, opts: &RefineOptions) -> Result<Tensor> {
    if opts.opacity_reg > 0.0 {
        let opacity = ttt_model::layers::sigmoid(adam.params[3].var.as_tensor())?.mean_all()?;
        loss = (loss + (opacity * opts.opacity_reg)?)?;
    }
    Ok(loss)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Two Gaussians' parameter groups (means, log-scales, rotations, opacity logits, SH DC).
    fn two(opacities: [f32; 2]) -> Adam {
        let dev = Device::Cpu;
        let logits: Vec<f32> = opacities.iter().map(|&o| ttt_scene::gaussians::logit(o)).collect();
        let groups = [
            Tensor::zeros((2, 3), candle_core::DType::F32, &dev),
            Tensor::zeros((2, 3), candle_core::DType::F32, &dev),
            Tensor::from_vec([1.0f32, 0.0, 0.0, 0.0].repeat(2), (2, 4), &dev),
            Tensor::from_vec(logits, (2, 1), &dev),
            Tensor::zeros((2, 3), candle_core::DType::F32, &dev),
        ];
        Adam::new(groups.into_iter().map(|t| (Var::from_tensor(&t.unwrap()).unwrap(), 1e-2)).collect()).unwrap()
    }

    /// Gradient of `regularised(0)` with respect to parameter group `i` (`None`: not in the graph).
    fn reg_grad(adam: &Adam, opts: &RefineOptions, i: usize) -> Option<Vec<f32>> {
        let zero = Tensor::new(0.0f32, &Device::Cpu).unwrap();
        let loss = regularised(zero, adam, opts).unwrap();
        let grads = loss.backward().unwrap();
        grads.get(adam.params[i].var.as_tensor()).map(|g| g.flatten_all().unwrap().to_vec1().unwrap())
    }

    #[test]
    fn opacity_regulariser_pulls_opacity_down_as_its_formula_says() {
        let adam = two([0.5, 0.9]);
        let opts = RefineOptions { opacity_reg: 0.02, ..RefineOptions::new(10, 2.0) };
        // d/dlogit of w * mean(sigmoid) = w * s (1 - s) / N.
        let g = reg_grad(&adam, &opts, 3).expect("the opacity logits get a gradient");
        for (gi, s) in g.iter().zip([0.5f32, 0.9]) {
            let want = 0.02 * s * (1.0 - s) / 2.0;
            assert!((gi - want).abs() < 1e-7, "opacity gradient {gi} against {want}");
        }
        // No other group is touched.
        for i in [0, 1, 2, 4] {
            assert!(reg_grad(&adam, &opts, i).is_none_or(|g| g.iter().all(|&v| v == 0.0)), "group {i}");
        }
        // Off by default: the loss passes through untouched.
        let plain = RefineOptions::new(10, 2.0);
        let loss = regularised(Tensor::new(0.25f32, &Device::Cpu).unwrap(), &adam, &plain).unwrap();
        assert_eq!(loss.to_scalar::<f32>().unwrap(), 0.25);
        assert_eq!(plain.opacity_reg, 0.0);
    }
}
