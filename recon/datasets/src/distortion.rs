//! Lens distortion and undistortion to pinhole images.
//!
//! The models and their parameter orders are COLMAP's (the 9 models with
//! distortion of its 11), plus nerfstudio's OPENCV variant with four radial
//! terms as `transforms.json` stores it. `distort` maps normalised pinhole
//! coordinates (x/z, y/z) to where the lens puts them; undistorting an image
//! looks up, for every pixel of the pinhole image with the same focal length
//! and principal point, the distorted pixel it comes from (bilinear; white
//! outside the photo, the background the pipeline composites on).

use image::Rgb32FImage;
use rayon::prelude::*;
use ttt_scene::Intrinsics;

use crate::colmap::CameraModel;

/// A lens model with distortion parameters (focal length and principal point are the camera's).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LensModel {
    /// COLMAP `SIMPLE_RADIAL`: k.
    SimpleRadial,
    /// COLMAP `RADIAL`: k1 k2.
    Radial,
    /// COLMAP `OPENCV`: k1 k2 p1 p2.
    Opencv,
    /// COLMAP `OPENCV_FISHEYE` (and nerfstudio's): k1 k2 k3 k4 on the angle.
    OpencvFisheye,
    /// COLMAP `FULL_OPENCV`: k1 k2 p1 p2 k3 k4 k5 k6 (rational radial).
    FullOpencv,
    /// COLMAP `FOV`: omega.
    Fov,
    /// COLMAP `SIMPLE_RADIAL_FISHEYE`: k.
    SimpleRadialFisheye,
    /// COLMAP `RADIAL_FISHEYE`: k1 k2.
    RadialFisheye,
    /// COLMAP `THIN_PRISM_FISHEYE`: k1 k2 p1 p2 k3 k4 sx1 sy1.
    ThinPrismFisheye,
    /// nerfstudio / instant-ngp `OPENCV` in `transforms.json`: k1 k2 k3 k4 p1 p2.
    NerfstudioOpencv,
}

impl LensModel {
    /// The model's name in its source format (COLMAP's table for COLMAP's models).
    pub fn name(self) -> &'static str {
        match CameraModel::from_lens(self) {
            Some(m) => m.name(),
            None => "OPENCV (k1 k2 k3 k4 p1 p2)",
        }
    }

    /// How many distortion parameters the model takes (COLMAP's count less the intrinsics).
    pub fn param_count(self) -> usize {
        match CameraModel::from_lens(self) {
            Some(m) => m.param_count() - m.intrinsic_count(),
            None => 6,
        }
    }
}

/// Lens distortion a camera carries; images are undistorted to pinhole as they load.
#[derive(Clone, Debug, PartialEq)]
pub struct Distortion {
    pub model: LensModel,
    /// The distortion parameters only, in the model's order.
    pub params: Vec<f64>,
}

/// The fisheye angle polynomial `theta (1 + k1 theta^2 + k2 theta^4 + ...)` as a factor on (x, y).
fn fisheye_factor(r: f64, ks: &[f64]) -> f64 {
    if r < 1e-12 {
        return 1.0;
    }
    let theta = r.atan();
    let t2 = theta * theta;
    let mut poly = 0.0;
    for k in ks.iter().rev() {
        poly = (poly + k) * t2;
    }
    theta * (1.0 + poly) / r
}

