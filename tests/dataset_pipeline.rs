//! Datasets and the reconstruction pipeline on the real capture in
//! `../shared/data/colmap-figurine` (read in place, never copied) with the
//! parity fixture's small tttLRM weights.

use std::sync::Arc;

use ttt_datasets::prepare::{Normalization, PrepareOptions};
use ttt_datasets::{colmap, open_dataset, DatasetFormat};
use ttt_model::{ModelConfig, Schedule, StateDict, TttLrm};
use ttt_pipeline::reconstruct::{reconstruct, ReconstructOptions};
use ttt_raster::RenderSettings;
use ttt_scene::Resolution;
use ttt_studio_tests::{fixture, shared_data};

#[test]
fn binary_and_text_models_give_the_same_cameras() {
    let Some(root) = shared_data("colmap-figurine") else { return };
    let binary = open_dataset(&root).expect("reading the binary model");
    assert_eq!(binary.format, DatasetFormat::ColmapBinary);
    let text = colmap::read(&root.join("sparse_txt/0"), &root.join("images")).expect("reading the text model");
    assert_eq!(text.format, DatasetFormat::ColmapText);
    assert_eq!(binary.frames.len(), 23);
    assert_eq!(binary.frames, text.frames, "binary and text cameras differ");
    assert_eq!(binary.points.len(), 1443);
    assert_eq!(binary.points, text.points);
    // Sorted by name; per-image intrinsics and sizes (heights 656-662).
    assert!(binary.frames[0].image_path.ends_with("DSC_5283.jpg"));
    let heights: std::collections::BTreeSet<u32> = binary.frames.iter().map(|f| f.camera.height).collect();
    assert!(heights.len() > 1 && heights.iter().all(|h| (656..=662).contains(h)), "{heights:?}");
    for f in &binary.frames {
        let k = f.camera.intrinsics;
        assert_eq!(f.camera.width, 1000);
        assert!((k.cx - 500.0).abs() < 1e-3 && (k.cy - f.camera.height as f32 / 2.0).abs() < 1e-3);
        assert!(k.fx > 2000.0 && k.fx < 2120.0);
        assert!(f.distortion.is_none());
    }
    assert!(binary.warnings().is_empty());
    // The camera centres sit 5.4-6.0 units from the object (DATASET.md).
    let c = binary.frames[0].camera.center();
    assert!(c.length() > 1.0, "{c}");
}

#[test]
fn the_distorted_model_is_read_with_its_parameters_and_flagged() {
    let Some(root) = shared_data("colmap-figurine") else { return };
    let ds = colmap::read(&root.join("original_distorted_model/sparse/0"), &root.join("images"))
        .expect("reading the distorted model");
    assert_eq!(ds.frames.len(), 23);
    for f in &ds.frames {
        let d = f.distortion.as_ref().expect("SIMPLE_RADIAL has a distortion parameter");
        assert_eq!(d.model.name(), "SIMPLE_RADIAL");
        assert_eq!(d.params.len(), 1);
        assert!((-0.23..=0.14).contains(&d.params[0]), "{}", d.params[0]);
        assert_eq!((f.camera.width, f.camera.height), (3031, 2006));
        assert_eq!(f.camera.intrinsics.fx, f.camera.intrinsics.fy);
    }
    let w = ds.warnings();
    assert_eq!(w.len(), 1);
    assert!(w[0].contains("23 of 23") && w[0].contains("SIMPLE_RADIAL"), "{}", w[0]);
    // Its photos are not the undistorted images: the size check says so.
    let e = ttt_datasets::check_images(&ds).unwrap_err().to_string();
    assert!(e.contains("DSC_5283.jpg") && e.contains("1000x658") && e.contains("3031x2006"), "{e}");
}

fn fixture_model() -> Arc<TttLrm> {
    let dir = fixture("tttlrm-parity/full_sh0");
    let device = candle_core::Device::Cpu;
    let config = ModelConfig::from_file(&dir.join("config.json")).expect("fixture config");
    let weights = StateDict::load(&dir.join("weights.safetensors"), &device).expect("fixture weights");
    Arc::new(TttLrm::from_state_dict(config, &weights, &device).expect("fixture model"))
}

#[test]
fn reconstruction_lands_in_the_original_world_frame() {
    let Some(root) = shared_data("colmap-figurine") else { return };
    let ds = open_dataset(&root).unwrap();
    let model = fixture_model();
    for normalization in [Normalization::MeanCamera, Normalization::FirstCamera] {
        let opts = ReconstructOptions {
            prepare: PrepareOptions {
                resolution: Resolution::new(48, 32),
                views: Some(8),
                virtual_views: Some(4),
                normalization,
                holdout: true,
                seed: 3,
            },
            schedule: Schedule::Full,
            merge: None,
            prune: false,
            composite: None,
        };
        let rec = reconstruct(&model, &ds, &opts, &|_| {}).expect("reconstructing");
        let p = &rec.prepared;
        assert_eq!(p.tests.iter().map(|v| v.frame).collect::<Vec<_>>(), vec![0, 8, 16]);
        assert_eq!(p.inputs.len(), 8);
        assert!(p.inputs.iter().all(|v| v.frame % 8 != 0));
        assert_eq!(p.virtual_of.len(), 4);
        assert_eq!(rec.scene.len(), 4 * 32 * 48);
        // Rendering the normalised scene from the normalised camera and the
        // exported scene from the original camera must give the same picture.
        let settings = RenderSettings::WHITE;
        let view = &p.tests[1];
        let original = ttt_raster::cpu::render(&rec.scene, &view.camera, &settings);
        let inverse = ttt_datasets::prepare::SceneTransform { frame: p.transform.frame.inverse(), scale: 1.0 };
        let mut normalised = inverse.gaussians_to_original(&rec.scene);
        for (m, s) in normalised.means.iter_mut().zip(&mut normalised.log_scales) {
            *m = m.map(|v| v / p.transform.scale as f32);
            *s = s.map(|v| v - (p.transform.scale as f32).ln());
        }
        let cam_n = p.transform.camera_to_normalized(&view.camera);
        let again = ttt_raster::cpu::render(&normalised, &cam_n, &settings);
        let diff = original.mean_abs_rgb_diff(&again);
        assert!(diff < 2e-3, "{normalization:?}: mean |diff| {diff}");
        // And the scene sits where the cameras look: in front of the test camera.
        let in_front = rec.scene.means.iter().filter(|m| view.camera.to_camera(glam::Vec3::from(**m)).z > 0.0).count();
        assert!(in_front * 2 > rec.scene.len(), "{in_front} of {} in front", rec.scene.len());
    }
}

