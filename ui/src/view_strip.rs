//! The strip of view thumbnails: input views (blue), held-out views (orange),
//! virtual views marked "V"; views not streamed yet are dimmed. Clicking one
//! selects it (the app snaps the viewport to it).

/// What a view is to the reconstruction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ViewRole {
    Input,
    HeldOut,
}

/// One thumbnail.
pub struct Thumb<'a> {
    pub texture: &'a egui::TextureHandle,
    pub role: ViewRole,
    /// The view also carries a virtual view (its Gaussians are decoded from it).
    pub is_virtual: bool,
    /// Pushed into the fast weights already (always true for held-out views).
    pub streamed: bool,
    pub label: String,
}

/// Colour of a role's frame (shared with the viewport's frusta).
pub fn role_color(role: ViewRole) -> egui::Color32 {
    match role {
        ViewRole::Input => egui::Color32::from_rgb(80, 150, 255),
        ViewRole::HeldOut => egui::Color32::from_rgb(255, 150, 40),
    }
}

/// Colour of virtual views' marks and frusta.
pub const VIRTUAL_COLOR: egui::Color32 = egui::Color32::from_rgb(90, 220, 120);

/// The strip; `selected` is highlighted.
pub struct ViewStrip<'a> {
    pub thumbs: &'a [Thumb<'a>],
    pub selected: Option<usize>,
}

impl ViewStrip<'_> {
    /// Draws the strip; returns the index of a clicked thumbnail.
    pub fn ui(self, ui: &mut egui::Ui) -> Option<usize> {
        let mut clicked = None;
        ui.horizontal(|ui| {
            ui.vertical(|ui| {
                ui.colored_label(role_color(ViewRole::Input), "input");
                ui.colored_label(role_color(ViewRole::HeldOut), "held out");
                ui.colored_label(VIRTUAL_COLOR, "V virtual");
            });
            egui::ScrollArea::horizontal().show(ui, |ui| {
                ui.horizontal(|ui| {
                    for (i, t) in self.thumbs.iter().enumerate() {
                        let size = t.texture.size_vec2();
                        let h = 54.0;
                        let image = egui::Image::new((t.texture.id(), egui::vec2(h * size.x / size.y.max(1.0), h)))
                            .tint(if t.streamed { egui::Color32::WHITE } else { egui::Color32::from_gray(90) })
                            .sense(egui::Sense::click());
                        let response = ui.add(image).on_hover_text(&t.label);
                        let selected = self.selected == Some(i);
                        let stroke = egui::Stroke::new(
                            if selected { 3.0 } else { 1.5 },
                            if selected { egui::Color32::WHITE } else { role_color(t.role) },
                        );
                        ui.painter().rect_stroke(response.rect.expand(1.0), 2.0, stroke, egui::StrokeKind::Outside);
                        if t.is_virtual {
                            ui.painter().text(
                                response.rect.left_top() + egui::vec2(3.0, 1.0),
                                egui::Align2::LEFT_TOP,
                                "V",
                                egui::FontId::proportional(13.0),
                                VIRTUAL_COLOR,
                            );
                        }
                        if response.clicked() {
                            clicked = Some(i);
                        }
                    }
                });
            });
        });
        clicked
    }
}
