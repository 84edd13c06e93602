//! The window's chrome and frame: keyboard shortcuts, the menu bar, the
//! settings and plot panels around the viewport, and the central panel.

use std::path::PathBuf;

use ttt_ui::stream_controls::{Decoder, StreamAction};
use ttt_ui::view_settings::ViewSettings;

use super::StudioApp;
use crate::worker::Pick;

impl StudioApp {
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
