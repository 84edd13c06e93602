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
    /// Where to export the triplane field: a mesh (.glb, .ply) or the field itself (.triplane).
    ExportField,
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
    /// A scene finished loading; `mesh` holds the triangle count when the file was a mesh
    /// (shown as flat splats, one a triangle).
    Loaded { path: PathBuf, scene: GaussianSet, seconds: f32, mesh: Option<usize> },
    /// Loading failed; the message names the file and the problem.
    LoadFailed { path: PathBuf, error: String },
    /// The streaming worker of the open image set, tagged with its run.
    Stream(StreamMsg),
    /// An export finished: what was written, or the error.
    Exported { path: PathBuf, result: Result<String, String> },
    /// A triplane field file (.triplane) finished loading.
    FieldLoaded { path: PathBuf, field: ttt_scene::triplane::PlacedField },
    /// A render of the triplane field for the viewport.
    FieldView(crate::field_view::FieldImage),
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
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("triplane")) {
            let msg = match ttt_formats::field_file::read_field(&path) {
                Ok(field) => WorkerMsg::FieldLoaded { path, field },
                Err(e) => WorkerMsg::LoadFailed { path, error: e.to_string() },
            };
            let _ = tx.send(msg);
            return;
        }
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
            Ok(scene) => WorkerMsg::Loaded { path, scene, seconds: start.elapsed().as_secs_f32(), mesh: None },
            // Not Gaussians: a mesh (a triplane's export) opens too, else the Gaussian reader's error.
            Err(error) => match ttt_formats::mesh_file::read_mesh(&path) {
                Ok(mesh) if mesh.triangle_count() > 0 => WorkerMsg::Loaded {
                    scene: mesh.to_splats(),
                    seconds: start.elapsed().as_secs_f32(),
                    mesh: Some(mesh.triangle_count()),
                    path,
                },
                _ => WorkerMsg::LoadFailed { path, error },
            },
        };
        let _ = tx.send(msg);
    });
}

/// Writes `scene` to `path` (format by extension) on a new thread.
pub fn spawn_export(path: PathBuf, scene: std::sync::Arc<GaussianSet>, tx: Sender<WorkerMsg>) {
    spawn_worker("export", move || {
        let result = ttt_formats::scene_file::write_scene(&path, &scene)
            .map(|()| format!("exported {} ({} Gaussians)", path.display(), scene.len()))
            .map_err(|e| e.to_string());
        let _ = tx.send(WorkerMsg::Exported { path, result });
    });
}

/// Writes the triplane `field` to `path` on a new thread: the field itself (.triplane), or the
/// surface marching cubes finds at `mesh` (.glb, .ply), vertex-coloured, in the world frame.
pub fn spawn_export_field(
    path: PathBuf,
    field: ttt_scene::triplane::PlacedField,
    mesh: ttt_volume::MeshSettings,
    tx: Sender<WorkerMsg>,
) {
    spawn_worker("export-field", move || {
        let result = export_field(&path, &field, &mesh);
        let _ = tx.send(WorkerMsg::Exported { path, result });
    });
}

/// What `spawn_export_field` does, on the calling thread; the line to show on success.
pub fn export_field(
    path: &std::path::Path,
    field: &ttt_scene::triplane::PlacedField,
    settings: &ttt_volume::MeshSettings,
) -> Result<String, String> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    match ext.as_str() {
        "triplane" => {
            ttt_formats::field_file::write_field(path, field).map_err(|e| e.to_string())?;
            Ok(format!("exported {} (the triplane field; File > Open reopens it)", path.display()))
        }
        "glb" | "ply" => {
            let mesh = field.mesh_to_world(&ttt_volume::extract_mesh(&field.field, settings));
            if mesh.triangle_count() == 0 {
                return Err(format!(
                    "{}: not written: the field's density never reaches {} in its box, so there is no surface (lower the mesh threshold)",
                    path.display(),
                    settings.threshold
                ));
            }
            ttt_formats::mesh_file::write_mesh(path, &mesh).map_err(|e| e.to_string())?;
            Ok(format!(
                "exported {} ({} vertices, {} triangles: marching cubes at density {} on a {}^3 grid)",
                path.display(),
                mesh.positions.len(),
                mesh.triangle_count(),
                settings.threshold,
                settings.resolution
            ))
        }
        _ => Err(format!("{}: a triplane exports as a mesh (.glb, .ply) or as the field (.triplane)", path.display())),
    }
}

/// Opens the native file dialog for `pick` on a new thread (it blocks), reporting through `tx`.
pub fn spawn_dialog(pick: Pick, tx: Sender<WorkerMsg>) {
    spawn_worker("file-dialog", move || {
        let d = rfd::FileDialog::new();
        let picked = match pick {
            Pick::Scene => d
                .set_title("Open a Gaussian scene")
                .add_filter("Gaussian splats (.ply, .glb, .splat, .spz)", &ttt_formats::scene_file::SCENE_EXTENSIONS)
                .add_filter("Triplane field (.triplane)", &["triplane"])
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
            Pick::ExportField => d
                .set_title("Export the triplane field")
                .add_filter("Mesh, glTF binary (marching cubes, vertex colours)", &["glb"])
                .add_filter("Mesh, PLY", &["ply"])
                .add_filter("The triplane field (reopens in ttt-studio)", &["triplane"])
                .set_file_name("mesh.glb")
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
