//! The rendering of a held-out view next to its ground-truth image, side by
//! side or flickering between the two.

/// How the two images are shown.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CompareMode {
    #[default]
    SideBySide,
    /// Alternate every half second at the same place, to see small shifts.
    Flicker,
}

/// The comparison panel.
pub struct Comparison<'a> {
    pub rendered: &'a egui::TextureHandle,
    pub truth: &'a egui::TextureHandle,
    pub mode: &'a mut CompareMode,
    /// Which view this is, and its PSNR if known.
    pub caption: String,
}

impl Comparison<'_> {
    /// Draws the mode switch and the images, fitted to the available width.
    pub fn ui(self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            ui.radio_value(self.mode, CompareMode::SideBySide, "Side by side");
            ui.radio_value(self.mode, CompareMode::Flicker, "Flicker");
        });
        ui.label(egui::RichText::new(&self.caption).weak());
        let size = self.rendered.size_vec2();
        let aspect = size.x / size.y.max(1.0);
        match self.mode {
            CompareMode::SideBySide => {
                let w = ((ui.available_width() - 8.0) / 2.0).max(16.0);
                ui.horizontal(|ui| {
                    for (tex, what) in [(self.rendered, "rendered"), (self.truth, "ground truth")] {
                        ui.vertical(|ui| {
                            ui.image((tex.id(), egui::vec2(w, w / aspect)));
                            ui.label(what);
                        });
                    }
                });
            }
            CompareMode::Flicker => {
                let t = ui.input(|i| i.time);
                let show_truth = (t * 2.0) as u64 % 2 == 1;
                let w = ui.available_width().max(16.0);
                ui.image(((if show_truth { self.truth } else { self.rendered }).id(), egui::vec2(w, w / aspect)));
                ui.label(if show_truth { "ground truth" } else { "rendered" });
                ui.ctx().request_repaint_after(std::time::Duration::from_millis(100));
            }
        }
    }
}
