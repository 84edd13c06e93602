//! Background work for the GUI. Workers never touch egui: they send one
//! message type over a channel and the UI polls it every frame.

use std::path::PathBuf;
use std::sync::mpsc::Sender;
use std::time::Instant;

use ttt_scene::GaussianSet;

use ttt_process::{spawn_worker, StreamMsg};

/// What a file dialog was opened for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pick {
    /// A scene file to view.
    Scene,
    /// An image-set folder to stream.
    ImageSet,
    /// Where to export the scene.
    Export,
    /// A model checkpoint (.safetensors or the official .pt).
    Checkpoint,
    /// The checkpoint's config (.json or .yaml).
    Config,
    /// A geometry (StreamVGGT) checkpoint, with config.json beside it.
    Geometry,
}

/// Everything a worker can tell the UI.
#[derive(Debug)]
pub enum WorkerMsg {
    /// A file dialog closed, with the chosen path if any.
    Picked(Pick, Option<PathBuf>),
    /// Loading progress, 0..=1.
    LoadProgress { path: PathBuf, fraction: f32 },
    /// A scene finished loading.
    Loaded { path: PathBuf, scene: GaussianSet, seconds: f32 },
    /// Loading failed; the message names the file and the problem.
    LoadFailed { path: PathBuf, error: String },
    /// The streaming worker of the open image set, tagged with its run.
    Stream(StreamMsg),
    /// An export finished: the file written, or the error.
    Exported { path: PathBuf, result: Result<(), String> },
}

impl From<StreamMsg> for WorkerMsg {
    fn from(msg: StreamMsg) -> Self {
        WorkerMsg::Stream(msg)
    }
}

/// Loads a scene (.ply with progress; .glb, .splat and .spz in one go) on a new thread, reporting through `tx`.
pub fn spawn_load(path: PathBuf, tx: Sender<WorkerMsg>) {
    spawn_worker("load-scene", move || {
        let _span = tracing::info_span!("load_scene", path = %path.display()).entered();
        let start = Instant::now();
        let mut last = 0.0;
        let is_ply = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("ply"));
        let result = if is_ply {
            ttt_formats::ply::read_ply_with_progress(&path, &mut |fraction| {
                if fraction - last >= 0.02 {
                    last = fraction;
                    let _ = tx.send(WorkerMsg::LoadProgress { path: path.clone(), fraction });
                }
            })
            .map_err(|e| e.to_string())
        } else {
            ttt_formats::scene_file::read_scene(&path).map_err(|e| e.to_string())
        };
        let msg = match result {
            Ok(scene) => WorkerMsg::Loaded { path, scene, seconds: start.elapsed().as_secs_f32() },
            Err(error) => WorkerMsg::LoadFailed { path, error },
        };
        let _ = tx.send(msg);
    });
}

/// Writes `scene` to `path` (format by extension) on a new thread.
pub fn spawn_export(path: PathBuf, scene: std::sync::Arc<GaussianSet>, tx: Sender<WorkerMsg>) {
    spawn_worker("export", move || {
        let result = ttt_formats::scene_file::write_scene(&path, &scene).map_err(|e| e.to_string());
        let _ = tx.send(WorkerMsg::Exported { path, result });
    });
}

/// Opens the native file dialog for `pick` on a new thread (it blocks), reporting through `tx`.
pub fn spawn_dialog(pick: Pick, tx: Sender<WorkerMsg>) {
    spawn_worker("file-dialog", move || {
        let d = rfd::FileDialog::new();
        let picked = match pick {
            Pick::Scene => d
                .set_title("Open a Gaussian scene")
                .add_filter("Gaussian splats (.ply, .glb, .splat, .spz)", &ttt_formats::scene_file::SCENE_EXTENSIONS)
                .add_filter("All files", &["*"])
                .pick_file(),
            Pick::ImageSet => {
                d.set_title("Open an image set (COLMAP, transforms.json or opencv_cameras.json)").pick_folder()
            }
            Pick::Export => d
                .set_title("Export the scene")
                .add_filter("INRIA PLY", &["ply"])
                .add_filter("glTF binary (KHR_gaussian_splatting)", &["glb"])
                .add_filter("antimatter15 splat", &["splat"])
                .add_filter("Niantic SPZ (v3)", &["spz"])
                .add_filter("PlayCanvas compressed PLY (name ending .compressed.ply)", &["ply"])
                .set_file_name("scene.ply")
                .save_file(),
            Pick::Checkpoint => d
                .set_title("Choose a tttLRM checkpoint")
                .add_filter("Checkpoints (.safetensors, .pt)", &["safetensors", "pt", "pth"])
                .pick_file(),
            Pick::Config => d
                .set_title("Choose the checkpoint's config")
                .add_filter("Configs (.json, .yaml)", &["json", "yaml", "yml"])
                .pick_file(),
            Pick::Geometry => d
                .set_title("Choose a StreamVGGT checkpoint (config.json beside it)")
                .add_filter("Checkpoints (.safetensors, .pt, .pth)", &["safetensors", "pt", "pth"])
                .pick_file(),
        };
        let _ = tx.send(WorkerMsg::Picked(pick, picked));
    });
}
