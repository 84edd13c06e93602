//! The "Novel view" decoder on the UI side: the viewport camera is sent to the
//! stream worker, which renders it straight from the fast weights with the
//! model's novel-view head; the reply is shown letterboxed over the viewport.
//! One request is in flight at a time; a new one goes out when the camera
//! moved or the fast weights changed (a chunk or a restart).

use ttt_raster::Image;
use ttt_scene::Camera;

/// Requests and the latest image.
#[derive(Default)]
pub(crate) struct NovelViewState {
    shown: Option<(Camera, egui::TextureHandle, [u32; 2])>,
    pending: Option<Camera>,
    stale: bool,
}

impl NovelViewState {
    /// The camera to request now, if any: none while one is in flight; the
    /// viewport camera when it differs from the one shown or the state changed.
    pub fn wanted(&mut self, camera: Camera) -> Option<Camera> {
        if self.pending.is_some() {
            return None;
        }
        let moved = self.shown.as_ref().is_none_or(|(c, _, _)| *c != camera);
        if moved || self.stale {
            self.stale = false;
            self.pending = Some(camera);
            return Some(camera);
        }
        None
    }

    /// A reply of the worker.
    pub fn receive(&mut self, ctx: &egui::Context, camera: Camera, image: &Image) {
        self.pending = None;
        let bytes: Vec<u8> = image.rgb.iter().flat_map(|c| c.map(ttt_scene::metrics::unit_to_u8)).collect();
        let color = egui::ColorImage::from_rgb([image.width as usize, image.height as usize], &bytes);
        let texture = ctx.load_texture("novel-view", color, egui::TextureOptions::LINEAR);
        self.shown = Some((camera, texture, [image.width, image.height]));
    }

    /// The fast weights changed: render again.
    pub fn invalidate(&mut self) {
        self.stale = true;
    }

    /// A request failed or the stream closed: nothing pending.
    pub fn clear(&mut self) {
        *self = Self::default();
    }

    /// The latest image and its size in pixels.
    pub fn image(&self) -> Option<(&egui::TextureHandle, [u32; 2])> {
        self.shown.as_ref().map(|(_, t, s)| (t, *s))
    }

    /// Draws the image over `rect`, letterboxed to its aspect, on white (the model's background).
    pub fn paint(&self, painter: &egui::Painter, rect: egui::Rect) {
        painter.rect_filled(rect, 0.0, egui::Color32::WHITE);
        let Some((texture, [w, h])) = self.image() else {
            painter.text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "Rendering the novel view...",
                egui::FontId::proportional(18.0),
                egui::Color32::DARK_GRAY,
            );
            return;
        };
        let aspect = w as f32 / h.max(1) as f32;
        let size = if rect.width() / rect.height().max(1.0) > aspect {
            egui::vec2(rect.height() * aspect, rect.height())
        } else {
            egui::vec2(rect.width(), rect.width() / aspect)
        };
        let target = egui::Rect::from_center_size(rect.center(), size);
        let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
        painter.image(texture.id(), target, uv, egui::Color32::WHITE);
        painter.text(
            rect.left_bottom() + egui::vec2(8.0, -8.0),
            egui::Align2::LEFT_BOTTOM,
            format!("Novel view: rendered straight from the fast weights at the model's {w}x{h}"),
            egui::FontId::proportional(13.0),
            egui::Color32::DARK_GRAY,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(x: f32) -> Camera {
        Camera::look_at(64, 48, 0.9, glam::Vec3::new(x, 0.0, -3.0), glam::Vec3::ZERO, glam::Vec3::NEG_Y)
    }

    #[test]
    fn one_request_at_a_time_and_again_when_moved_or_stale() {
        let ctx = egui::Context::default();
        let mut s = NovelViewState::default();
        assert_eq!(s.wanted(cam(0.0)), Some(cam(0.0)));
        assert_eq!(s.wanted(cam(1.0)), None, "one in flight");
        let img = Image { width: 2, height: 1, rgb: vec![[1.0; 3]; 2], alpha: vec![1.0; 2], depth: Vec::new() };
        s.receive(&ctx, cam(0.0), &img);
        assert_eq!(s.wanted(cam(0.0)), None, "nothing changed");
        assert_eq!(s.wanted(cam(1.0)), Some(cam(1.0)), "the camera moved");
        s.receive(&ctx, cam(1.0), &img);
        s.invalidate();
        assert_eq!(s.wanted(cam(1.0)), Some(cam(1.0)), "the weights changed");
        assert_eq!(s.image().map(|i| i.1), Some([2, 1]));
    }
}
