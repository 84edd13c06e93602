//! The status bar: file, splat count, frame time, load progress.

/// What the status bar shows.
#[derive(Clone, Debug, Default)]
pub struct StatusBar {
    pub file_name: Option<String>,
    pub splats: Option<usize>,
    /// Smoothed frame time in milliseconds; `None` hides it.
    pub frame_ms: Option<f32>,
    /// Loading progress 0..=1 and what is loading.
    pub loading: Option<(f32, String)>,
}

impl StatusBar {
    /// Folds a new frame time (seconds) into the smoothed value.
    pub fn record_frame(&mut self, dt: f32) {
        let ms = dt * 1000.0;
        self.frame_ms = Some(match self.frame_ms {
            Some(prev) => 0.9 * prev + 0.1 * ms,
            None => ms,
        });
    }

    /// Draws the bar.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            match &self.file_name {
                Some(name) => ui.label(name),
                None => ui.weak("no scene"),
            };
            ui.separator();
            match self.splats {
                Some(n) => ui.label(format!("{} splats", group_thousands(n))),
                None => ui.weak("0 splats"),
            };
            if let Some(ms) = self.frame_ms {
                ui.separator();
                ui.label(format!("{ms:.1} ms/frame"));
            }
            if let Some((p, what)) = &self.loading {
                ui.separator();
                ui.add(egui::ProgressBar::new(*p).desired_width(160.0).show_percentage());
                ui.label(format!("loading {what}"));
            }
            ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                ui.weak("F1: help");
            });
        });
    }
}

/// 1234567 -> "1,234,567".
pub fn group_thousands(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, ch) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn thousands() {
        assert_eq!(super::group_thousands(0), "0");
        assert_eq!(super::group_thousands(999), "999");
        assert_eq!(super::group_thousands(1000), "1,000");
        assert_eq!(super::group_thousands(1234567), "1,234,567");
    }
}
