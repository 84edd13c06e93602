//! The streaming workbench, headless: the real stream worker with the bundled
//! model on the bundled scene (assets/scenes/procedural-objects), driven by
//! clicking the panel's buttons, and snapshots of its states against
//! `screenshots/` (run with `UPDATE_SNAPSHOTS=1` after an intended change).

mod snapshot_support;

use std::path::PathBuf;

use egui_kittest::kittest::{NodeT, Queryable};
use egui_kittest::Harness;
use snapshot_support::{harness_sized, options, wait_for_load, wait_until};
use ttt_model::MergePolicy;
use ttt_process::models::ModelChoice;
use ttt_studio::{StudioApp, StudioOptions};
use ttt_ui::stream_controls::{Decoder, StreamAction};

/// Large enough for the side panel, the plots panel and the thumbnail strip.
const SIZE: [f32; 2] = [1400.0, 900.0];

/// 12 frames; every 8th (0 and 8) held out, so 10 input views.
const INPUTS: usize = 10;

/// The app with the bundled scene opened in the workbench (nothing streamed yet).
fn opened() -> Harness<'static, StudioApp> {
    // Relative path: the status line, and so the snapshots, stay independent of the checkout.
    let scene = PathBuf::from("../assets/scenes/procedural-objects");
    assert!(scene.is_dir(), "run from the tests/ crate folder (cargo test does)");
    let mut h = harness_sized(StudioOptions { open: Some(scene), hide_frame_time: true, ..Default::default() }, SIZE);
    wait_for_load(&mut h);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    let status = h.state().workbench().status();
    assert!(status.open && status.views_done == 0 && status.total_views == INPUTS, "{status:?}");
    assert!(h.state().scene().is_none(), "nothing is reconstructed before Play or Step");
    h
}

/// Clicks the button (or else the one widget) labelled `label`.
fn click(h: &mut Harness<'static, StudioApp>, label: &str) {
    match h.query_by_role_and_label(egui::accesskit::Role::Button, label) {
        Some(button) => button.click(),
        None => h.get_by_label(label).click(),
    }
    h.step();
}

/// Waits until the workbench is idle (no chunk in flight, not playing).
fn wait_idle(h: &mut Harness<'static, StudioApp>) {
    wait_until(h, 120, "the stream", |app| !app.workbench().is_active());
}

fn views_done(h: &Harness<'static, StudioApp>) -> usize {
    h.state().workbench().status().views_done
}

/// Switching to Feed-forward while the set is still being prepared restarts
/// the run before the open is answered; the window must still finish
/// loading (it used to wait on "Loading..." forever) and stream feed-forward.
#[test]
fn toggling_feed_forward_while_the_set_is_prepared_still_opens_it() {
    let scene = PathBuf::from("../assets/scenes/procedural-objects");
    let opts = StudioOptions { open: Some(scene), hide_frame_time: true, ..Default::default() };
    // Toggled before the first frame, so the window cannot have folded in the open's answer
    // yet, however fast the worker prepares the set (after a frame it sometimes had).
    let mut h = Harness::builder().with_size(SIZE).wgpu().build_eframe(move |cc| {
        let mut app = StudioApp::new(cc, opts);
        assert!(app.is_loading());
        app.workbench_mut().settings.streaming = false;
        app.workbench_mut().act(StreamAction::Restart);
        app
    });
    wait_for_load(&mut h);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    click(&mut h, "Step");
    wait_idle(&mut h);
    assert_eq!(views_done(&h), INPUTS, "the restart's feed-forward setting applies: every view in one chunk");
}

