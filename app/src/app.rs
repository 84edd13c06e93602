//! The viewer window: menus, panels, the viewport and the loading worker.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Receiver, Sender};

use ttt_scene::GaussianSet;
use ttt_ui::help::HelpOverlay;
use ttt_ui::status_bar::StatusBar;
use ttt_ui::view_settings::ViewSettings;
use ttt_ui::{OrbitCamera, SceneHandle, Viewport};

use ttt_ui::stream_controls::{Decoder, StreamAction};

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

    fn handle_shortcuts(&mut self, ctx: &egui::Context) {
        let typing = ctx.egui_wants_keyboard_input();
        let (open, help, reset, play, step, dropped) = ctx.input_mut(|i| {
            let open = i.consume_key(egui::Modifiers::COMMAND, egui::Key::O);
            let help = i.consume_key(egui::Modifiers::NONE, egui::Key::F1);
            let reset = !typing && i.consume_key(egui::Modifiers::NONE, egui::Key::R);
            let play = !typing && i.consume_key(egui::Modifiers::NONE, egui::Key::Space);
            let step = !typing && i.consume_key(egui::Modifiers::NONE, egui::Key::N);
            let dropped: Vec<PathBuf> = i
                .raw
                .dropped_files
                .iter()
                .map(|f| f.path().to_path_buf())
                .filter(|p| !p.as_os_str().is_empty())
                .collect();
            (open, help, reset, play, step, dropped)
        });
        if play {
            let status = self.workbench.status();
            let action = if status.playing { StreamAction::Pause } else { StreamAction::Play };
            if status.open && (status.playing || !status.finished()) {
                self.workbench.act(action);
            }
        }
        if step {
            self.workbench.step();
        }
        if open {
            self.open_dialog();
        }
        if help {
            self.help.open = !self.help.open;
        }
        if reset {
            self.viewport.orbit.reset();
        }
        if let Some(path) = dropped.into_iter().next() {
            self.open(path);
        }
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

    fn menu_bar(&mut self, ui: &mut egui::Ui) {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                if ui.add(egui::Button::new("Open...").shortcut_text("Ctrl+O")).clicked() {
                    self.open_dialog();
                }
                if ui
                    .button("Open scene folder...")
                    .on_hover_text(
                        "A folder with COLMAP, transforms.json or opencv_cameras.json, streamed with the model",
                    )
                    .clicked()
                {
                    self.dialog(Pick::ImageSet);
                }
                if ui
                    .button("Open bundled scene")
                    .on_hover_text(
                        "procedural-objects: 12 rendered views with exact cameras, shipped inside the program",
                    )
                    .clicked()
                {
                    match ttt_process::bundled::scene_dir() {
                        Ok(dir) => self.open(dir),
                        Err(e) => self.error = Some(format!("{e:#}")),
                    }
                }
                let field = self.shown_field().is_some();
                let can_export = (self.scene.is_some() || field) && !self.dialog_open;
                let hover = if field {
                    "The triplane on screen: its surface as a mesh (.glb or .ply; marching cubes with the side panel's grid and density) or the field itself (.triplane), in the dataset's original world frame"
                } else {
                    "PLY, compressed PLY, .glb, .splat or .spz, in the dataset's original world frame"
                };
                if ui.add_enabled(can_export, egui::Button::new("Export...")).on_hover_text(hover).clicked() {
                    self.dialog(if field { Pick::ExportField } else { Pick::Export });
                }
                ui.separator();
                if ui.button("Quit").clicked() {
                    ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
                }
            });
            ui.menu_button("View", |ui| {
                if ui.add(egui::Button::new("Reset view").shortcut_text("R")).clicked() {
                    self.viewport.orbit.reset();
                }
                ui.checkbox(&mut self.show_settings, "Side panel");
                ui.checkbox(&mut self.show_plots, "Plots panel");
                ui.checkbox(&mut self.workbench.show_frusta, "Camera frusta");
            });
            ui.menu_button("Help", |ui| {
                if ui.add(egui::Button::new("Controls").shortcut_text("F1")).clicked() {
                    self.help.open = true;
                }
            });
        });
    }

    /// The triplane's mesh export settings (File > Export... writes the mesh).
    fn mesh_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Triplane mesh");
        let m = &mut self.mesh_settings;
        ui.horizontal(|ui| {
            ui.label("grid");
            ui.add(egui::DragValue::new(&mut m.resolution).range(16..=512).suffix("^3"))
                .on_hover_text("Marching cubes samples the density on this grid over the field's box");
        });
        ui.horizontal(|ui| {
            ui.label("density");
            ui.add(egui::DragValue::new(&mut m.threshold).range(0.01..=1000.0).speed(0.1))
                .on_hover_text("The surface is where the density crosses this (the default 5: one of 64 steps across the box absorbs 15 %)");
        });
        ui.weak("File > Export... writes the mesh (.glb, .ply) or the field (.triplane).");
    }

    fn error_banner(&mut self, ui: &mut egui::Ui) {
        let Some(error) = self.error.clone().or_else(|| self.viewport.render_error()) else { return };
        egui::Frame::new()
            .fill(ui.visuals().error_fg_color.gamma_multiply(0.25))
            .inner_margin(8.0)
            .corner_radius(4.0)
            .show(ui, |ui| {
                ui.horizontal(|ui| {
                    ui.colored_label(ui.visuals().error_fg_color, "Error:");
                    ui.label(egui::RichText::new(&error).strong());
                    ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                        if ui.button("Dismiss").clicked() {
                            self.error = None;
                        }
                    });
                });
            });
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

