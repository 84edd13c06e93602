//! The headless window harness shared by the snapshot tests: the whole app
//! through wgpu (lavapipe in CI) with egui_kittest.

// Each test binary uses a part of this module.
#![allow(dead_code)]

use std::time::{Duration, Instant};

use egui_kittest::{Harness, SnapshotOptions};
use ttt_studio::{StudioApp, StudioOptions};
use ttt_studio_tests::repo;

/// Window size of the viewer snapshots.
pub const SIZE: [f32; 2] = [1100.0, 700.0];

/// Snapshot comparison against `screenshots/`.
pub fn options() -> SnapshotOptions {
    // Lavapipe is deterministic; the threshold absorbs tiny rasterisation
    // differences across Mesa versions, and a few hundred pixels may differ
    // (anti-aliased text edges).
    SnapshotOptions::new().output_path(repo("screenshots")).threshold(0.6).max_failed_pixels(400)
}

/// The app in a window of `size`.
pub fn harness_sized(opts: StudioOptions, size: [f32; 2]) -> Harness<'static, StudioApp> {
    Harness::builder().with_size(size).wgpu().build_eframe(move |cc| StudioApp::new(cc, opts))
}

/// The app in a window of the default size.
pub fn harness(opts: StudioOptions) -> Harness<'static, StudioApp> {
    harness_sized(opts, SIZE)
}

/// Steps the app until `done` holds (at most `seconds`), then lets it settle.
pub fn wait_until(h: &mut Harness<'static, StudioApp>, seconds: u64, what: &str, done: impl Fn(&StudioApp) -> bool) {
    let start = Instant::now();
    while !done(h.state()) {
        assert!(
            start.elapsed() < Duration::from_secs(seconds),
            "{what} did not happen in {seconds} s; error: {:?}",
            h.state().error()
        );
        h.step();
        std::thread::sleep(Duration::from_millis(10));
    }
    h.run();
}

/// Steps the app until its background load finishes.
pub fn wait_for_load(h: &mut Harness<'static, StudioApp>) {
    wait_until(h, 60, "loading", |app| !app.is_loading());
}