/// The same set opened with a checkpoint that fails to load, then reopened
/// with the bundled model before that failure is folded in: the failure of
/// the superseded worker must not show (it used to, and stayed up after the
/// new worker opened the set). The channel-level test in stream_process.rs
/// pins the ordering; this one checks what the window ends with.
#[test]
fn a_superseded_failure_leaves_no_error_once_the_set_opens() {
    let dir = std::env::temp_dir().join(format!("ttt-workbench-badckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let weights = dir.join("model.safetensors");
    std::fs::write(&weights, b"not a checkpoint").unwrap();
    std::fs::write(dir.join("config.json"), b"{}").unwrap();
    let scene = PathBuf::from("../assets/scenes/procedural-objects");
    let mut h = harness_sized(StudioOptions { hide_frame_time: true, ..Default::default() }, SIZE);
    h.state_mut().workbench_mut().set_model(ModelChoice::Checkpoint { weights, config: None });
    h.state_mut().open(scene.clone());
    h.state_mut().workbench_mut().set_model(ModelChoice::Bundled);
    h.state_mut().open(scene);
    wait_for_load(&mut h);
    // Let every reply of the first worker arrive and be folded in.
    for _ in 0..30 {
        h.step();
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    assert!(h.state().error().is_none(), "stale error: {:?}", h.state().error());
    assert!(h.state().workbench().status().open);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn step_pushes_one_chunk_and_shows_its_gaussians() {
    let mut h = opened();
    click(&mut h, "Step");
    wait_idle(&mut h);
    let series = h.state().workbench().series().clone();
    assert_eq!(series.points.len(), 1);
    let c = series.points[0];
    assert_eq!((c.chunk, c.views, c.total_views), (1, 4, INPUTS));
    // One Gaussian per pixel of each virtual view at 96x64, less the pruned ones.
    assert!(c.gaussians > 0 && c.gaussians <= 4 * 96 * 64, "{c:?}");
    assert_eq!(h.state().scene().map(|s| s.len()), Some(c.gaussians));
    assert!(c.psnr.is_some_and(|p| p > 8.0) && c.ssim.is_some(), "held-out scores after the first chunk: {c:?}");
    assert!(c.latency_s > 0.0 && c.state_bytes > 0);
    h.snapshot_options("workbench_first_chunk", &options());
}

#[test]
fn play_streams_to_the_end_and_reset_keeps_the_run_as_overlay() {
    let mut h = opened();
    click(&mut h, "Play");
    wait_idle(&mut h);
    let regen = h.state().workbench().series().clone();
    // K = 4: chunks of 4, 4 and 2 views.
    assert_eq!(regen.points.iter().map(|c| c.views).collect::<Vec<_>>(), vec![4, 8, 10]);
    assert!(regen.points.iter().all(|c| c.policy == MergePolicy::Regenerate));
    // The fast-weight state has a fixed size however many views are in.
    assert!(regen.points.windows(2).all(|w| w[0].state_bytes == w[1].state_bytes));
    h.snapshot_options("workbench_end_regenerate", &options());

    // Predict&Merge on the same stream; the regenerate run stays as the overlay.
    click(&mut h, "Predict&Merge");
    click(&mut h, "Reset");
    assert_eq!(views_done(&h), 0);
    // Space is Play.
    h.key_press(egui::Key::Space);
    h.step();
    wait_idle(&mut h);
    let pm = h.state().workbench().series().clone();
    assert_eq!(pm.points.len(), 3);
    assert!(pm.points.iter().all(|c| c.policy == MergePolicy::PredictMerge));
    assert_eq!(h.state().workbench().overlay().map(|o| o.points.clone()), Some(regen.points.clone()));
    // Regenerate decodes every virtual view each chunk; Predict&Merge appends only
    // the new ones. Both end with one set per virtual view, pruned alike.
    let (r, p) = (regen.points[2], pm.points[2]);
    eprintln!(
        "held-out PSNR after the last chunk: regenerate {:.2} dB, Predict&Merge {:.2} dB",
        r.psnr.unwrap(),
        p.psnr.unwrap()
    );
    assert!(r.psnr != p.psnr, "the policies differ after more than one chunk");
    h.snapshot_options("workbench_predict_merge_overlay", &options());
}

#[test]
fn toggles_apply_live_and_feed_forward_restarts() {
    let mut h = opened();
    // N is Step.
    h.key_press(egui::Key::N);
    h.step();
    wait_idle(&mut h);
    assert_eq!(views_done(&h), 4);
    // K = 2 from the next chunk on, with the selective update.
    h.state_mut().workbench_mut().settings.chunk = 2;
    h.state_mut().workbench_mut().settings.selective = Some(0.5);
    h.state_mut().workbench_mut().act(ttt_ui::stream_controls::StreamAction::Apply);
    click(&mut h, "Step");
    wait_idle(&mut h);
    let pts = h.state().workbench().series().points.clone();
    assert_eq!(pts.iter().map(|c| c.views).collect::<Vec<_>>(), vec![4, 6]);
    assert!(pts[1].state_bytes > pts[0].state_bytes, "the selective update keeps a Fisher estimate and an anchor");

    // Feed-forward: the run restarts and one step pushes every view.
    click(&mut h, "Feed-forward");
    assert_eq!(views_done(&h), 0, "switching the schedule restarts");
    click(&mut h, "Step");
    wait_idle(&mut h);
    let ff = h.state().workbench().series().clone();
    assert_eq!(ff.points.iter().map(|c| c.views).collect::<Vec<_>>(), vec![INPUTS]);
    assert_eq!(ff.label, "feed-forward");

    // The bundled Gaussian model has no triplane decoder: the switch is disabled.
    assert!(h.get_by_label("Triplane").accesskit_node().is_disabled());
}

#[test]
fn refine_reports_progress_and_cancels_and_snapping_looks_through_a_view() {
    let mut h = opened();
    click(&mut h, "Play");
    wait_idle(&mut h);
    h.state_mut().workbench_mut().refine_steps = 30;
    click(&mut h, "Refine");
    wait_idle(&mut h);
    let (refined, steps) = h.state().workbench().series().refined.expect("refine reports its scores");
    assert_eq!(steps, 30);
    // The held-out curve: the start, a point every 25 steps and one at the end, plotted in the
    // Chunks panel, scored at the refine's size (the scene's own 192x128, not the model's 96x64).
    let series = h.state().workbench().series().clone();
    let curve: Vec<usize> = series.refine_curve.iter().map(|p| p.step).collect();
    assert_eq!(curve, [0, 25, 30]);
    assert_eq!(series.refine_scored_at, Some(ttt_scene::Resolution::new(192, 128)));
    assert!(h.query_by_label_contains("refine: held-out PSNR").is_some(), "the refine curve is plotted");
    assert!(h.query_by_label_contains("refined (30 steps, at 192x128)").is_some(), "the table says the size");
    let (p0, p1) = (series.refine_curve[0].psnr, refined.psnr.expect("refine scores the held-out views"));
    eprintln!("held-out PSNR {p0:.2} -> {p1:.2} dB after {steps} refine steps");
    assert!(p1 > p0, "refine must raise the held-out PSNR: {p0:.2} -> {p1:.2} dB");
    assert_eq!(h.state().scene().map(|s| s.len()), Some(refined.gaussians));

    // A long refine stops at Cancel and keeps the steps done.
    h.state_mut().workbench_mut().refine_steps = 5000;
    click(&mut h, "Refine");
    wait_until(&mut h, 60, "the first refine step", |app| app.workbench().refining.is_some_and(|(step, _)| step >= 1));
    click(&mut h, "Cancel");
    wait_idle(&mut h);
    let (_, steps) = h.state().workbench().series().refined.expect("a cancelled refine reports what it did");
    assert!((1..5000).contains(&steps), "{steps} steps");
    let last = h.state().workbench().series().refine_curve.last().map(|p| p.step);
    assert_eq!(last, Some(steps), "the curve ends where the cancelled refine did");
    // The next refine is not stopped by that Cancel.
    h.state_mut().workbench_mut().refine_steps = 3;
    click(&mut h, "Refine");
    wait_idle(&mut h);
    assert_eq!(h.state().workbench().series().refined.map(|r| r.1), Some(3), "a refine after a cancelled one runs");

    // Snapping to the first input view puts the viewer at that camera.
    let cam = h.state().workbench().scene_views()[0].camera;
    h.state_mut().snap_to_view(0);
    h.run();
    let eye = h.state().orbit().eye();
    assert!((eye - cam.center()).length() < 1e-3, "{eye} vs {}", cam.center());
}

#[test]
fn export_writes_the_streamed_scene_in_the_world_frame() {
    let mut h = opened();
    click(&mut h, "Play");
    wait_idle(&mut h);
    let shown = h.state().scene().cloned().expect("a scene after streaming");
    let out = ttt_studio_tests::scratch("workbench-export").join("streamed.glb");
    h.state_mut().export(out.clone());
    wait_until(&mut h, 60, "the export", |app| app.exported().is_some() || app.error().is_some());
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    let back = ttt_formats::scene_file::read_scene(&out).unwrap();
    assert_eq!(back.len(), shown.len());
    // The world frame of the dataset: the Gaussians sit in front of its cameras.
    let cam = h.state().workbench().scene_views()[0].camera;
    let in_front = back.means.iter().filter(|m| cam.to_camera(glam::Vec3::from(**m)).z > 0.0).count();
    assert!(in_front * 2 > back.len(), "{in_front} of {}", back.len());
    assert_eq!(back.means[0], shown.means[0]);
}

#[test]
fn a_checkpoint_that_does_not_load_shows_the_error_and_the_bundled_model_still_works() {
    let mut h = opened();
    // Not a checkpoint: the error names the file, and the set can be reopened with the bundled model.
    h.state_mut().workbench_mut().set_model(ttt_process::models::ModelChoice::Checkpoint {
        weights: PathBuf::from("data/truncated.ply"),
        config: Some(PathBuf::from("../assets/models/tttlrm-small/config.json")),
    });
    h.step();
    wait_for_load(&mut h);
    let error = h.state().error().expect("the error is shown").to_string();
    assert!(error.contains("truncated.ply"), "{error}");
    assert!(!h.state().workbench().status().open);
    h.state_mut().workbench_mut().set_model(ttt_process::models::ModelChoice::Bundled);
    h.step();
    wait_for_load(&mut h);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    click(&mut h, "Step");
    wait_idle(&mut h);
    assert_eq!(views_done(&h), 4);
}

#[test]
fn a_folder_without_a_dataset_shows_the_error() {
    let mut h = harness_sized(
        StudioOptions { open: Some(PathBuf::from("data")), hide_frame_time: true, ..Default::default() },
        SIZE,
    );
    wait_for_load(&mut h);
    let error = h.state().error().expect("the error is shown").to_string();
    assert!(error.contains("no recognisable dataset"), "{error}");
    assert!(h.state().scene().is_none() && !h.state().workbench().status().open);
    h.snapshot_options("workbench_open_error", &options());
}

/// A camera turning in place over a textured plane, 1.5 degrees a frame: 24 frames of
/// 192x128 with their cameras (every 8th held out: 21 inputs), written under `target/`
/// (a relative path, so the status line and the snapshot do not depend on the checkout).
fn turning_camera_scene() -> PathBuf {
    use ttt_composite::synthetic::{rotation_homography, textured, warped};
    let dir = PathBuf::from("../target/test-scenes/turning-camera");
    std::fs::create_dir_all(dir.join("images")).unwrap();
    let (w, h, f) = (192u32, 128u32, 180.0f64);
    let base = textured(900, 260, 21);
    let mut frames = Vec::new();
    for i in 0..24 {
        let yaw = (1.5 * i as f64).to_radians();
        let to_base = ttt_composite::Homography::translation(60.0, 66.0).compose(&rotation_homography(f, w, h, yaw));
        let img = warped(&base, &to_base, w, h);
        let rgb = image::RgbImage::from_fn(w, h, |x, y| {
            image::Rgb(img.get_pixel(x, y).0.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
        });
        let name = format!("images/frame_{i:04}.png");
        rgb.save(dir.join(&name)).unwrap();
        // The turned camera's c2w is the rotation the homography applies to its rays.
        let w2c = glam::Mat4::from_rotation_y(yaw as f32).transpose();
        let rows = w2c.transpose().to_cols_array_2d();
        frames.push(serde_json::json!({
            "file_path": name, "w": w, "h": h, "fx": f, "fy": f, "cx": w as f64 / 2.0, "cy": h as f64 / 2.0, "w2c": rows,
        }));
    }
    std::fs::write(dir.join("opencv_cameras.json"), serde_json::json!({ "frames": frames }).to_string()).unwrap();
    dir
}

/// Clicks the Inputs panel's "Composite views" checkbox (the heading has the same words).
fn toggle_composites(h: &mut Harness<'static, StudioApp>) {
    h.get_by_role_and_label(egui::accesskit::Role::CheckBox, "Composite views").click();
    h.step();
}

/// The Inputs toggle streams composites of a turning camera's frames: far fewer views, the
/// tokens plot shows both lines, the panel shows every composite with its seams, and
/// unticking goes back to the frames with the composite run as the overlay.
#[test]
fn composite_views_stream_fewer_tokens_and_toggle_back() {
    let scene = turning_camera_scene();
    let mut h = harness_sized(StudioOptions { open: Some(scene), hide_frame_time: true, ..Default::default() }, SIZE);
    wait_for_load(&mut h);
    assert_eq!(h.state().workbench().status().total_views, 21);
    toggle_composites(&mut h);
    wait_until(&mut h, 120, "composing", |app| app.workbench().composite_summary().is_some());
    let summary = h.state().workbench().composite_summary().unwrap().clone();
    assert_eq!(summary.frames_in, 21);
    assert_eq!(summary.unregistered, 0, "a turning camera registers frame to frame");
    assert!(summary.views_out * 3 <= summary.views_in, "{} -> {} views", summary.views_in, summary.views_out);
    assert_eq!(h.state().workbench().status().total_views, summary.views_out);
    click(&mut h, "Play");
    wait_idle(&mut h);
    let run = h.state().workbench().series().clone();
    let last = run.points.last().copied().unwrap();
    assert_eq!(last.views, summary.views_out);
    assert_eq!(last.frame_tokens, 21 * last.tokens / summary.views_out);
    assert!(last.psnr.is_some(), "held-out raw frames are scored");
    h.snapshot_options("workbench_composite_views", &options());

    toggle_composites(&mut h);
    wait_until(&mut h, 60, "the raw frames", |app| {
        app.workbench().composite_summary().is_none() && app.workbench().status().total_views == 21
    });
    assert_eq!(h.state().workbench().overlay().map(|o| o.points.len()), Some(run.points.len()));
}

/// A folder of images without cameras opens with a geometry model: StreamVGGT (the
/// fixture's small random model: the plumbing, not the cameras' quality) estimates the
/// cameras, the frusta are drawn from them, the depth and point maps are shown, and the
/// set streams and reconstructs.
#[test]
fn an_unposed_folder_opens_with_estimated_cameras_and_reconstructs() {
    let images = PathBuf::from("../assets/scenes/procedural-objects/images");
    // Relative, like the scene: the panel shows the path, and the snapshot must not depend on the checkout.
    let f = PathBuf::from("fixtures/streamvggt-parity");
    let geometry = ttt_process::GeometryChoice {
        weights: f.join("weights.safetensors"),
        config: f.join("config.json"),
        memory: ttt_process::GeometryMemory::TopK,
    };
    let opts =
        StudioOptions { open: Some(images), hide_frame_time: true, geometry: Some(geometry), ..Default::default() };
    let mut h = harness_sized(opts, SIZE);
    wait_for_load(&mut h);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    assert_eq!(h.state().workbench().status().total_views, INPUTS);
    click(&mut h, "Step");
    wait_idle(&mut h);
    assert_eq!(views_done(&h), 4);
    assert!(h.state().scene().is_some());
    h.snapshot_options("workbench_unposed_folder", &options());
}

/// The bundled scene opened with the bundled triplane model.
fn opened_triplane(decoder: Decoder) -> Harness<'static, StudioApp> {
    let scene = PathBuf::from("../assets/scenes/procedural-objects");
    let opts = StudioOptions {
        open: Some(scene),
        hide_frame_time: true,
        model: Some(ModelChoice::BundledTriplane),
        decoder,
        ..Default::default()
    };
    let mut h = harness_sized(opts, SIZE);
    wait_for_load(&mut h);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    h
}

/// Waits until the viewport shows the triplane field at full size.
fn wait_field_full(h: &mut Harness<'static, StudioApp>) {
    wait_until(h, 240, "the full-size triplane render", |app| {
        !app.workbench().is_active() && app.field_render_full() == Some(true) && !app.is_rendering_field()
    });
}

/// Streamed with the triplane decoder on from the start (`view --decoder triplane`): a
/// readout after every chunk, its held-out scores and renders, the field in the viewport,
/// and Predict&Merge off for it.
#[test]
fn the_triplane_decoder_shows_the_field_with_its_scores_after_every_chunk() {
    let mut h = opened_triplane(Decoder::Triplane);
    assert_eq!(h.state().workbench().decoder(), Decoder::Triplane, "kept until the model is known");
    click(&mut h, "Play");
    wait_field_full(&mut h);
    let series = h.state().workbench().series().clone();
    assert_eq!(series.points.iter().map(|c| c.views).collect::<Vec<_>>(), vec![4, 8, 10]);
    assert_eq!(series.triplane.iter().map(|t| t.views).collect::<Vec<_>>(), vec![4, 8, 10], "one readout a chunk");
    let last = series.triplane.last().copied().unwrap();
    eprintln!("triplane held-out after 10 views: {:?} dB, SSIM {:?}", last.psnr, last.ssim);
    assert!(last.psnr.is_some_and(|p| p > 8.0) && last.ssim.is_some(), "{last:?}");
    assert_eq!(h.state().workbench().triplane_views(), Some(INPUTS));
    assert!(h.get_by_label("Predict&Merge").accesskit_node().is_disabled(), "no merging a field");
    h.snapshot_options("workbench_triplane_view", &options());
}

/// Gaussians first, the triplane switched on mid-way (read from the fast weights as they
/// are, nothing pushed again), back and forth, then a triplane refine.
#[test]
fn a_stream_switched_to_the_triplane_midway_reads_the_same_fast_weights_and_refines() {
    let mut h = opened_triplane(Decoder::Gaussian);
    click(&mut h, "Step");
    wait_idle(&mut h);
    assert!(h.state().workbench().series().triplane.is_empty(), "no readout while the Gaussians are shown");
    click(&mut h, "Triplane");
    wait_field_full(&mut h);
    assert_eq!(views_done(&h), 4, "switching pushes nothing");
    assert_eq!(h.state().workbench().series().triplane.iter().map(|t| t.views).collect::<Vec<_>>(), vec![4]);
    click(&mut h, "Step");
    wait_field_full(&mut h);
    h.get_by_role_and_label(egui::accesskit::Role::RadioButton, "Gaussians").click();
    h.step();
    assert_eq!(h.state().shown_field().map(|_| ()), None, "the Gaussians are back in the viewport");
    click(&mut h, "Triplane");
    wait_field_full(&mut h);
    let series = h.state().workbench().series().clone();
    assert_eq!(
        series.triplane.iter().map(|t| t.views).collect::<Vec<_>>(),
        vec![4, 8],
        "back and forth reads nothing new"
    );
    assert_eq!(series.points.len(), 2);
    h.snapshot_options("workbench_triplane_switched", &options());

    // Refine the field against the 8 views streamed so far.
    h.state_mut().workbench_mut().refine_steps = 30;
    click(&mut h, "Refine");
    wait_field_full(&mut h);
    let series = h.state().workbench().series().clone();
    let refined = series.triplane.last().copied().unwrap();
    assert_eq!(refined.refined, Some(30));
    assert_eq!(series.refine_curve.iter().map(|p| p.step).collect::<Vec<_>>(), [25, 30]);
    let before = series.triplane[1].psnr.unwrap();
    eprintln!("triplane held-out {before:.2} -> {:.2} dB after 30 refine steps", refined.psnr.unwrap());
    assert!(h.query_by_label_contains("triplane (refined, 30 steps)").is_some());
}

/// A mesh exported from the triplane on screen reopens in the window (as flat splats).
#[test]
fn a_mesh_exported_from_the_triplane_reopens() {
    let mut h = opened_triplane(Decoder::Triplane);
    click(&mut h, "Play");
    wait_field_full(&mut h);
    let dir = ttt_studio_tests::scratch("workbench-triplane-export");
    let field = dir.join("scene.triplane");
    h.state_mut().export(field.clone());
    wait_until(&mut h, 60, "the field export", |app| app.exported().is_some() || app.error().is_some());
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    let back = ttt_formats::field_file::read_field(&field).unwrap();
    assert_eq!(Some(&back), h.state().shown_field());
    let mesh = dir.join("mesh.glb");
    h.state_mut().export(mesh.clone());
    wait_until(&mut h, 120, "the mesh export", |app| {
        app.exported().is_some_and(|e| e.contains("mesh.glb")) || app.error().is_some()
    });
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    let written = ttt_formats::mesh_file::read_mesh(&mesh).unwrap();
    assert!(written.triangle_count() > 100, "{} triangles", written.triangle_count());
    // The dataset's world frame: the surface sits in front of the first camera.
    let cam = h.state().workbench().scene_views()[0].camera;
    let in_front = written.positions.iter().filter(|p| cam.to_camera(glam::Vec3::from(**p)).z > 0.0).count();
    assert!(in_front * 2 > written.positions.len(), "{in_front} of {}", written.positions.len());

    h.state_mut().open(mesh);
    wait_for_load(&mut h);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    assert_eq!(h.state().scene().map(|s| s.len()), Some(written.triangle_count()), "one splat a triangle");
    assert!(h.state().shown_field().is_none());
    h.run();
    h.snapshot_options("workbench_triplane_mesh_reopened", &options());

    // The field itself reopens too.
    h.state_mut().open(field);
    wait_for_load(&mut h);
    wait_until(&mut h, 240, "the reopened field", |app| {
        app.field_render_full() == Some(true) && !app.is_rendering_field()
    });
    assert_eq!(h.state().shown_field(), Some(&back));
}
