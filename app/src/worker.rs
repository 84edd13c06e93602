//! Background work for the GUI. Workers never touch egui: they send one
//! message type over a channel and the UI polls it every frame.

use std::path::PathBuf;
use std::sync::mpsc::Sender;
use std::time::Instant;

use ttt_recon::GaussianSet;

/// Everything a worker can tell the UI.
#[derive(Debug)]
pub enum WorkerMsg {
    /// The file dialog closed, with the chosen file if any.
    Picked(Option<PathBuf>),
    /// Loading progress, 0..=1.
    LoadProgress { path: PathBuf, fraction: f32 },
    /// A scene finished loading.
    Loaded { path: PathBuf, scene: GaussianSet, seconds: f32 },
    /// Loading failed; the message names the file and the problem.
    LoadFailed { path: PathBuf, error: String },
}

/// Loads a scene (.ply with progress; .glb and .splat in one go) on a new thread, reporting through `tx`.
pub fn spawn_load(path: PathBuf, tx: Sender<WorkerMsg>) {
    std::thread::Builder::new()
        .name("load-scene".into())
        .spawn(move || {
            let _span = tracing::info_span!("load_scene", path = %path.display()).entered();
            let start = Instant::now();
            let mut last = 0.0;
            let is_ply = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("ply"));
            let result = if is_ply {
                ttt_recon::ply::read_ply_with_progress(&path, &mut |fraction| {
                    if fraction - last >= 0.02 {
                        last = fraction;
                        let _ = tx.send(WorkerMsg::LoadProgress { path: path.clone(), fraction });
                    }
                })
                .map_err(|e| e.to_string())
            } else {
                ttt_recon::scene_file::read_scene(&path).map_err(|e| e.to_string())
            };
            let msg = match result {
                Ok(scene) => WorkerMsg::Loaded { path, scene, seconds: start.elapsed().as_secs_f32() },
                Err(error) => WorkerMsg::LoadFailed { path, error },
            };
            let _ = tx.send(msg);
        })
        .expect("spawning a thread");
}

/// Opens the native file dialog on a new thread (it blocks), reporting through `tx`.
pub fn spawn_open_dialog(tx: Sender<WorkerMsg>) {
    std::thread::Builder::new()
        .name("file-dialog".into())
        .spawn(move || {
            let picked = rfd::FileDialog::new()
                .set_title("Open a Gaussian scene")
                .add_filter("Gaussian splats (.ply, .glb, .splat)", &["ply", "glb", "splat"])
                .add_filter("All files", &["*"])
                .pick_file();
            let _ = tx.send(WorkerMsg::Picked(picked));
        })
        .expect("spawning a thread");
}
