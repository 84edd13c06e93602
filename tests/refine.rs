//! Refinement through the differentiable rasterizer on the real capture
//! (`../shared/data/colmap-figurine`, read in place), starting from its
//! COLMAP points (alone or with fill points): held-out PSNR must rise;
//! cancellation stops early.

use std::sync::atomic::{AtomicBool, Ordering};

use ttt_datasets::open_dataset;
use ttt_datasets::prepare::{prepare, PrepareOptions};
use ttt_raster::diff::CpuDiffRenderer;
use ttt_raster::RenderSettings;
use ttt_scene::metrics::psnr;
use ttt_scene::{GaussianSet, Resolution};
use ttt_studio_tests::shared_data;
use ttt_train::init::gaussians_from_points;
use ttt_train::{refine, RefineOptions, RefineView};

fn mean_psnr(scene: &GaussianSet, views: &[ttt_datasets::prepare::PreparedView]) -> f64 {
    views
        .iter()
        .map(|v| {
            let img = ttt_raster::cpu::render(scene, &v.camera, &RenderSettings::WHITE);
            let r: Vec<f32> = img.rgb.iter().flatten().copied().collect();
            psnr(&r, v.rgb.as_raw())
        })
        .sum::<f64>()
        / views.len() as f64
}

/// The figurine at 96x64 (when `../shared/data` is there): the dataset, its
/// prepared views and the inputs as refinement targets.
fn figurine() -> Option<(ttt_datasets::Dataset, ttt_datasets::prepare::PreparedScene, Vec<RefineView>)> {
    let root = shared_data("colmap-figurine")?;
    let ds = open_dataset(&root).unwrap();
    let opts = PrepareOptions { resolution: Resolution::new(96, 64), ..PrepareOptions::default() };
    let prepared = prepare(&ds, &opts, &|_, _| {}).unwrap();
    let views = ttt_train::held_out::refine_targets(&prepared.inputs, None).unwrap();
    Some((ds, prepared, views))
}

#[test]
fn refining_colmap_points_raises_held_out_psnr() {
    let Some((ds, prepared, views)) = figurine() else { return };
    let init = gaussians_from_points(&ds.points, 0);
    assert_eq!(init.len(), 1443);
    let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
    let mut steps_seen = 0;
    let cancel = AtomicBool::new(false);
    let result =
        refine(&init, &views, &renderer, &RefineOptions::new(60, 6.0), &mut |p| steps_seen = p.step, &cancel).unwrap();
    assert_eq!((result.steps_done, steps_seen, result.cancelled), (60, 60, false));
    let (before, after) = (mean_psnr(&init, &prepared.tests), mean_psnr(&result.scene, &prepared.tests));
    eprintln!("held-out PSNR {before:.2} -> {after:.2} dB");
    assert!(after > before + 3.0, "refinement must raise held-out PSNR clearly: {before:.2} -> {after:.2}");
    let (first, last) = (result.losses[..5].iter().sum::<f32>(), result.losses[55..].iter().sum::<f32>());
    assert!(last < first, "the training loss falls");

    // Cancelling from the progress callback stops after that step, with what was done kept.
    let cancel = AtomicBool::new(false);
    let stopped = refine(
        &init,
        &views,
        &renderer,
        &RefineOptions::new(50, 6.0),
        &mut |p| {
            if p.step == 3 {
                cancel.store(true, Ordering::Relaxed);
            }
        },
        &cancel,
    )
    .unwrap();
    assert!(stopped.cancelled);
    assert_eq!(stopped.steps_done, 3);
    assert_ne!(stopped.scene, init);
}

/// The 3DGS recipe (densification, a growing SH degree, a decaying centre
/// rate) on the same points and views: the set grows, snapshots come every
/// `snapshot_every` steps, and after the same steps it scores above the
/// fixed-count refine (at this size: 16.7 against 15.3 dB with the opacity
/// regulariser and exposures).
#[test]
fn densifying_refine_grows_the_set_and_beats_the_fixed_count() {
    let Some((ds, prepared, views)) = figurine() else { return };
    let init = gaussians_from_points(&ds.points, 3);
    let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
    let steps = 300;
    let extent = ttt_train::held_out::camera_extent(&views);
    let cancel = AtomicBool::new(false);
    let mut snapshots = Vec::new();
    let dense_opts = RefineOptions { snapshot_every: 100, ..RefineOptions::densifying(steps, extent) };
    let dense = refine(
        &init,
        &views,
        &renderer,
        &dense_opts,
        &mut |p| {
            if let Some(s) = &p.scene {
                snapshots.push((p.step, s.len()));
            }
        },
        &cancel,
    )
    .unwrap();
    let fixed = refine(&init, &views, &renderer, &RefineOptions::new(steps, extent), &mut |_| {}, &cancel).unwrap();
    assert_eq!(snapshots.iter().map(|s| s.0).collect::<Vec<_>>(), [100, 200, 300]);
    assert!(dense.scene.len() > 2 * init.len(), "densification grows the set: {} -> {}", init.len(), dense.scene.len());
    let (d, f) = (mean_psnr(&dense.scene, &prepared.tests), mean_psnr(&fixed.scene, &prepared.tests));
    eprintln!("held-out PSNR after {steps} steps: densifying {d:.2} dB, fixed count {f:.2} dB");
    assert!(d > f, "densification must pay off: {d:.2} vs {f:.2} dB");
}

