//! Resize-to-cover and centre crop to the model resolution, intrinsics adjusted.

use image::{imageops, Rgb32FImage};

use ttt_scene::camera::{Camera, Intrinsics};

/// How an image of `src` size maps onto the target: scale to cover, then crop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropPlan {
    /// Size after resizing (covers the target in both axes).
    pub resized: (u32, u32),
    /// Pixels cut from the left and the top of the resized image.
    pub left: u32,
    pub top: u32,
    /// The target size.
    pub target: (u32, u32),
}

impl CropPlan {
    /// One scale `max(tw / w, th / h)` for both axes (no distortion), rounded
    /// sizes, and a centred crop of the overhang.
    pub fn cover(src: (u32, u32), target: (u32, u32)) -> Self {
        let s = (target.0 as f64 / src.0 as f64).max(target.1 as f64 / src.1 as f64);
        let resized =
            (((src.0 as f64 * s).round() as u32).max(target.0), ((src.1 as f64 * s).round() as u32).max(target.1));
        Self { resized, left: (resized.0 - target.0) / 2, top: (resized.1 - target.1) / 2, target }
    }

    /// The camera of the cropped image: focal scaled per axis by the actual
    /// resize ratio, principal point scaled and shifted by the crop.
    pub fn camera(&self, cam: &Camera) -> Camera {
        let sx = self.resized.0 as f32 / cam.width as f32;
        let sy = self.resized.1 as f32 / cam.height as f32;
        let k = cam.intrinsics;
        let intrinsics = Intrinsics {
            fx: k.fx * sx,
            fy: k.fy * sy,
            cx: k.cx * sx - self.left as f32,
            cy: k.cy * sy - self.top as f32,
        };
        Camera::new(self.target.0, self.target.1, intrinsics, cam.w2c)
    }

    /// The image resized (Lanczos3, as PIL's LANCZOS in the official loader) and cropped.
    pub fn image(&self, img: &Rgb32FImage) -> Rgb32FImage {
        let resized = if img.dimensions() == self.resized {
            img.clone()
        } else {
            imageops::resize(img, self.resized.0, self.resized.1, imageops::FilterType::Lanczos3)
        };
        let mut out = imageops::crop_imm(&resized, self.left, self.top, self.target.0, self.target.1).to_image();
        // Lanczos overshoots at edges; images stay in [0, 1].
        for v in out.iter_mut() {
            *v = v.clamp(0.0, 1.0);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Mat4, Vec3};

    #[test]
    fn crop_keeps_the_principal_ray_on_the_same_world_point() {
        // 1000x658 into 48x32: width-limited scale 0.048 gives 31.6 rows < 32, so height decides.
        let k = Intrinsics { fx: 2048.0, fy: 2046.0, cx: 500.0, cy: 329.0 };
        let cam = Camera::new(1000, 658, k, Mat4::IDENTITY);
        let plan = CropPlan::cover((1000, 658), (48, 32));
        assert_eq!(plan.resized.1, 32);
        assert!(plan.resized.0 >= 48);
        let c = plan.camera(&cam);
        // A world point lands where the resized-then-cropped pixel grid puts it:
        // original pixel u maps to u * resized_w / 1000 - left.
        let p = Vec3::new(0.3, -0.2, 5.0);
        let u0 = k.fx * p.x / p.z + k.cx;
        let v0 = k.fy * p.y / p.z + k.cy;
        let u = c.intrinsics.fx * p.x / p.z + c.intrinsics.cx;
        let v = c.intrinsics.fy * p.y / p.z + c.intrinsics.cy;
        let (sx, sy) = (plan.resized.0 as f32 / 1000.0, plan.resized.1 as f32 / 658.0);
        assert!(
            (u - (u0 * sx - plan.left as f32)).abs() < 1e-3 && (v - (v0 * sy - plan.top as f32)).abs() < 1e-3,
            "{u} {v}"
        );
        // Centre crop: the principal point stays within half a pixel of the centre.
        assert!((c.intrinsics.cx - 24.0).abs() <= 0.5 && (c.intrinsics.cy - 16.0).abs() <= 0.5);
        // A pixel at the original image's left edge maps to -left in the new one.
        let ratio = plan.resized.0 as f32 / 1000.0;
        assert!((c.intrinsics.fx - 2048.0 * ratio).abs() < 1e-3);
    }

    #[test]
    fn image_is_resized_and_centre_cropped() {
        let mut img = Rgb32FImage::new(20, 10);
        for (x, _, p) in img.enumerate_pixels_mut() {
            *p = image::Rgb([x as f32 / 19.0, 0.5, 1.0]);
        }
        let plan = CropPlan::cover((20, 10), (10, 10));
        assert_eq!((plan.resized, plan.left, plan.top), ((20, 10), 5, 0));
        let out = plan.image(&img);
        assert_eq!(out.dimensions(), (10, 10));
        assert!((out.get_pixel(0, 0)[0] - 5.0 / 19.0).abs() < 1e-6);
    }
}
