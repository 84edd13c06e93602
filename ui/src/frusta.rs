//! Camera frusta drawn over the viewport with egui's painter: each camera's
//! centre joined to the corners of its image plane at a chosen depth.

use glam::Vec3;
use ttt_scene::Camera;

/// A frustum to draw: the camera and its colour.
pub struct Frustum {
    pub camera: Camera,
    pub color: egui::Color32,
    /// Drawn thicker (the selected view).
    pub highlight: bool,
    /// Multiplies the drawing depth (virtual views are drawn inset in their input's frustum).
    pub scale: f32,
}

/// The world-space centre and image-plane corners at `depth` (top-left first, clockwise).
pub fn frustum_points(cam: &Camera, depth: f32) -> [Vec3; 5] {
    let k = cam.intrinsics;
    let (w, h) = (cam.width as f32, cam.height as f32);
    let c2w = cam.c2w();
    let corner = |col: f32, row: f32| {
        c2w.transform_point3(Vec3::new((col - k.cx) / k.fx * depth, (row - k.cy) / k.fy * depth, depth))
    };
    [cam.center(), corner(0.0, 0.0), corner(w, 0.0), corner(w, h), corner(0.0, h)]
}

/// Draws `frusta` of size `depth` as seen by `view` (a camera of the viewport's
/// physical pixel size) into `rect`; segments behind the viewer are skipped.
pub fn draw_frusta(
    painter: &egui::Painter,
    rect: egui::Rect,
    pixels_per_point: f32,
    view: &Camera,
    frusta: &[Frustum],
    depth: f32,
) {
    let k = view.intrinsics;
    let project = |p: Vec3| {
        let c = view.to_camera(p);
        (c.z > 1e-3).then(|| rect.min + egui::vec2(k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy) / pixels_per_point)
    };
    for f in frusta {
        let pts = frustum_points(&f.camera, depth * f.scale);
        let stroke = egui::Stroke::new(if f.highlight { 2.5 } else { 1.2 }, f.color);
        let segment = |a: Vec3, b: Vec3| {
            if let (Some(a), Some(b)) = (project(a), project(b)) {
                painter.line_segment([a, b], stroke);
            }
        };
        for i in 1..5 {
            segment(pts[0], pts[i]);
            segment(pts[i], pts[if i == 4 { 1 } else { i + 1 }]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_project_to_the_image_corners() {
        let cam = Camera::look_at(64, 48, 0.9, Vec3::new(1.0, -2.0, 3.0), Vec3::ZERO, Vec3::NEG_Y);
        let pts = frustum_points(&cam, 0.5);
        assert!((pts[0] - cam.center()).length() < 1e-5);
        let k = cam.intrinsics;
        for (p, (u, v)) in pts[1..].iter().zip([(0.0, 0.0), (64.0, 0.0), (64.0, 48.0), (0.0, 48.0)]) {
            let c = cam.to_camera(*p);
            assert!((c.z - 0.5).abs() < 1e-4);
            assert!((k.fx * c.x / c.z + k.cx - u).abs() < 1e-3 && (k.fy * c.y / c.z + k.cy - v).abs() < 1e-3);
        }
    }
}
