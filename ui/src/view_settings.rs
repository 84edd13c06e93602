//! The view settings panel: background, SH degree, up axis, reset.

use ttt_render::RenderSettings;

use crate::orbit::{OrbitCamera, UpAxis};

/// Edits render settings and the camera's up axis; `Reset view` re-frames.
pub struct ViewSettings<'a> {
    pub settings: &'a mut RenderSettings,
    pub orbit: &'a mut OrbitCamera,
    /// The scene's SH degree, to show what the cap does.
    pub scene_sh_degree: Option<u32>,
}

impl ViewSettings<'_> {
    /// Draws the panel.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        egui::Grid::new("view_settings").num_columns(2).spacing([12.0, 6.0]).show(ui, |ui| {
            ui.label("Background");
            ui.color_edit_button_rgb(&mut self.settings.background);
            ui.end_row();

            ui.label("SH degree");
            ui.add(egui::Slider::new(&mut self.settings.sh_degree_cap, 0..=3))
                .on_hover_text("Highest spherical-harmonics degree evaluated (view-dependent colour).");
            ui.end_row();
            if let Some(d) = self.scene_sh_degree {
                ui.label("");
                ui.weak(format!("scene has degree {d}"));
                ui.end_row();
            }

            ui.label("Up axis");
            egui::ComboBox::from_id_salt("up_axis").selected_text(self.orbit.up.label()).show_ui(ui, |ui| {
                for axis in UpAxis::ALL {
                    ui.selectable_value(&mut self.orbit.up, axis, axis.label());
                }
            });
            ui.end_row();

            ui.label("Field of view");
            let mut deg = self.orbit.fov_y.to_degrees();
            if ui.add(egui::Slider::new(&mut deg, 20.0..=100.0).suffix("°")).changed() {
                self.orbit.fov_y = deg.to_radians();
            }
            ui.end_row();
        });
        if ui.button("Reset view").clicked() {
            self.orbit.reset();
        }
    }
}
