//! Rendered images and PNG output.

use std::path::Path;

/// A rendered image: display RGB (background included), alpha and expected depth.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// Row-major RGB, top row first.
    pub rgb: Vec<[f32; 3]>,
    /// 1 - final transmittance.
    pub alpha: Vec<f32>,
    /// Expected depth (alpha-normalised); 0 where nothing was drawn. Empty if not computed.
    pub depth: Vec<f32>,
}

impl Image {
    /// 8-bit RGB, clamped to [0, 1] and rounded.
    pub fn to_rgb8(&self) -> image::RgbImage {
        let mut out = image::RgbImage::new(self.width, self.height);
        for (px, c) in out.pixels_mut().zip(&self.rgb) {
            *px = image::Rgb(c.map(ttt_scene::metrics::unit_to_u8));
        }
        out
    }

    /// Largest absolute RGB difference to another image of the same size.
    pub fn max_abs_rgb_diff(&self, other: &Image) -> f32 {
        self.rgb.iter().zip(&other.rgb).flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs())).fold(0.0, f32::max)
    }

    /// Mean absolute RGB difference to another image of the same size.
    pub fn mean_abs_rgb_diff(&self, other: &Image) -> f32 {
        let sum: f64 =
            self.rgb.iter().zip(&other.rgb).flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs() as f64)).sum();
        (sum / (3 * self.rgb.len().max(1)) as f64) as f32
    }
}

/// Writes an 8-bit RGB PNG atomically.
pub fn save_png(image: &Image, path: &Path) -> Result<(), image::ImageError> {
    let rgb = image.to_rgb8();
    ttt_scene::atomic_write::write_atomic(path, |w| {
        rgb.write_to(w, image::ImageFormat::Png).map_err(std::io::Error::other)
    })
    .map_err(image::ImageError::IoError)
}
