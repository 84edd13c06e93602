//! The viewer window: menus, panels, the viewport and the loading worker.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Receiver, Sender};

use ttt_recon::GaussianSet;
use ttt_ui::help::HelpOverlay;
use ttt_ui::status_bar::StatusBar;
use ttt_ui::view_settings::ViewSettings;
use ttt_ui::{OrbitCamera, SceneHandle, Viewport};

use crate::worker::{spawn_export, spawn_export_dialog, spawn_folder_dialog, spawn_load, spawn_open_dialog, spawn_reconstruct, WorkerMsg};

/// How the window starts.
#[derive(Default)]
pub struct StudioOptions {
    /// A scene file to load, or an image set (folder or camera file) to
    /// reconstruct with the bundled model, on start (in the background, like File > Open).
    pub open: Option<PathBuf>,
    /// A scene already in memory, with the name to show.
    pub scene: Option<(GaussianSet, String)>,
    /// Hide the frame time (for deterministic snapshots).
    pub hide_frame_time: bool,
}

/// The ttt-studio viewer application.
pub struct StudioApp {
    viewport: Viewport,
    scene: Option<SceneHandle>,
    status: StatusBar,
    help: HelpOverlay,
    show_settings: bool,
    hide_frame_time: bool,
    /// The file being loaded, if any.
    loading: Option<PathBuf>,
    /// The last error, shown until dismissed.
    error: Option<String>,
    dialog_open: bool,
    /// What the last reconstruction did, shown in the status line.
    summary: Option<String>,
    /// The last export's result, shown until the next.
    exported: Option<String>,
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
            hide_frame_time: options.hide_frame_time,
            loading: None,
            error: None,
            dialog_open: false,
            summary: None,
            exported: None,
            tx,
            rx,
        };
        if let Some((scene, name)) = options.scene {
            app.set_scene(scene, name);
        }
        if let Some(path) = options.open {
            app.open(path);
        }
        app
    }

    /// Starts loading a scene file, or reconstructing an image set (a folder
    /// or a camera file) with the bundled model, in the background.
    pub fn open(&mut self, path: PathBuf) {
        tracing::info!(path = %path.display(), "opening");
        self.loading = Some(path.clone());
        self.status.loading = Some((0.0, display_name(&path)));
        if is_image_set(&path) {
            spawn_reconstruct(path, self.tx.clone());
        } else {
            spawn_load(path, self.tx.clone());
        }
    }

    /// A one-line summary of the last reconstruction (views, time).
    pub fn summary(&self) -> Option<&str> {
        self.summary.as_deref()
    }

    /// True while a file is loading.
    pub fn is_loading(&self) -> bool {
        self.loading.is_some()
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
        self.status.splats = Some(scene.len());
        self.status.file_name = Some(name);
        self.scene = Some(SceneHandle::new(scene));
    }

    fn poll_workers(&mut self) {
        while let Ok(msg) = self.rx.try_recv() {
            match msg {
                WorkerMsg::Picked(path) => {
                    self.dialog_open = false;
                    if let Some(path) = path {
                        self.open(path);
                    }
                }
                WorkerMsg::LoadProgress { path, fraction } => {
                    if self.loading.as_ref() == Some(&path) {
                        self.status.loading = Some((fraction, display_name(&path)));
                    }
                }
                WorkerMsg::Loaded { path, scene, seconds } => {
                    if self.loading.as_ref() != Some(&path) {
                        continue; // superseded by a later open
                    }
                    tracing::info!(path = %path.display(), gaussians = scene.len(), seconds, "loaded");
                    self.loading = None;
                    self.status.loading = None;
                    self.error = None;
                    self.set_scene(scene, display_name(&path));
                }
                WorkerMsg::LoadFailed { path: input, error } | WorkerMsg::ReconFailed { input, error } => {
                    if self.loading.as_ref() != Some(&input) {
                        continue;
                    }
                    tracing::warn!(%error, "open failed");
                    self.loading = None;
                    self.status.loading = None;
                    self.error = Some(error);
                }
                WorkerMsg::ReconProgress { input, stage, fraction } => {
                    if self.loading.as_ref() == Some(&input) {
                        self.status.loading = Some((fraction, format!("{} ({stage})", display_name(&input))));
                    }
                }
                WorkerMsg::Reconstructed { input, scene, summary } => {
                    if self.loading.as_ref() != Some(&input) {
                        continue;
                    }
                    tracing::info!(input = %input.display(), gaussians = scene.len(), %summary, "reconstructed");
                    self.loading = None;
                    self.status.loading = None;
                    self.error = None;
                    self.summary = Some(summary);
                    self.set_scene(scene, format!("{} (reconstructed)", display_name(&input)));
                }
                WorkerMsg::PickedExport(path) => {
                    self.dialog_open = false;
                    if let (Some(path), Some(scene)) = (path, self.scene.as_ref()) {
                        spawn_export(path, scene.set.clone(), self.tx.clone());
                    }
                }
                WorkerMsg::Exported { path, result } => match result {
                    Ok(()) => self.exported = Some(format!("exported {}", path.display())),
                    Err(e) => self.error = Some(e),
                },
            }
        }
    }

    fn handle_shortcuts(&mut self, ctx: &egui::Context) {
        let typing = ctx.egui_wants_keyboard_input();
        let (open, help, reset, dropped) = ctx.input_mut(|i| {
            let open = i.consume_key(egui::Modifiers::COMMAND, egui::Key::O);
            let help = i.consume_key(egui::Modifiers::NONE, egui::Key::F1);
            let reset = !typing && i.consume_key(egui::Modifiers::NONE, egui::Key::R);
            let dropped: Vec<PathBuf> = i.raw.dropped_files.iter().map(|f| f.path().to_path_buf()).filter(|p| !p.as_os_str().is_empty()).collect();
            (open, help, reset, dropped)
        });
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
        if !self.dialog_open {
            self.dialog_open = true;
            spawn_open_dialog(self.tx.clone());
        }
    }

    fn menu_bar(&mut self, ui: &mut egui::Ui) {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                if ui.add(egui::Button::new("Open...").shortcut_text("Ctrl+O")).clicked() {
                    self.open_dialog();
                }
                if ui.button("Open image set...").clicked() && !self.dialog_open {
                    self.dialog_open = true;
                    spawn_folder_dialog(self.tx.clone());
                }
                let can_export = self.scene.is_some() && !self.dialog_open;
                if ui.add_enabled(can_export, egui::Button::new("Export...")).clicked() {
                    self.dialog_open = true;
                    spawn_export_dialog(self.tx.clone());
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
                ui.checkbox(&mut self.show_settings, "View settings panel");
            });
            ui.menu_button("Help", |ui| {
                if ui.add(egui::Button::new("Controls").shortcut_text("F1")).clicked() {
                    self.help.open = true;
                }
            });
        });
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

