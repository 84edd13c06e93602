//! The viewer window: what is open, the workers that load and export it, and
//! what their messages change; `ui` draws the menus, panels and viewport.

mod ui;

use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Receiver, Sender};

use ttt_scene::GaussianSet;
use ttt_ui::help::HelpOverlay;
use ttt_ui::status_bar::StatusBar;
use ttt_ui::{OrbitCamera, SceneHandle, Viewport};

use ttt_ui::stream_controls::Decoder;

use crate::field_view::FieldView;
use crate::workbench::{Workbench, WorkbenchEvent};
use crate::worker::{spawn_dialog, spawn_export, spawn_export_field, spawn_load, Pick, WorkerMsg};

/// How the window starts.
#[derive(Default)]
pub struct StudioOptions {
    /// A scene file to load, or an image set (folder or camera file) to open
    /// in the streaming workbench, on start (in the background, like File > Open).
    pub open: Option<PathBuf>,
    /// A scene already in memory, with the name to show.
    pub scene: Option<(GaussianSet, String)>,
    /// Press Play as soon as the image set in `open` is ready.
    pub play: bool,
    /// Hide wall-clock numbers: frame time and chunk latency (for deterministic snapshots).
    pub hide_frame_time: bool,
    /// The model to stream with (the bundled one by default).
    pub model: Option<ttt_process::models::ModelChoice>,
    /// The geometry model that estimates cameras for image folders without any.
    pub geometry: Option<ttt_process::GeometryChoice>,
    /// The decoder to show (`view --decoder triplane`: the triplane field once a chunk is in).
    pub decoder: Decoder,
}

/// The ttt-studio viewer application.
pub struct StudioApp {
    viewport: Viewport,
    scene: Option<SceneHandle>,
    status: StatusBar,
    help: HelpOverlay,
    show_settings: bool,
    show_plots: bool,
    hide_frame_time: bool,
    /// The file being loaded, if any.
    loading: Option<PathBuf>,
    /// The last error, shown until dismissed.
    error: Option<String>,
    dialog_open: bool,
    /// The last export's result, shown until the next.
    exported: Option<String>,
    workbench: Workbench,
    /// The triplane field in the viewport: the stream's readout, or an opened .triplane file.
    field_view: FieldView,
    /// The .triplane file on screen, when one was opened (no stream then).
    field_file: Option<PathBuf>,
    /// Grid and density of a mesh export of the triplane.
    pub mesh_settings: ttt_volume::MeshSettings,
    tx: Sender<WorkerMsg>,
    rx: Receiver<WorkerMsg>,
}

impl StudioApp {
    /// Builds the app inside eframe (or egui_kittest's eframe harness).
    pub fn new(cc: &eframe::CreationContext<'_>, options: StudioOptions) -> Self {
        let (tx, rx) = channel();
        let mut app = Self {
            viewport: Viewport::install(cc.wgpu_render_state.as_ref()),
            scene: None,
            status: StatusBar::default(),
            help: HelpOverlay::default(),
            show_settings: true,
            show_plots: true,
            hide_frame_time: options.hide_frame_time,
            loading: None,
            error: None,
            dialog_open: false,
            exported: None,
            workbench: Workbench::new(tx.clone()),
            field_view: FieldView::default(),
            field_file: None,
            mesh_settings: ttt_volume::MeshSettings::default(),
            tx,
            rx,
        };
        if let Some((scene, name)) = options.scene {
            app.set_scene(scene, name);
        }
        app.workbench.geometry = options.geometry;
        app.workbench.set_decoder(options.decoder);
        if let Some(model) = options.model {
            app.workbench.model = model;
        }
        if let Some(path) = options.open {
            app.open(path);
            app.workbench.play_when_open = options.play;
        }
        app
    }

    /// Starts loading a scene file, or opening an image set (a folder or a
    /// camera file) in the streaming workbench, in the background.
    pub fn open(&mut self, path: PathBuf) {
        tracing::info!(path = %path.display(), "opening");
        // Checked here, not left to the readers (which say the same): a path that cannot
        // open must not close the scene or stream on screen first.
        if !path.exists() {
            self.error = Some(format!("{}: no such file or folder", path.display()));
            return;
        }
        self.loading = Some(path.clone());
        self.status.loading = Some((0.0, display_name(&path)));
        self.field_file = None;
        self.field_view.clear();
        self.exported = None;
        if is_image_set(&path) {
            self.workbench.open(path);
        } else {
            self.workbench.close();
            spawn_load(path, self.tx.clone());
        }
    }