impl Distortion {
    /// Where the lens puts the normalised pinhole point (x, y): its normalised distorted coordinates.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let p = &self.params;
        let (x2, y2, xy) = (x * x, y * y, x * y);
        let r2 = x2 + y2;
        match self.model {
            LensModel::SimpleRadial => {
                let s = 1.0 + p[0] * r2;
                (x * s, y * s)
            }
            LensModel::Radial => {
                let s = 1.0 + p[0] * r2 + p[1] * r2 * r2;
                (x * s, y * s)
            }
            LensModel::Opencv => {
                let s = 1.0 + p[0] * r2 + p[1] * r2 * r2;
                (x * s + 2.0 * p[2] * xy + p[3] * (r2 + 2.0 * x2), y * s + 2.0 * p[3] * xy + p[2] * (r2 + 2.0 * y2))
            }
            LensModel::FullOpencv => {
                let (r4, r6) = (r2 * r2, r2 * r2 * r2);
                let s = (1.0 + p[0] * r2 + p[1] * r4 + p[4] * r6) / (1.0 + p[5] * r2 + p[6] * r4 + p[7] * r6);
                (x * s + 2.0 * p[2] * xy + p[3] * (r2 + 2.0 * x2), y * s + 2.0 * p[3] * xy + p[2] * (r2 + 2.0 * y2))
            }
            LensModel::NerfstudioOpencv => {
                let s = 1.0 + r2 * (p[0] + r2 * (p[1] + r2 * (p[2] + r2 * p[3])));
                (x * s + 2.0 * p[4] * xy + p[5] * (r2 + 2.0 * x2), y * s + 2.0 * p[5] * xy + p[4] * (r2 + 2.0 * y2))
            }
            LensModel::OpencvFisheye => {
                let s = fisheye_factor(r2.sqrt(), &p[..4]);
                (x * s, y * s)
            }
            LensModel::SimpleRadialFisheye => {
                let s = fisheye_factor(r2.sqrt(), &p[..1]);
                (x * s, y * s)
            }
            LensModel::RadialFisheye => {
                let s = fisheye_factor(r2.sqrt(), &p[..2]);
                (x * s, y * s)
            }
            LensModel::ThinPrismFisheye => {
                let s = fisheye_factor(r2.sqrt(), &[p[0], p[1], p[4], p[5]]);
                let (u, v) = (x * s, y * s);
                let (u2, v2, uv) = (u * u, v * v, u * v);
                let rr2 = u2 + v2;
                (
                    u + 2.0 * p[2] * uv + p[3] * (rr2 + 2.0 * u2) + p[6] * rr2,
                    v + 2.0 * p[3] * uv + p[2] * (rr2 + 2.0 * v2) + p[7] * rr2,
                )
            }
            LensModel::Fov => {
                let omega = p[0];
                let factor = if omega * omega < 1e-4 {
                    // The limit for a vanishing field-of-view parameter.
                    omega * omega * r2 / 3.0 - omega * omega / 12.0 + 1.0
                } else if r2 < 1e-4 {
                    let t = (omega / 2.0).tan();
                    -2.0 * t * (4.0 * r2 * t * t - 3.0) / (3.0 * omega)
                } else {
                    let r = r2.sqrt();
                    (r * 2.0 * (omega / 2.0).tan()).atan() / (r * omega)
                };
                (x * factor, y * factor)
            }
        }
    }
}

/// The pinhole image (same size, focal length and principal point) of a photo taken through `d`.
pub fn undistort_image(img: &Rgb32FImage, k: &Intrinsics, d: &Distortion) -> Rgb32FImage {
    let (w, h) = img.dimensions();
    let (fx, fy, cx, cy) = (k.fx as f64, k.fy as f64, k.cx as f64, k.cy as f64);
    let src = img.as_raw();
    let mut out = vec![1.0f32; src.len()];
    out.par_chunks_mut(3 * w as usize).enumerate().for_each(|(row, line)| {
        for col in 0..w as usize {
            // Pixel centres sit at +0.5, the convention of the cameras' principal points.
            let (x, y) = ((col as f64 + 0.5 - cx) / fx, (row as f64 + 0.5 - cy) / fy);
            let (xd, yd) = d.distort(x, y);
            let (sx, sy) = (xd * fx + cx - 0.5, yd * fy + cy - 0.5);
            if let Some(rgb) = bilinear(src, w, h, sx, sy) {
                line[3 * col..3 * col + 3].copy_from_slice(&rgb);
            }
        }
    });
    Rgb32FImage::from_raw(w, h, out).expect("the buffer has the image's size")
}

