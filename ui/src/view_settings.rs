//! The view settings panel: background, SH degree, up axis, reset.

use ttt_raster::RenderSettings;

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
        ui.spacing_mut().slider_width = 110.0;
        ui.horizontal(|ui| {
            ui.color_edit_button_rgb(&mut self.settings.background);
            ui.label("Background");
        });
        ui.add(egui::Slider::new(&mut self.settings.sh_degree_cap, 0..=3).text("SH degree"))
            .on_hover_text("Highest spherical-harmonics degree evaluated (view-dependent colour).");
        if let Some(d) = self.scene_sh_degree {
            ui.weak(format!("the scene has SH degree {d}"));
        }
        egui::ComboBox::from_label("Up axis").selected_text(self.orbit.up.label()).show_ui(ui, |ui| {
            for axis in UpAxis::ALL {
                ui.selectable_value(&mut self.orbit.up, axis, axis.label());
            }
        });
        let mut deg = self.orbit.fov_y.to_degrees();
        if ui.add(egui::Slider::new(&mut deg, 20.0..=100.0).suffix("°").text("Field of view")).changed() {
            self.orbit.fov_y = deg.to_radians();
        }
        ui.add_space(4.0);
        if ui.button("Reset view").clicked() {
            self.orbit.reset();
        }
    }
}