impl StudioApp {
    /// The central panel: messages, the viewport, frusta and overlays.
    fn central_ui(&mut self, ui: &mut egui::Ui, ctx: &egui::Context) {
        self.error_banner(ui);
        if let Some(line) = self.exported.clone().or_else(|| self.stream_line()) {
            ui.label(egui::RichText::new(line).weak());
        }
        let response = self.viewport.ui(ui, self.scene.as_ref());
        let painter = ui.painter_at(response.rect);
        if self.shown_field().is_some() {
            let ppp = ctx.pixels_per_point();
            let (w, h) = ((response.rect.width() * ppp).round() as u32, (response.rect.height() * ppp).round() as u32);
            if w > 0 && h > 0 {
                self.field_view.request(self.viewport.orbit.camera(w, h), &self.tx);
            }
            self.field_view.paint(&painter, response.rect, self.hide_frame_time);
        }
        if self.workbench.decoder == Decoder::NovelView && !self.workbench.series().points.is_empty() {
            let ppp = ctx.pixels_per_point();
            let (w, h) = ((response.rect.width() * ppp).round() as u32, (response.rect.height() * ppp).round() as u32);
            self.workbench.request_novel_view(self.viewport.orbit.camera(w, h));
            self.workbench.novel.paint(&painter, response.rect);
        }
        if let Some((frusta, depth)) = self.workbench.frusta() {
            let ppp = ctx.pixels_per_point();
            let (w, h) = ((response.rect.width() * ppp).round() as u32, (response.rect.height() * ppp).round() as u32);
            ttt_ui::frusta::draw_frusta(
                &painter,
                response.rect,
                ppp,
                &self.viewport.orbit.camera(w, h),
                &frusta,
                depth,
            );
        }
        let centre_text = |text: &str, color| {
            painter.text(
                response.rect.center(),
                egui::Align2::CENTER_CENTER,
                text,
                egui::FontId::proportional(18.0),
                color,
            );
        };
        if let Some((fraction, name)) = &self.status.loading {
            centre_text(&format!("Loading {name}... {:.0}%", fraction * 100.0), ui.visuals().strong_text_color());
        } else if self.scene.is_none() && self.field_file.is_some() {
            // The field paints itself.
        } else if self.scene.is_none() && self.workbench.scene.is_some() {
            centre_text("Press Play (or Step) to stream the views into the model", ui.visuals().strong_text_color());
        } else if self.scene.is_none() {
            centre_text(
                "Open an image set or a scene (File menu), or drop a folder, .ply, .glb, .splat, .spz or .triplane here",
                ui.visuals().weak_text_color(),
            );
        }
        if ctx.input(|i| !i.raw.hovered_files.is_empty()) {
            painter.rect_filled(response.rect, 0.0, egui::Color32::from_black_alpha(160));
            painter.text(
                response.rect.center(),
                egui::Align2::CENTER_CENTER,
                "Drop to open",
                egui::FontId::proportional(24.0),
                egui::Color32::WHITE,
            );
        }
    }

    /// The opened set and where its stream stands.
    fn stream_line(&self) -> Option<String> {
        let summary = self.summary()?;
        Some(match self.workbench.series().points.last() {
            Some(c) => format!(
                "{summary}; chunk {}: {} of {} views, {} Gaussians",
                c.chunk, c.views, c.total_views, c.gaussians
            ),
            None => summary.to_string(),
        })
    }
}

impl eframe::App for StudioApp {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        self.poll_workers(&ctx);
        self.handle_shortcuts(&ctx);
        self.workbench.tick();
        // CPU time of the previous frame (UI and rendering, which is all CPU on lavapipe);
        // idle time between frames does not count.
        if let (false, Some(seconds)) = (self.hide_frame_time, frame.info().cpu_usage) {
            self.status.record_frame(seconds);
        }
        if self.loading.is_some() || self.dialog_open || self.workbench.is_active() || self.field_view.is_rendering() {
            // Workers never touch egui, so poll their channel while they run.
            ctx.request_repaint_after(self.workbench.poll_interval());
        }

        egui::Panel::top("menu").show(ui, |ui| self.menu_bar(ui));
        egui::Panel::bottom("status").show(ui, |ui| self.status.ui(ui));
        if self.workbench.scene.is_some() {
            egui::Panel::bottom("views").show(ui, |ui| {
                if let Some(index) = self.workbench.strip_ui(ui) {
                    self.snap_to_view(index);
                }
            });
        }
        if self.show_settings {
            egui::Panel::left("settings").resizable(false).default_size(260.0).show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| {
                    if let Some(pick) = self.workbench.controls_ui(ui) {
                        self.dialog(pick);
                    }
                    if self.shown_field().is_some() {
                        ui.separator();
                        self.mesh_ui(ui);
                    }
                    ui.separator();
                    ui.heading("View");
                    ui.add_space(4.0);
                    let degree = self.scene.as_ref().map(|s| s.set.sh_degree);
                    ViewSettings {
                        settings: &mut self.viewport.settings,
                        orbit: &mut self.viewport.orbit,
                        scene_sh_degree: degree,
                    }
                    .ui(ui);
                    ui.checkbox(&mut self.workbench.show_frusta, "Camera frusta");
                });
            });
        }
        if self.show_plots && self.workbench.scene.is_some() {
            egui::Panel::right("plots").resizable(false).default_size(300.0).show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.workbench.plots_ui(ui, self.hide_frame_time));
            });
        }
        egui::CentralPanel::default().show(ui, |ui| self.central_ui(ui, &ctx));
        self.help.ui(&ctx);
        if let Some(input) = self.workbench.take_reopen() {
            self.open(input);
        }
    }
}
