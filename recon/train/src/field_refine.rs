//! Test-time refinement of a triplane field: the planes and the MLP optimised
//! together (one packed vector, Adam) against posed views, as a NeRF is fitted,
//! starting from the field the triplane decoder read. Each step renders a
//! random subset of one view's rays with stratified samples (the volume
//! renderer's candle op) and takes the L2 loss against the view's pixels;
//! views are visited in a shuffled order, every view once per pass.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::{Device, Result, Tensor, Var};
use ttt_scene::camera::Camera;
use ttt_scene::demo::SplitMix64;
use ttt_scene::triplane::TriplaneField;

use crate::adam::Adam;

/// How a field refine runs.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldRefineOptions {
    pub steps: usize,
    /// Adam's learning rate for every value (planes and MLP), decayed to a tenth by the end.
    pub lr: f64,
    /// Rays a step renders (of one view).
    pub rays: usize,
    /// Stratified samples a ray.
    pub samples: usize,
    /// Steps between progress reports that carry the field.
    pub snapshot_every: usize,
    pub seed: u64,
}

impl FieldRefineOptions {
    /// `steps` steps of 4096 rays at 48 samples, learning rate 5e-3 (to a tenth, cosine).
    pub fn new(steps: usize) -> Self {
        Self { steps, lr: 5e-3, rays: 4096, samples: 48, snapshot_every: 25, seed: 0 }
    }
}

/// One view to fit: its camera in the field's frame and its row-major RGB in [0, 1].
pub struct FieldTarget<'a> {
    pub camera: Camera,
    pub rgb: &'a [f32],
}

/// Progress of a field refine: every step, with the field every `snapshot_every` steps and
/// at the end.
pub struct FieldRefineProgress {
    pub step: usize,
    pub total: usize,
    pub seconds: f64,
    /// The step's loss (mean squared error over its rays).
    pub loss: f64,
    pub field: Option<TriplaneField>,
}

/// Refines `field` against `targets`; returns the field after the steps done (all of them,
/// or those before `cancel` was set).
pub fn refine_field(
    field: &TriplaneField,
    targets: &[FieldTarget],
    opts: &FieldRefineOptions,
    progress: &mut dyn FnMut(FieldRefineProgress),
    cancel: &AtomicBool,
) -> Result<(TriplaneField, usize)> {
    if targets.is_empty() {
        candle_core::bail!("no views to refine the field against");
    }
    for (i, t) in targets.iter().enumerate() {
        let want = 3 * (t.camera.width * t.camera.height) as usize;
        if t.rgb.len() != want {
            candle_core::bail!("view {i}: {} values for a {}x{} camera", t.rgb.len(), t.camera.width, t.camera.height);
        }
    }
    let (r, c, h, e) = (field.resolution, field.channels, field.mlp.hidden, field.extent);
    let shell = field.shell;
    let device = Device::Cpu;
    let packed = Var::from_tensor(&Tensor::new(field.packed().as_slice(), &device)?)?;
    let mut adam = Adam::new(vec![(packed.clone(), opts.lr)])?;
    let mut rng = SplitMix64::new(opts.seed ^ 0x7269_706C);
    let mut order: Vec<usize> = Vec::new();
    let start = Instant::now();
    let mut done = 0;
    for step in 1..=opts.steps {
        if cancel.load(Ordering::Relaxed) {
            break;
        }
        if order.is_empty() {
            order = (0..targets.len()).collect();
            for i in (1..order.len()).rev() {
                order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
            }
        }
        let target = &targets[order.pop().expect("refilled above")];
        let n = (target.camera.width * target.camera.height) as usize;
        let pixels: Vec<u32> = (0..opts.rays.min(n)).map(|_| (rng.next_u64() % n as u64) as u32).collect();
        let truth: Vec<f32> =
            pixels.iter().flat_map(|&p| target.rgb[3 * p as usize..3 * p as usize + 3].to_vec()).collect();
        let truth = Tensor::from_vec(truth, (pixels.len(), 3), &device)?;
        let op = ttt_volume::RenderFieldOp {
            camera: target.camera,
            settings: ttt_volume::VolumeSettings {
                samples: opts.samples,
                shell_samples: opts.samples / 3,
                stratified: Some(opts.seed.wrapping_add(step as u64)),
                ..ttt_volume::VolumeSettings::WHITE
            },
            resolution: r,
            channels: c,
            hidden: h,
            extent: e,
            shell,
            pixels: Some(std::sync::Arc::new(pixels)),
        };
        let img = ttt_volume::render_packed(packed.as_tensor(), op)?;
        let loss = (img - truth)?.sqr()?.mean_all()?;
        let grads = loss.backward()?;
        // Cosine from lr to a tenth of it.
        let t = (step - 1) as f64 / opts.steps.max(1) as f64;
        let scale = 0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
        adam.step_scaled(&grads, scale, 1.0)?;
        done = step;
        let snapshot = step % opts.snapshot_every.max(1) == 0 || step == opts.steps;
        let field = if snapshot { Some(unpack(&packed, r, c, h, e)?.with_shell(shell)) } else { None };
        progress(FieldRefineProgress {
            step,
            total: opts.steps,
            seconds: start.elapsed().as_secs_f64(),
            loss: loss.to_scalar::<f32>()? as f64,
            field,
        });
    }
    Ok((unpack(&packed, r, c, h, e)?.with_shell(shell), done))
}