/// Bilinear lookup at pixel-index coordinates; `None` outside the image.
fn bilinear(src: &[f32], w: u32, h: u32, x: f64, y: f64) -> Option<[f32; 3]> {
    if !(x > -0.5 && y > -0.5 && x < w as f64 - 0.5 && y < h as f64 - 0.5) {
        return None;
    }
    let (x, y) = (x.clamp(0.0, w as f64 - 1.0), y.clamp(0.0, h as f64 - 1.0));
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w as usize - 1), (y0 + 1).min(h as usize - 1));
    let (ax, ay) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let at = |xi: usize, yi: usize, c: usize| src[3 * (yi * w as usize + xi) + c];
    Some([0, 1, 2].map(|c| {
        let top = at(x0, y0, c) * (1.0 - ax) + at(x1, y0, c) * ax;
        let bottom = at(x0, y1, c) * (1.0 - ax) + at(x1, y1, c) * ax;
        top * (1.0 - ay) + bottom * ay
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [LensModel; 10] = [
        LensModel::SimpleRadial,
        LensModel::Radial,
        LensModel::Opencv,
        LensModel::OpencvFisheye,
        LensModel::FullOpencv,
        LensModel::Fov,
        LensModel::SimpleRadialFisheye,
        LensModel::RadialFisheye,
        LensModel::ThinPrismFisheye,
        LensModel::NerfstudioOpencv,
    ];

    #[test]
    fn zero_parameters_are_the_identity_except_the_fisheyes() {
        for m in ALL {
            let d = Distortion { model: m, params: vec![0.0; m.param_count()] };
            let (xd, yd) = d.distort(0.3, -0.2);
            let fisheye = matches!(
                m,
                LensModel::OpencvFisheye
                    | LensModel::SimpleRadialFisheye
                    | LensModel::RadialFisheye
                    | LensModel::ThinPrismFisheye
            );
            if fisheye {
                // An equidistant fisheye: the angle atan(r) becomes the radius.
                let r = (0.3f64 * 0.3 + 0.2 * 0.2).sqrt();
                let s = r.atan() / r;
                assert!((xd - 0.3 * s).abs() < 1e-12 && (yd + 0.2 * s).abs() < 1e-12, "{m:?}");
            } else if m == LensModel::Fov {
                // omega 0 is the pinhole limit.
                assert!((xd - 0.3).abs() < 1e-12 && (yd + 0.2).abs() < 1e-12, "{m:?}: {xd} {yd}");
            } else {
                assert_eq!((xd, yd), (0.3, -0.2), "{m:?}");
            }
        }
    }

    #[test]
    fn known_values_of_the_radial_and_tangential_terms() {
        let d = Distortion { model: LensModel::SimpleRadial, params: vec![0.1] };
        let (x, y) = d.distort(0.5, 0.0);
        assert!((x - 0.5125).abs() < 1e-12 && y == 0.0);
        // OPENCV tangential: p1 moves y by p1 (r^2 + 2y^2), x by 2 p1 x y.
        let d = Distortion { model: LensModel::Opencv, params: vec![0.0, 0.0, 0.01, 0.0] };
        let (x, y) = d.distort(0.2, 0.1);
        assert!((x - (0.2 + 2.0 * 0.01 * 0.02)).abs() < 1e-12 && (y - (0.1 + 0.01 * (0.05 + 0.02))).abs() < 1e-12);
        // FULL_OPENCV with only k1 equals OPENCV with the same k1; nerfstudio's with k1 too.
        let full = Distortion { model: LensModel::FullOpencv, params: vec![0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] };
        let cv = Distortion { model: LensModel::Opencv, params: vec![0.05, 0.0, 0.0, 0.0] };
        let ns = Distortion { model: LensModel::NerfstudioOpencv, params: vec![0.05, 0.0, 0.0, 0.0, 0.0, 0.0] };
        assert_eq!(full.distort(0.3, 0.4), cv.distort(0.3, 0.4));
        assert!((ns.distort(0.3, 0.4).0 - cv.distort(0.3, 0.4).0).abs() < 1e-15);
    }

    /// A blob photographed through the lens lands, after undistortion, where the pinhole camera sees it.
    #[test]
    fn undistortion_puts_a_point_back_at_its_pinhole_pixel() {
        let (w, h) = (160u32, 120u32);
        let k = Intrinsics { fx: 100.0, fy: 95.0, cx: 81.0, cy: 58.5 };
        for (m, params) in [
            (LensModel::SimpleRadial, vec![-0.2]),
            (LensModel::Opencv, vec![0.1, -0.05, 0.004, -0.003]),
            (LensModel::OpencvFisheye, vec![0.05, 0.01, 0.0, 0.0]),
        ] {
            let d = Distortion { model: m, params };
            // The pinhole point (x, y) and where the distorted photo shows it.
            let (x, y) = (0.45, -0.3);
            let (xd, yd) = d.distort(x, y);
            let blob = (xd * 100.0 + 81.0, yd * 95.0 + 58.5);
            let photo = Rgb32FImage::from_fn(w, h, |c, r| {
                let d2 = (c as f64 + 0.5 - blob.0).powi(2) + (r as f64 + 0.5 - blob.1).powi(2);
                let v = 1.0 - (-d2 / 8.0).exp() as f32;
                image::Rgb([v, v, v])
            });
            let flat = undistort_image(&photo, &k, &d);
            // Darkness-weighted centroid of the undistorted blob.
            let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
            for (c, r, p) in flat.enumerate_pixels() {
                let wgt = (1.0 - p.0[0]) as f64;
                if wgt > 0.05 {
                    sx += wgt * (c as f64 + 0.5);
                    sy += wgt * (r as f64 + 0.5);
                    sw += wgt;
                }
            }
            let (px, py) = (x * 100.0 + 81.0, y * 95.0 + 58.5);
            assert!(
                (sx / sw - px).abs() < 0.3 && (sy / sw - py).abs() < 0.3,
                "{m:?}: ({}, {}) vs ({px}, {py})",
                sx / sw,
                sy / sw
            );
        }
    }

    #[test]
    fn pixels_the_photo_does_not_cover_are_white() {
        let d = Distortion { model: LensModel::SimpleRadial, params: vec![0.8] };
        let k = Intrinsics { fx: 20.0, fy: 20.0, cx: 16.0, cy: 16.0 };
        let black = Rgb32FImage::from_pixel(32, 32, image::Rgb([0.0; 3]));
        let flat = undistort_image(&black, &k, &d);
        assert_eq!(flat.get_pixel(0, 0).0, [1.0; 3], "the corner maps outside the photo");
        assert_eq!(flat.get_pixel(16, 16).0, [0.0; 3]);
    }
}