/// Folders and camera files are image sets; everything else is a scene file.
fn is_image_set(path: &Path) -> bool {
    path.is_dir() || path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json"))
}

fn display_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| path.display().to_string())
}

impl eframe::App for StudioApp {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        self.poll_workers();
        self.handle_shortcuts(&ctx);
        // CPU time of the previous frame (UI and rendering, which is all CPU on lavapipe);
        // idle time between frames does not count.
        if let (false, Some(seconds)) = (self.hide_frame_time, frame.info().cpu_usage) {
            self.status.record_frame(seconds);
        }
        if self.loading.is_some() || self.dialog_open {
            // Workers never touch egui, so poll their channel while they run.
            ctx.request_repaint_after(std::time::Duration::from_millis(30));
        }

        egui::Panel::top("menu").show(ui, |ui| self.menu_bar(ui));
        egui::Panel::bottom("status").show(ui, |ui| self.status.ui(ui));
        if self.show_settings {
            egui::Panel::left("settings").resizable(false).show(ui, |ui| {
                ui.heading("View");
                ui.add_space(4.0);
                let degree = self.scene.as_ref().map(|s| s.set.sh_degree);
                ViewSettings { settings: &mut self.viewport.settings, orbit: &mut self.viewport.orbit, scene_sh_degree: degree }.ui(ui);
            });
        }
        egui::CentralPanel::default().show(ui, |ui| {
            self.error_banner(ui);
            if let Some(line) = self.exported.as_ref().or(self.summary.as_ref()) {
                ui.label(egui::RichText::new(line).weak());
            }
            let response = self.viewport.ui(ui, self.scene.as_ref());
            let painter = ui.painter_at(response.rect);
            if self.scene.is_none() && self.loading.is_none() {
                painter.text(
                    response.rect.center(),
                    egui::Align2::CENTER_CENTER,
                    "Open a scene with File > Open (Ctrl+O) or drop a .ply, .glb, .splat or an image-set folder here",
                    egui::FontId::proportional(18.0),
                    ui.visuals().weak_text_color(),
                );
            }
            if let Some((fraction, name)) = &self.status.loading {
                painter.text(
                    response.rect.center(),
                    egui::Align2::CENTER_CENTER,
                    format!("Loading {name}... {:.0}%", fraction * 100.0),
                    egui::FontId::proportional(18.0),
                    ui.visuals().strong_text_color(),
                );
            }
            if ctx.input(|i| !i.raw.hovered_files.is_empty()) {
                painter.rect_filled(response.rect, 0.0, egui::Color32::from_black_alpha(160));
                painter.text(response.rect.center(), egui::Align2::CENTER_CENTER, "Drop to open", egui::FontId::proportional(24.0), egui::Color32::WHITE);
            }
        });
        self.help.ui(&ctx);
    }
}