    /// The opened image set's summary (model, views, held-out views).
    pub fn summary(&self) -> Option<&str> {
        self.workbench.scene.as_ref().map(|s| s.summary.as_str())
    }

    /// True while a file loads or an image set is being prepared.
    pub fn is_loading(&self) -> bool {
        self.loading.is_some()
    }

    /// Puts the viewer at view `index` of the open image set (inputs, then
    /// held-out views) and selects it.
    pub fn snap_to_view(&mut self, index: usize) {
        let Some(camera) = self.workbench.view_camera(index) else { return };
        self.workbench.selected = Some(index);
        // Orbit about the point the current target projects to on the view's axis.
        let forward = camera.c2w().transform_vector3(glam::Vec3::Z).normalize();
        let distance = (self.viewport.orbit.target - camera.center()).dot(forward).max(0.05);
        self.viewport.orbit.snap_to(&camera, distance);
    }

    /// Writes the scene on screen to `path` (format by extension) on a worker;
    /// the result appears in the window. While the triplane is shown, its mesh
    /// (.glb, .ply) or the field itself (.triplane).
    pub fn export(&mut self, path: PathBuf) {
        self.exported = None;
        if let Some(field) = self.shown_field() {
            spawn_export_field(path, field.clone(), self.mesh_settings, self.tx.clone());
        } else if let Some(scene) = self.scene.as_ref() {
            spawn_export(path, scene.set.clone(), self.tx.clone());
        }
    }

    /// The triplane field the viewport shows, if it shows one.
    pub fn shown_field(&self) -> Option<&ttt_scene::triplane::PlacedField> {
        let streamed = self.workbench.decoder() == Decoder::Triplane && self.workbench.triplane_views().is_some();
        (streamed || self.field_file.is_some()).then(|| self.field_view.field()).flatten()
    }

    /// Whether the triplane render on screen is full size (`None`: none on screen).
    pub fn field_render_full(&self) -> Option<bool> {
        self.shown_field().and(self.field_view.shown_full())
    }

    /// True while the viewport's triplane render is on its way.
    pub fn is_rendering_field(&self) -> bool {
        self.field_view.is_rendering()
    }

    /// The last export's result line, if one finished.
    pub fn exported(&self) -> Option<&str> {
        self.exported.as_deref()
    }

    /// The streaming workbench (settings, run history, commands).
    pub fn workbench(&self) -> &Workbench {
        &self.workbench
    }

    /// The streaming workbench, to drive it from tests.
    pub fn workbench_mut(&mut self) -> &mut Workbench {
        &mut self.workbench
    }

    /// The error shown in the window, if any.
    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// The scene on screen.
    pub fn scene(&self) -> Option<&GaussianSet> {
        self.scene.as_ref().map(|s| &*s.set)
    }

    /// The viewer camera.
    pub fn orbit(&self) -> &OrbitCamera {
        &self.viewport.orbit
    }

    /// The viewer camera, to script views (tests, snapshots).
    pub fn orbit_mut(&mut self) -> &mut OrbitCamera {
        &mut self.viewport.orbit
    }

    fn set_scene(&mut self, scene: GaussianSet, name: String) {
        let up = self.viewport.orbit.up;
        self.viewport.orbit = OrbitCamera::framing(&scene, up);
        self.show_scene(scene, name);
    }

    /// Shows `scene` without moving the camera (a new chunk of the same stream).
    fn show_scene(&mut self, scene: GaussianSet, name: String) {
        self.status.splats = Some(scene.len());
        self.status.file_name = Some(name);
        self.scene = Some(SceneHandle::new(scene));
    }

