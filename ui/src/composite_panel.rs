//! The composite views of IncVGGT's input side: what composing the frames saved
//! (views and tokens) and each composite with its seams, scrolling sideways.

/// One composite: its preview (seams in red, voids in magenta), a short caption and the details on hover.
pub struct CompositePreview<'a> {
    pub texture: &'a egui::TextureHandle,
    pub caption: String,
    pub details: String,
}

/// The panel.
pub struct CompositePanel<'a> {
    /// One line: frames in, composites out, views and tokens before and after.
    pub summary: String,
    pub previews: &'a [CompositePreview<'a>],
}

/// Shown beside the toggle and over the panel: what a composite is, and where it is not exact.
pub const APPROXIMATION_NOTE: &str = "A composite is the reference frame's camera with the canvas as its image: exact when the camera only turns, approximate under parallax (off-reference pixels are warped by a homography).";

impl CompositePanel<'_> {
    /// Draws the summary and the previews.
    pub fn ui(self, ui: &mut egui::Ui) {
        ui.label(self.summary);
        ui.weak(APPROXIMATION_NOTE);
        egui::ScrollArea::horizontal().id_salt("composite-previews").show(ui, |ui| {
            ui.horizontal(|ui| {
                for p in self.previews {
                    let size = p.texture.size_vec2();
                    let shown = size * (72.0 / size.y.max(1.0)).min(1.0);
                    ui.allocate_ui(egui::vec2(shown.x, shown.y + 30.0), |ui| {
                        ui.vertical(|ui| {
                            ui.set_max_width(shown.x);
                            ui.add(egui::Image::new(p.texture).fit_to_exact_size(shown)).on_hover_text(&p.details);
                            ui.small(&p.caption);
                        });
                    });
                }
            });
        });
    }
}
