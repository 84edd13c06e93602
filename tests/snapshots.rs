//! Headless snapshot tests of the whole viewer window, rendered through wgpu
//! (lavapipe in CI) with egui_kittest and compared with `screenshots/*.png`.
//!
//! Run with `UPDATE_SNAPSHOTS=1` to rewrite the baselines after an intended change.

mod snapshot_support;

use std::path::PathBuf;

use egui_kittest::Harness;
use snapshot_support::{harness, options, wait_for_load};
use ttt_studio::{StudioApp, StudioOptions};
use ttt_studio_tests::repo;

/// The app showing the procedural demo scene of `n` Gaussians, already in memory.
fn harness_with_demo(n: usize, name: &str) -> Harness<'static, StudioApp> {
    harness(StudioOptions {
        scene: Some((ttt_scene::demo::demo_scene(n), name.into())),
        hide_frame_time: true,
        ..Default::default()
    })
}

fn demo_ply() -> PathBuf {
    repo("assets/demo.ply")
}

#[test]
fn empty_window() {
    let mut h = harness(StudioOptions { hide_frame_time: true, ..Default::default() });
    h.run();
    h.snapshot_options("viewer_empty", &options());
}

#[test]
fn demo_scene_loaded_from_disk() {
    let mut h = harness(StudioOptions { open: Some(demo_ply()), hide_frame_time: true, ..Default::default() });
    wait_for_load(&mut h);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    assert_eq!(h.state().scene().map(|s| s.len()), Some(30_000));
    h.snapshot_options("viewer_demo", &options());
}

#[test]
fn orbit_changes_the_view_and_help_overlay_opens() {
    let mut h = harness_with_demo(30_000, "demo (in memory)");
    h.run();
    h.state_mut().orbit_mut().orbit(-260.0, 60.0);
    h.key_press(egui::Key::F1);
    h.run();
    h.snapshot_options("viewer_orbit_help", &options());
}

#[test]
fn load_error_is_shown_and_the_app_stays_usable() {
    // A relative path keeps the message (and so the snapshot) independent of the checkout.
    let bad = PathBuf::from("data/truncated.ply");
    assert!(bad.exists(), "run from the tests/ crate folder (cargo test does)");
    let mut h = harness(StudioOptions { open: Some(bad), hide_frame_time: true, ..Default::default() });
    wait_for_load(&mut h);
    let error = h.state().error().expect("the error is shown").to_string();
    assert!(error.contains("truncated.ply") && error.contains("declares 50 vertices"), "{error}");
    h.snapshot_options("viewer_load_error", &options());

    // The app keeps working: the next file loads and clears the error.
    h.state_mut().open(demo_ply());
    wait_for_load(&mut h);
    assert!(h.state().error().is_none());
    assert_eq!(h.state().scene().map(|s| s.len()), Some(30_000));
}

/// Presses `button` at `from`, moves by `delta` over two frames, releases.
fn drag(h: &mut Harness<'static, StudioApp>, button: egui::PointerButton, from: egui::Pos2, delta: egui::Vec2) {
    let press = |pos, pressed| egui::Event::PointerButton { pos, button, pressed, modifiers: Default::default() };
    h.event(egui::Event::PointerMoved(from));
    h.event(press(from, true));
    h.step();
    h.event(egui::Event::PointerMoved(from + delta));
    h.step();
    h.event(press(from + delta, false));
    h.run();
}

#[test]
fn mouse_and_keys_drive_the_camera() {
    let mut h = harness_with_demo(2_000, "small");
    h.run();
    let start = h.state().orbit().clone();
    let centre = egui::pos2(700.0, 350.0);

    // Left drag orbits.
    drag(&mut h, egui::PointerButton::Primary, centre, egui::vec2(80.0, 0.0));
    let after_orbit = h.state().orbit().clone();
    assert_ne!(after_orbit.yaw, start.yaw, "left drag orbits");
    assert_eq!(after_orbit.target, start.target);

    // Right drag pans.
    drag(&mut h, egui::PointerButton::Secondary, centre, egui::vec2(0.0, 40.0));
    assert_ne!(h.state().orbit().target, after_orbit.target, "right drag pans");

    // The wheel zooms in.
    let before = h.state().orbit().distance;
    h.event(egui::Event::MouseWheel {
        unit: egui::MouseWheelUnit::Point,
        delta: egui::vec2(0.0, 120.0),
        phase: egui::TouchPhase::Move,
        source: egui::MouseWheelSource::Unknown,
        modifiers: Default::default(),
    });
    h.run();
    assert!(h.state().orbit().distance < before, "wheel zooms");

    // W flies forward; R resets.
    let before = h.state().orbit().target;
    h.key_down(egui::Key::W);
    h.step();
    h.step();
    h.key_up(egui::Key::W);
    h.run();
    assert_ne!(h.state().orbit().target, before, "W flies");
    h.key_press(egui::Key::R);
    h.run();
    assert_eq!(h.state().orbit(), &start, "R resets the view");
}

/// A file dropped onto the window, as the windowing integration hands it to egui.
#[derive(Debug)]
struct Dropped(PathBuf);

impl egui::DroppedFile for Dropped {
    fn path(&self) -> &std::path::Path {
        &self.0
    }
    fn bytes(&self) -> Result<Vec<u8>, String> {
        std::fs::read(&self.0).map_err(|e| e.to_string())
    }
}

#[test]
fn dropping_a_ply_opens_it() {
    let mut h = harness(StudioOptions { hide_frame_time: true, ..Default::default() });
    h.run();
    assert!(h.state().scene().is_none());
    h.input_mut().dropped_files.push(std::sync::Arc::new(Dropped(demo_ply())));
    h.step();
    assert!(h.state().is_loading(), "a drop starts loading");
    wait_for_load(&mut h);
    assert_eq!(h.state().scene().map(|s| s.len()), Some(30_000));
}
