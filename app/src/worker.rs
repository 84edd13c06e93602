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
    Loaded {
        path: PathBuf,
        scene: GaussianSet,
        seconds: f32,
    },
    /// Loading failed; the message names the file and the problem.
    LoadFailed { path: PathBuf, error: String },
    /// Reconstruction of an image set: stage and progress 0..=1.
    ReconProgress {
        input: PathBuf,
        stage: &'static str,
        fraction: f32,
    },
    /// An image set was reconstructed (Gaussians in the dataset's world frame).
    Reconstructed {
        input: PathBuf,
        scene: GaussianSet,
        summary: String,
    },
    /// Reconstruction failed; the message names the file and the problem.
    ReconFailed { input: PathBuf, error: String },
    /// The export dialog closed, with the chosen file if any.
    PickedExport(Option<PathBuf>),
    /// An export finished: the file written, or the error.
    Exported {
        path: PathBuf,
        result: Result<(), String>,
    },
}

/// Loads a scene (.ply with progress; .glb and .splat in one go) on a new thread, reporting through `tx`.
pub fn spawn_load(path: PathBuf, tx: Sender<WorkerMsg>) {
    spawn_worker("load-scene", move || {
        let _span = tracing::info_span!("load_scene", path = %path.display()).entered();
        let start = Instant::now();
        let mut last = 0.0;
        let is_ply = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("ply"));
        let result = if is_ply {
            ttt_recon::ply::read_ply_with_progress(&path, &mut |fraction| {
                if fraction - last >= 0.02 {
                    last = fraction;
                    let _ = tx.send(WorkerMsg::LoadProgress {
                        path: path.clone(),
                        fraction,
                    });
                }
            })
            .map_err(|e| e.to_string())
        } else {
            ttt_recon::scene_file::read_scene(&path).map_err(|e| e.to_string())
        };
        let msg = match result {
            Ok(scene) => WorkerMsg::Loaded {
                path,
                scene,
                seconds: start.elapsed().as_secs_f32(),
            },
            Err(error) => WorkerMsg::LoadFailed { path, error },
        };
        let _ = tx.send(msg);
    });
}

/// Reconstructs the image set in `input` (a dataset folder or camera file) with
/// the bundled model, feed-forward, on a new thread.
pub fn spawn_reconstruct(input: PathBuf, tx: Sender<WorkerMsg>) {
    spawn_worker("reconstruct", move || {
        let _span = tracing::info_span!("reconstruct_gui", input = %input.display()).entered();
        let start = Instant::now();
        let send = |stage, fraction| {
            let _ = tx.send(WorkerMsg::ReconProgress {
                input: input.clone(),
                stage,
                fraction,
            });
        };
        let result = (|| -> anyhow::Result<(GaussianSet, String)> {
            send("reading the dataset", 0.0);
            let dataset = ttt_recon::dataset::open_dataset(&input)?;
            let model = crate::bundled::load(|_| {})?;
            let opts = ttt_recon::pipeline::ReconstructOptions::feed_forward(&model, true);
            let rec = ttt_recon::pipeline::reconstruct(&model, &dataset, &opts, &|p| match p {
                ttt_recon::pipeline::Progress::Loading { done, total } => {
                    send("loading images", 0.8 * done as f32 / total.max(1) as f32)
                }
                ttt_recon::pipeline::Progress::Model { done, total } => send(
                    "running the model",
                    0.8 + 0.2 * done as f32 / total.max(1) as f32,
                ),
            })?;
            tracing::info!(
                seconds = start.elapsed().as_secs_f64(),
                "reconstructed in the GUI"
            );
            let mut summary = format!(
                "bundled model: {} input views of {} frames ({}), {} held out",
                rec.prepared.inputs.len(),
                dataset.frames.len(),
                dataset.format,
                rec.prepared.tests.len()
            );
            for w in dataset.warnings() {
                summary.push_str(&format!("; warning: {w}"));
            }
            Ok((rec.scene, summary))
        })();
        let msg = match result {
            Ok((scene, summary)) => WorkerMsg::Reconstructed {
                input,
                scene,
                summary,
            },
            Err(e) => WorkerMsg::ReconFailed {
                input,
                error: format!("{e:#}"),
            },
        };
        let _ = tx.send(msg);
    });
}

/// Writes `scene` to `path` (format by extension) on a new thread.
pub fn spawn_export(path: PathBuf, scene: std::sync::Arc<GaussianSet>, tx: Sender<WorkerMsg>) {
    spawn_worker("export", move || {
        let result = ttt_recon::scene_file::write_scene(&path, &scene).map_err(|e| e.to_string());
        let _ = tx.send(WorkerMsg::Exported { path, result });
    });
}

/// Opens the save dialog for an export on a new thread.
pub fn spawn_export_dialog(tx: Sender<WorkerMsg>) {
    spawn_worker("file-dialog", move || {
        let picked = rfd::FileDialog::new()
            .set_title("Export the scene")
            .add_filter("INRIA PLY", &["ply"])
            .add_filter("glTF binary (KHR_gaussian_splatting)", &["glb"])
            .add_filter("antimatter15 splat", &["splat"])
            .set_file_name("scene.ply")
            .save_file();
        let _ = tx.send(WorkerMsg::PickedExport(picked));
    });
}

/// Opens the folder dialog for an image set on a new thread.
pub fn spawn_folder_dialog(tx: Sender<WorkerMsg>) {
    spawn_worker("file-dialog", move || {
        let picked = rfd::FileDialog::new()
            .set_title("Open an image set (COLMAP, transforms.json or opencv_cameras.json)")
            .pick_folder();
        let _ = tx.send(WorkerMsg::Picked(picked));
    });
}

/// Opens the native file dialog on a new thread (it blocks), reporting through `tx`.
pub fn spawn_open_dialog(tx: Sender<WorkerMsg>) {
    spawn_worker("file-dialog", move || {
        let picked = rfd::FileDialog::new()
            .set_title("Open a Gaussian scene")
            .add_filter(
                "Gaussian splats (.ply, .glb, .splat)",
                &["ply", "glb", "splat"],
            )
            .add_filter("All files", &["*"])
            .pick_file();
        let _ = tx.send(WorkerMsg::Picked(picked));
    });
}

/// Runs `work` on a new named thread (worker threads never touch egui).
fn spawn_worker(name: &str, work: impl FnOnce() + Send + 'static) {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(work)
        .expect("spawning a thread");
}
