//! Camera rays and the 12-channel posed input of tttLRM:
//! origin (3), unit direction (3), origin x direction (3), rgb*2-1 (3).

use candle_core::{Device, Result, Tensor};
use glam::{Mat3, Vec3};

use ttt_scene::camera::{pixel_direction, Intrinsics};

/// A view's camera as the model sees it: intrinsics in pixels and camera-to-world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewCamera {
    /// fx, fy, cx, cy.
    pub fxfycxcy: [f32; 4],
    /// Camera-to-world, row-major 4x4 (OpenCV axes).
    pub c2w: [[f32; 4]; 4],
}

impl ViewCamera {
    /// The model's view of a `Camera` (same intrinsics, camera-to-world rows).
    pub fn from_camera(cam: &ttt_scene::camera::Camera) -> Self {
        let k = cam.intrinsics;
        Self { fxfycxcy: [k.fx, k.fy, k.cx, k.cy], c2w: cam.c2w().transpose().to_cols_array_2d() }
    }

    /// Origin and unit direction of the ray through the centre of pixel (row, col).
    pub fn ray(&self, row: usize, col: usize) -> (Vec3, Vec3) {
        let [fx, fy, cx, cy] = self.fxfycxcy;
        let d = pixel_direction(Intrinsics { fx, fy, cx, cy }, row as f32, col as f32);
        let m = &self.c2w;
        let r = Mat3::from_cols(
            Vec3::new(m[0][0], m[1][0], m[2][0]),
            Vec3::new(m[0][1], m[1][1], m[2][1]),
            Vec3::new(m[0][2], m[1][2], m[2][2]),
        );
        let dir = r * d;
        (Vec3::new(m[0][3], m[1][3], m[2][3]), dir / dir.length())
    }
}

/// Ray origins and directions of all pixels, `[H*W]` row-major.
pub fn rays(cam: &ViewCamera, height: usize, width: usize) -> Vec<(Vec3, Vec3)> {
    (0..height).flat_map(|i| (0..width).map(move |j| cam.ray(i, j))).collect()
}

/// The posed input `[12, H, W]` of one view from its camera and RGB `[3, H, W]` in [0, 1].
pub fn posed_input(cam: &ViewCamera, rgb: &[f32], height: usize, width: usize, device: &Device) -> Result<Tensor> {
    let hw = height * width;
    let mut out = vec![0.0f32; 12 * hw];
    for (p, (o, d)) in rays(cam, height, width).into_iter().enumerate() {
        let m = o.cross(d);
        let ch = [
            o.x,
            o.y,
            o.z,
            d.x,
            d.y,
            d.z,
            m.x,
            m.y,
            m.z,
            rgb[p] * 2.0 - 1.0,
            rgb[hw + p] * 2.0 - 1.0,
            rgb[2 * hw + p] * 2.0 - 1.0,
        ];
        for (c, v) in ch.into_iter().enumerate() {
            out[c * hw + p] = v;
        }
    }
    Tensor::from_vec(out, (12, height, width), device)
}
