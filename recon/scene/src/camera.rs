//! Pinhole cameras in the OpenCV convention (x right, y down, z forward).

use glam::{Mat3, Mat4, Vec3};

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

/// Camera-space direction (not normalised) through the centre of pixel (row, col):
/// `((col + 0.5 - cx) / fx, (row + 0.5 - cy) / fy, 1)`.
pub fn pixel_direction(k: Intrinsics, row: f32, col: f32) -> Vec3 {
    Vec3::new((col + 0.5 - k.cx) / k.fx, (row + 0.5 - k.cy) / k.fy, 1.0)
}

/// A posed pinhole camera with its image size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// World-to-camera transform (rigid).
    pub w2c: Mat4,
}

impl Camera {
    /// A camera from a world-to-camera matrix.
    pub fn new(width: u32, height: u32, intrinsics: Intrinsics, w2c: Mat4) -> Self {
        Self { width, height, intrinsics, w2c }
    }

    /// A camera at `eye` looking at `target`, with `up` roughly opposite to image y,
    /// and a vertical field of view in radians; principal point at the image centre.
    pub fn look_at(width: u32, height: u32, fov_y: f32, eye: Vec3, target: Vec3, up: Vec3) -> Self {
        let fy = 0.5 * height as f32 / (0.5 * fov_y).tan();
        let intrinsics = Intrinsics { fx: fy, fy, cx: 0.5 * width as f32, cy: 0.5 * height as f32 };
        let z = (target - eye).normalize();
        let x = z.cross(up).normalize();
        // OpenCV: y points down in the image, so y = z x x.
        let y = z.cross(x);
        let r = Mat3::from_cols(x, y, z).transpose();
        let t = -(r * eye);
        let w2c = Mat4::from_cols(r.x_axis.extend(0.0), r.y_axis.extend(0.0), r.z_axis.extend(0.0), t.extend(1.0));
        Self { width, height, intrinsics, w2c }
    }

    /// Camera-to-world transform.
    pub fn c2w(&self) -> Mat4 {
        self.w2c.inverse()
    }

    /// The camera centre in world space.
    pub fn center(&self) -> Vec3 {
        self.c2w().w_axis.truncate()
    }

    /// Rotation part of world-to-camera.
    pub fn rotation(&self) -> Mat3 {
        Mat3::from_mat4(self.w2c)
    }

    /// World point to camera space.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        self.w2c.transform_point3(p)
    }

    /// Ray through the centre of pixel (row, col): origin and unit direction, world space.
    pub fn ray(&self, row: f32, col: f32) -> (Vec3, Vec3) {
        let d_cam = pixel_direction(self.intrinsics, row, col);
        let c2w = self.c2w();
        (c2w.w_axis.truncate(), (Mat3::from_mat4(c2w) * d_cam).normalize())
    }

    /// The same pose with the image resized to `width` x `height` (intrinsics scaled).
    pub fn resized(&self, width: u32, height: u32) -> Self {
        let sx = width as f32 / self.width as f32;
        let sy = height as f32 / self.height as f32;
        let k = self.intrinsics;
        Self {
            width,
            height,
            intrinsics: Intrinsics { fx: k.fx * sx, fy: k.fy * sy, cx: k.cx * sx, cy: k.cy * sy },
            w2c: self.w2c,
        }
    }
}

impl Camera {
    /// The band of `count` image rows from `first` as a camera of its own (same rays).
    pub fn rows(&self, first: u32, count: u32) -> Self {
        let k = self.intrinsics;
        Self { height: count, intrinsics: Intrinsics { cy: k.cy - first as f32, ..k }, ..*self }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_band_of_rows_sees_the_same_rays() {
        let cam = Camera::look_at(64, 48, 1.0, Vec3::new(1.0, -2.0, 3.0), Vec3::ZERO, Vec3::new(0.0, -1.0, 0.0));
        let band = cam.rows(20, 8);
        assert_eq!(band.height, 8);
        for (r, c) in [(0.0, 0.0), (7.0, 63.0), (3.0, 17.0)] {
            let (a, b) = (cam.ray(r + 20.0, c), band.ray(r, c));
            assert!((a.0 - b.0).length() < 1e-6 && (a.1 - b.1).length() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn look_at_projects_target_to_centre() {
        let cam = Camera::look_at(64, 48, 1.0, Vec3::new(1.0, -2.0, 3.0), Vec3::ZERO, Vec3::new(0.0, -1.0, 0.0));
        let p = cam.to_camera(Vec3::ZERO);
        assert!(p.x.abs() < 1e-5 && p.y.abs() < 1e-5 && p.z > 0.0);
        assert!((cam.center() - Vec3::new(1.0, -2.0, 3.0)).length() < 1e-5);
        // A point above the target (world -y is up here) lands in the upper image half.
        let up = cam.to_camera(Vec3::new(0.0, -0.5, 0.0));
        assert!(up.y < 0.0);
    }

    #[test]
    fn ray_through_principal_point_is_forward() {
        let cam = Camera::look_at(64, 48, 1.0, Vec3::new(0.0, 0.0, -5.0), Vec3::ZERO, Vec3::NEG_Y);
        let (o, d) = cam.ray(23.5, 31.5);
        assert!((o - Vec3::new(0.0, 0.0, -5.0)).length() < 1e-5);
        assert!((d - Vec3::Z).length() < 1e-5);
    }
}