#[test]
fn streaming_with_one_chunk_matches_the_forward_pass() {
    let Some(root) = shared_data("colmap-figurine") else { return };
    let ds = open_dataset(&root).unwrap();
    let mut config = fixture_model().config.clone();
    config.miniupdate_views = 64;
    let dir = fixture("tttlrm-parity/full_sh0");
    let device = candle_core::Device::Cpu;
    let weights = StateDict::load(&dir.join("weights.safetensors"), &device).unwrap();
    let model = Arc::new(TttLrm::from_state_dict(config, &weights, &device).unwrap());
    let prepare = PrepareOptions {
        resolution: Resolution::new(48, 32),
        views: Some(6),
        virtual_views: None,
        normalization: Normalization::MeanCamera,
        holdout: true,
        seed: 0,
    };
    let run = |merge| {
        let opts = ReconstructOptions {
            prepare: prepare.clone(),
            schedule: Schedule::Full,
            merge,
            prune: false,
            composite: None,
        };
        reconstruct(&model, &ds, &opts, &|_| {}).unwrap().scene
    };
    let one_pass = run(None);
    let streamed = run(Some(ttt_model::MergePolicy::Regenerate));
    assert_eq!(one_pass.len(), streamed.len());
    let worst = one_pass
        .means
        .iter()
        .zip(&streamed.means)
        .map(|(a, b)| (0..3).map(|i| (a[i] - b[i]).abs()).fold(0.0f32, f32::max))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "max centre difference {worst}");
}

#[test]
fn a_stream_run_takes_new_settings_between_chunks() {
    use ttt_model::stream::StreamMode;
    use ttt_model::MergePolicy;
    use ttt_pipeline::streaming::{StreamRun, StreamSettings};
    let Some(root) = shared_data("colmap-figurine") else { return };
    let ds = open_dataset(&root).unwrap();
    let model = fixture_model();
    let prepare = PrepareOptions {
        resolution: Resolution::new(48, 32),
        views: Some(7),
        virtual_views: None,
        normalization: Normalization::MeanCamera,
        holdout: true,
        seed: 0,
    };
    let prepared = Arc::new(ttt_datasets::prepare::prepare(&ds, &prepare, &|_, _| {}).unwrap());
    let per_view = 32 * 48;
    let settings = StreamSettings { chunk: 2, policy: MergePolicy::PredictMerge, streaming: true, selective: None };
    let mut run = StreamRun::new(model.clone(), prepared.clone(), settings, StreamMode::Causal, None).unwrap();
    let first = run.step().unwrap().unwrap();
    assert_eq!((first.stats.chunk, first.stats.views, first.stats.gaussians), (1, 2, 2 * per_view));
    let plain_bytes = first.stats.state_bytes;
    // Three views per chunk and the selective update from the second chunk on.
    run.apply(StreamSettings { chunk: 3, selective: Some(0.5), ..settings }).unwrap();
    let second = run.step().unwrap().unwrap();
    assert_eq!((second.stats.views, second.stats.gaussians), (5, 5 * per_view));
    assert!(second.stats.state_bytes > plain_bytes, "the Fisher estimate and anchor count in the state");
    // Regenerate from the third chunk: every virtual view decoded from the final state.
    run.apply(StreamSettings { chunk: 3, policy: MergePolicy::Regenerate, ..settings }).unwrap();
    let third = run.step().unwrap().unwrap();
    assert_eq!(
        (third.stats.chunk, third.stats.views, third.stats.gaussians, third.stats.policy),
        (3, 7, 7 * per_view, MergePolicy::Regenerate)
    );
    assert!(run.is_finished() && run.step().unwrap().is_none());
    assert!(run.apply(StreamSettings { streaming: false, ..settings }).is_err(), "feed-forward needs a new run");

    // Feed-forward: one chunk of every view, the full schedule's Gaussians.
    let ff = StreamSettings { streaming: false, ..StreamSettings::default() };
    let mut run = StreamRun::new(model.clone(), prepared.clone(), ff, StreamMode::Causal, None).unwrap();
    let all = run.step().unwrap().unwrap();
    assert_eq!((all.stats.chunk, all.stats.views), (1, 7));
    let opts = ReconstructOptions { prepare, schedule: Schedule::Full, merge: None, prune: false, composite: None };
    let one_pass = reconstruct(&model, &ds, &opts, &|_| {}).unwrap();
    let in_original = prepared.transform.gaussians_to_original(&all.gaussians);
    let worst = one_pass
        .scene
        .means
        .iter()
        .zip(&in_original.means)
        .map(|(a, b)| (0..3).map(|i| (a[i] - b[i]).abs()).fold(0.0f32, f32::max))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "max centre difference {worst}");
}
