//! What the geometry backbone did for a folder without cameras: its cache and
//! latency per frame, and each frame's depth or point map.

/// The panel over one estimate.
pub struct GeometryPanel<'a> {
    /// One line: frames, model and cache policy, seconds.
    pub summary: String,
    /// The cache's bytes after each frame.
    pub cache_bytes: &'a [usize],
    /// Depth previews and point-map previews, one per frame, with the frames' names.
    pub depth: &'a [egui::TextureHandle],
    pub points: &'a [egui::TextureHandle],
    pub names: &'a [String],
    /// Show the point maps instead of the depth maps.
    pub show_points: &'a mut bool,
}

impl GeometryPanel<'_> {
    /// Draws the summary, the cache plot, the depth/points toggle and the previews.
    pub fn ui(self, ui: &mut egui::Ui) {
        ui.label(self.summary);
        ui.label("geometry cache (KiB) after each frame");
        let pts: Vec<[f64; 2]> =
            self.cache_bytes.iter().enumerate().map(|(i, b)| [i as f64 + 1.0, *b as f64 / 1024.0]).collect();
        egui_plot::Plot::new("geometry-cache")
            .height(60.0)
            .allow_drag(false)
            .allow_zoom(false)
            .allow_scroll(false)
            .include_x(0.0)
            .include_y(0.0)
            .show(ui, |p| p.line(egui_plot::Line::new("cache", egui_plot::PlotPoints::from(pts))));
        ui.horizontal(|ui| {
            ui.radio_value(self.show_points, false, "Depth maps").on_hover_text("Near warm, far cool");
            ui.radio_value(self.show_points, true, "Point maps")
                .on_hover_text("World x, y, z as red, green, blue over the whole set");
        });
        let shown = if *self.show_points { self.points } else { self.depth };
        egui::ScrollArea::horizontal().id_salt("geometry-previews").show(ui, |ui| {
            ui.horizontal(|ui| {
                for (tex, name) in shown.iter().zip(self.names) {
                    let size = tex.size_vec2();
                    let fit = size * (48.0 / size.y.max(1.0));
                    ui.add(egui::Image::new(tex).fit_to_exact_size(fit)).on_hover_text(name);
                }
            });
        });
    }
}