fn unpack(packed: &Var, r: usize, c: usize, h: usize, e: f32) -> Result<TriplaneField> {
    Ok(TriplaneField::from_packed(&packed.as_tensor().to_vec1::<f32>()?, r, c, h, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A field refined against renders of another field comes closer to them: the loss
    /// over every pixel of every view drops, and Cancel stops it with the steps kept.
    #[test]
    fn refining_fits_the_views_and_cancel_keeps_the_steps_done() {
        let want = TriplaneField::sphere(8, 4, 8, 0.5, 1);
        let mut start = want.clone();
        // Another colour and a smaller sphere.
        start.mlp.b2[1] += 2.0;
        start.mlp.b1[0] *= 0.5;
        let cams: Vec<Camera> = (0..4)
            .map(|i| {
                let a = i as f32 * 1.5;
                Camera::look_at(
                    16,
                    12,
                    0.8,
                    glam::Vec3::new(2.6 * a.sin(), 0.4, -2.6 * a.cos()),
                    glam::Vec3::ZERO,
                    glam::Vec3::NEG_Y,
                )
            })
            .collect();
        let images: Vec<Vec<f32>> = cams
            .iter()
            .map(|c| ttt_volume::render(&want, c, &ttt_volume::VolumeSettings::WHITE).into_iter().flatten().collect())
            .collect();
        let targets: Vec<FieldTarget> =
            cams.iter().zip(&images).map(|(c, rgb)| FieldTarget { camera: *c, rgb }).collect();
        let error = |f: &TriplaneField| -> f64 {
            cams.iter()
                .zip(&images)
                .map(|(c, rgb)| {
                    let got: Vec<f32> =
                        ttt_volume::render(f, c, &ttt_volume::VolumeSettings::WHITE).into_iter().flatten().collect();
                    got.iter().zip(rgb).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>()
                })
                .sum()
        };
        let opts = FieldRefineOptions { rays: 128, samples: 24, snapshot_every: 10, ..FieldRefineOptions::new(60) };
        let mut snapshots = 0;
        let (refined, steps) = refine_field(
            &start,
            &targets,
            &opts,
            &mut |p| snapshots += p.field.is_some() as usize,
            &AtomicBool::new(false),
        )
        .unwrap();
        assert_eq!((steps, snapshots), (60, 6));
        let (before, after) = (error(&start), error(&refined));
        assert!(after < 0.5 * before, "the error went from {before} to {after}");
        let cancel = AtomicBool::new(false);
        let (_, steps) = refine_field(
            &start,
            &targets,
            &opts,
            &mut |p| {
                if p.step == 5 {
                    cancel.store(true, Ordering::Relaxed);
                }
            },
            &cancel,
        )
        .unwrap();
        assert_eq!(steps, 5);
    }
}
