//! The help overlay listing the viewer controls.

/// The controls, as (input, action) pairs.
pub const CONTROLS: &[(&str, &str)] = &[
    ("Left drag", "orbit around the target"),
    ("Right / middle drag", "pan"),
    ("Mouse wheel", "zoom"),
    ("W A S D", "fly forward / left / back / right"),
    ("Q / E", "fly down / up"),
    ("Double click, R", "reset the view"),
    ("Ctrl+O", "open a scene (.ply, .glb, .splat, .spz)"),
    ("Drop a file or folder", "open a scene, or stream an image set"),
    ("Space", "play / pause the stream"),
    ("N", "push the next chunk (Step)"),
    ("Click a thumbnail", "look through that view"),
    ("F1", "show or hide this help"),
];

/// A closable window with the controls.
#[derive(Default)]
pub struct HelpOverlay {
    pub open: bool,
}

impl HelpOverlay {
    /// Shows the overlay when open.
    pub fn ui(&mut self, ctx: &egui::Context) {
        egui::Window::new("Controls")
            .open(&mut self.open)
            .collapsible(false)
            .resizable(false)
            .anchor(egui::Align2::CENTER_CENTER, egui::Vec2::ZERO)
            .show(ctx, |ui| {
                egui::Grid::new("controls").striped(true).show(ui, |ui| {
                    for (input, action) in CONTROLS {
                        ui.strong(*input);
                        ui.label(*action);
                        ui.end_row();
                    }
                });
            });
    }
}