    fn poll_workers(&mut self, ctx: &egui::Context) {
        while let Ok(msg) = self.rx.try_recv() {
            match msg {
                WorkerMsg::Picked(pick, path) => {
                    self.dialog_open = false;
                    let Some(path) = path else { continue };
                    match pick {
                        Pick::Scene | Pick::ImageSet => self.open(path),
                        Pick::Export | Pick::ExportField => self.export(path),
                        Pick::Checkpoint | Pick::Config => self.workbench.picked_model_file(pick, path),
                        Pick::Geometry => {
                            let memory = self.workbench.geometry().map(|g| g.memory).unwrap_or_default();
                            let choice =
                                ttt_process::GeometryChoice { memory, ..ttt_process::GeometryChoice::beside(path) };
                            self.workbench.set_geometry(Some(choice));
                        }
                    }
                }
                WorkerMsg::LoadProgress { path, fraction } => {
                    if self.loading.as_ref() == Some(&path) {
                        self.status.loading = Some((fraction, display_name(&path)));
                    }
                }
                WorkerMsg::Loaded { path, scene, seconds, mesh } => {
                    if self.loading.as_ref() != Some(&path) {
                        continue; // superseded by a later open
                    }
                    tracing::info!(path = %path.display(), gaussians = scene.len(), seconds, ?mesh, "loaded");
                    self.finish_loading();
                    let name = match mesh {
                        Some(t) => format!("{} (mesh: {t} triangles, drawn as flat splats)", display_name(&path)),
                        None => display_name(&path),
                    };
                    self.set_scene(scene, name);
                }
                WorkerMsg::LoadFailed { path, error } => {
                    if self.loading.as_ref() == Some(&path) {
                        self.open_failed(error);
                    }
                }
                WorkerMsg::Exported { path, result } => match result {
                    Ok(line) => {
                        tracing::info!(path = %path.display(), "exported");
                        self.exported = Some(line);
                    }
                    Err(e) => self.error = Some(e),
                },
                WorkerMsg::FieldLoaded { path, field } => {
                    if self.loading.as_ref() != Some(&path) {
                        continue;
                    }
                    self.finish_loading();
                    self.scene = None;
                    self.status.splats = None;
                    self.status.file_name = Some(display_name(&path));
                    self.viewport.orbit = framing_field(&field, self.viewport.orbit.up);
                    self.field_view.set_field(field, display_name(&path));
                    self.field_file = Some(path);
                }
                WorkerMsg::FieldView(image) => self.field_view.receive(ctx, image),
                WorkerMsg::Stream(msg) => {
                    if let Some(event) = self.workbench.handle(msg, ctx) {
                        self.on_workbench(event);
                    }
                }
            }
        }
    }

    fn open_failed(&mut self, error: String) {
        tracing::warn!(%error, "open failed");
        self.loading = None;
        self.status.loading = None;
        self.error = Some(error);
    }

    fn on_workbench(&mut self, event: WorkbenchEvent) {
        match event {
            WorkbenchEvent::Progress { input, stage, fraction } => {
                if self.loading.as_ref() == Some(&input) {
                    self.status.loading = Some((fraction, format!("{} ({stage})", display_name(&input))));
                }
            }
            WorkbenchEvent::OpenFailed { input, error } => {
                if self.loading.as_ref() == Some(&input) {
                    self.open_failed(error);
                }
            }
            WorkbenchEvent::Opened(input) => {
                if self.loading.as_ref() == Some(&input) {
                    self.finish_loading();
                    self.scene = None;
                    self.status.splats = None;
                    self.status.file_name = Some(display_name(&input));
                }
            }
            WorkbenchEvent::Scene { scene, frame } => {
                let name =
                    self.workbench.input().map_or_else(String::new, |p| format!("{} (streamed)", display_name(p)));
                if frame {
                    // Frame the cameras, not the Gaussians: floaters far out would push the view away.
                    let cams: Vec<ttt_scene::Camera> = self.workbench.scene_views().iter().map(|v| v.camera).collect();
                    let up = self.viewport.orbit.up;
                    self.viewport.orbit =
                        OrbitCamera::framing_cameras(&cams, up).unwrap_or_else(|| OrbitCamera::framing(&scene, up));
                    // The model composites on white (as the official renderer): show its scenes that way.
                    self.viewport.settings.background = [1.0; 3];
                }
                self.show_scene(scene, name);
            }
            WorkbenchEvent::Field { field, label } => self.field_view.set_field(field, label),
            WorkbenchEvent::Error(e) => self.error = Some(e),
        }
    }

    fn finish_loading(&mut self) {
        self.loading = None;
        self.status.loading = None;
        self.error = None;
    }

    fn open_dialog(&mut self) {
        self.dialog(Pick::Scene);
    }

    fn dialog(&mut self, pick: Pick) {
        if !self.dialog_open {
            self.dialog_open = true;
            spawn_dialog(pick, self.tx.clone());
        }
    }
}

/// An orbit camera around a field's box (its centre, from far enough to see the whole box).
fn framing_field(field: &ttt_scene::triplane::PlacedField, up: ttt_ui::UpAxis) -> OrbitCamera {
    let centre = field.frame.transform_point3(glam::DVec3::ZERO).as_vec3();
    let radius = field.scale as f32 * field.field.extent * 3f32.sqrt();
    let fov_y = OrbitCamera::default().fov_y;
    let mut cam = OrbitCamera::new(centre, 1.3 * radius / (0.5 * fov_y).tan());
    cam.up = up;
    cam
}

/// Folders and camera files are image sets; everything else is a scene file.
fn is_image_set(path: &Path) -> bool {
    path.is_dir() || path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json"))
}

fn display_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| path.display().to_string())
}