/// Fill points where the input views agree on the colour cover the desk and
/// walls that COLMAP's points miss: the start scores far above the points alone
/// on the held-out views (at this size 12.5 against 7.2 dB when written), and
/// after the same densifying refine it is still well ahead (18.0 against 15.2
/// dB; 18.4 against 14.8 before the opacity regulariser and exposures).
#[test]
fn fill_points_start_above_the_sparse_points_alone() {
    let Some((ds, prepared, views)) = figurine() else { return };
    let fill = ttt_train::fill::FillOptions::default();
    let (filled, count) = ttt_train::fill::filled_start(&prepared.inputs, &ds.points, 3, &fill);
    let sparse = gaussians_from_points(&ds.points, 3);
    assert_eq!(filled.len(), sparse.len() + count);
    assert!(count > 1000, "the views agree on {count} fill points");
    let (s0, f0) = (mean_psnr(&sparse, &prepared.tests), mean_psnr(&filled, &prepared.tests));
    eprintln!("held-out PSNR of the start: sparse points {s0:.2} dB, with fill {f0:.2} dB");
    assert!(f0 > s0 + 2.0, "the fill must cover the background: {s0:.2} vs {f0:.2} dB");
    let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
    let opts = RefineOptions::densifying(200, ttt_train::held_out::camera_extent(&views));
    let cancel = AtomicBool::new(false);
    let run = |init: &GaussianSet| refine(init, &views, &renderer, &opts, &mut |_| {}, &cancel).unwrap().scene;
    let (s1, f1) = (mean_psnr(&run(&sparse), &prepared.tests), mean_psnr(&run(&filled), &prepared.tests));
    eprintln!("after 200 steps: sparse points {s1:.2} dB, with fill {f1:.2} dB");
    assert!(f1 > s1 + 1.5, "the filled start must stay ahead: {s1:.2} vs {f1:.2} dB");
}

/// Per-view exposure compensation on a scene with known truth: eight views of
/// a random scene on black, one photographed at 0.8x and one at 1.2x (so the
/// views' mean exposure is the truth's). Refining the truth's geometry from grey
/// with the exposures learnt recovers those two gains (and leaves the others
/// near 0), and the colours it learns are the truth's: an unseen view renders
/// within 1% of it (41.6 dB when written). The refine without exposures is
/// run beside it as a check of the setup: here, where every Gaussian is seen
/// by the dark and the bright view alike, their average is the truth and it
/// does as well (45.5 dB); on the real capture the exposures change with the
/// part of the scene in view (docs/benchmarks.md).
#[test]
fn learnt_exposures_recover_the_photos_gains_and_keep_the_scene() {
    use candle_core::{Device, Tensor};
    use glam::Vec3;
    let truth = ttt_scene::demo::random_scene(120, 0, 11);
    let renderer = CpuDiffRenderer { settings: RenderSettings::default() };
    let ring = |a: f32| {
        ttt_scene::Camera::look_at(48, 32, 0.9, Vec3::new(6.0 * a.cos(), 1.0, 6.0 * a.sin()), Vec3::ZERO, Vec3::NEG_Y)
    };
    let gains = [1.0f32, 1.0, 0.8, 1.0, 1.0, 1.2, 1.0, 1.0];
    let views: Vec<RefineView> = gains
        .iter()
        .enumerate()
        .map(|(i, &g)| {
            let camera = ring(i as f32 * std::f32::consts::TAU / 8.0);
            let img = ttt_raster::cpu::render(&truth, &camera, &renderer.settings);
            let rgb: Vec<f32> = img.rgb.iter().flatten().map(|c| (c * g).min(1.0)).collect();
            RefineView { camera, image: Tensor::from_vec(rgb, (32, 48, 3), &Device::Cpu).unwrap() }
        })
        .collect();
    let unseen = ring(0.3);
    let render = |s: &GaussianSet| -> Vec<f32> {
        ttt_raster::cpu::render(s, &unseen, &renderer.settings).rgb.into_iter().flatten().collect()
    };
    let truth_img = render(&truth);
    let grey = GaussianSet { sh: vec![[0.0; 3]; truth.sh.len()], ..truth.clone() };
    let cancel = AtomicBool::new(false);
    let run = |exposure_lr: f64| {
        let mut opts = RefineOptions { prune_every: 0, exposure_lr, ..RefineOptions::new(600, 12.0) };
        opts.lr.sh_dc = 0.02;
        refine(&grey, &views, &renderer, &opts, &mut |_| {}, &cancel).unwrap()
    };
    let (with, without) = (run(0.01), run(0.0));
    assert!(without.exposures.is_empty());
    assert_eq!(with.exposures.len(), 8);
    for (i, (e, g)) in with.exposures.iter().zip(gains).enumerate() {
        let gain = e[..3].iter().sum::<f32>() / 3.0;
        let bias = e[3..].iter().sum::<f32>() / 3.0;
        eprintln!("view {i}: learnt gain {gain:+.3} (photographed at {g}), bias {bias:+.3}");
        assert!((gain - (g - 1.0)).abs() < 0.05, "view {i}: gain {gain:+.3} for a photo at {g}x");
        assert!(bias.abs() < 0.03, "view {i}: bias {bias:+.3}");
    }
    let (p_grey, p_with, p_without) = (
        psnr(&render(&grey), &truth_img),
        psnr(&render(&with.scene), &truth_img),
        psnr(&render(&without.scene), &truth_img),
    );
    eprintln!("unseen view against the truth: grey start {p_grey:.2} dB, {p_with:.2} dB with exposures, {p_without:.2} without");
    assert!(p_with > 38.0 && p_with > p_grey + 15.0, "the colours are the truth's: {p_grey:.2} -> {p_with:.2} dB");
    assert!(p_without > 38.0, "the setup: the plain refine learns the colours too ({p_without:.2} dB)");
}
