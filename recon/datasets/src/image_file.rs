//! Reading dataset images as the official pipeline does: any bit depth, grey or
//! colour, alpha composited on white; EXIF orientation applied.

use std::path::Path;

use image::{DynamicImage, ImageDecoder, ImageReader, Rgb32FImage, RgbImage};
use ttt_scene::metrics::unit_to_u8;

use super::DatasetError;

fn decoder_error(path: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Image { path: path.into(), message: format!("cannot decode the image ({e})") }
}

/// The most pixels an image may have (8192 x 8192): the header's size is
/// checked before any pixel buffer is allocated, so a small file claiming
/// billions of pixels is refused instead of allocating gigabytes.
pub const MAX_PIXELS: u64 = 1 << 26;

fn open_decoder(path: &Path) -> Result<impl ImageDecoder, DatasetError> {
    let mut reader = ImageReader::open(path)
        .map_err(|error| DatasetError::Io { path: path.into(), error })?
        .with_guessed_format()
        .map_err(|error| DatasetError::Io { path: path.into(), error })?;
    // The decoders' own bound on what they allocate beside the pixels.
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(MAX_PIXELS * 8);
    reader.limits(limits);
    let decoder = reader.into_decoder().map_err(|e| decoder_error(path, e))?;
    let (w, h) = decoder.dimensions();
    if u64::from(w) * u64::from(h) > MAX_PIXELS {
        return Err(DatasetError::Image {
            path: path.into(),
            message: format!(
                "the image is {w} x {h} pixels ({:.0} megapixels): more than the {} megapixels an image may have",
                (u64::from(w) * u64::from(h)) as f64 / 1e6,
                MAX_PIXELS / 1_000_000
            ),
        });
    }
    Ok(decoder)
}

/// Width and height as displayed, i.e. after the EXIF orientation (reads the header only).
pub fn oriented_dimensions(path: &Path) -> Result<(u32, u32), DatasetError> {
    let mut decoder = open_decoder(path)?;
    let (w, h) = decoder.dimensions();
    let orientation = decoder.orientation().map_err(|e| decoder_error(path, e))?;
    Ok(if swaps_axes(orientation) { (h, w) } else { (w, h) })
}

fn swaps_axes(o: image::metadata::Orientation) -> bool {
    use image::metadata::Orientation::*;
    matches!(o, Rotate90 | Rotate270 | Rotate90FlipH | Rotate270FlipH)
}

/// The image as linear-in-file RGB floats in [0, 1], alpha composited on white.
pub fn load_rgb(path: &Path) -> Result<Rgb32FImage, DatasetError> {
    let mut decoder = open_decoder(path)?;
    let orientation = decoder.orientation().map_err(|e| decoder_error(path, e))?;
    let mut img = DynamicImage::from_decoder(decoder).map_err(|e| decoder_error(path, e))?;
    img.apply_orientation(orientation);
    Ok(composite_on_white(&img))
}

/// RGB(A) of any depth to RGB floats; alpha blended over white (`rgb * a + (1 - a)`).
pub fn composite_on_white(img: &DynamicImage) -> Rgb32FImage {
    let rgba = img.to_rgba32f();
    let (w, h) = rgba.dimensions();
    let mut out = Rgb32FImage::new(w, h);
    for (o, p) in out.pixels_mut().zip(rgba.pixels()) {
        let a = p[3].clamp(0.0, 1.0);
        for c in 0..3 {
            o[c] = p[c].clamp(0.0, 1.0) * a + (1.0 - a);
        }
    }
    out
}

/// Writes an 8-bit RGB image as PNG, atomically.
pub fn save_png(img: &RgbImage, path: &Path) -> std::io::Result<()> {
    ttt_scene::atomic_write::write_atomic(path, |w| {
        img.write_to(w, image::ImageFormat::Png).map_err(std::io::Error::other)
    })
}

/// An image in [0, 1] as 8-bit RGB (clamped and rounded), to write as PNG.
pub fn to_rgb8(img: &Rgb32FImage) -> RgbImage {
    RgbImage::from_fn(img.width(), img.height(), |x, y| image::Rgb(img.get_pixel(x, y).0.map(unit_to_u8)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, LumaA, Rgba};

    #[test]
    fn transparent_pixels_become_white_and_depths_agree() {
        let mut rgba8 = image::RgbaImage::new(2, 1);
        rgba8.put_pixel(0, 0, Rgba([255, 0, 0, 0]));
        rgba8.put_pixel(1, 0, Rgba([0, 0, 255, 255]));
        let out = composite_on_white(&DynamicImage::ImageRgba8(rgba8));
        assert_eq!(out.get_pixel(0, 0).0, [1.0, 1.0, 1.0]);
        assert_eq!(out.get_pixel(1, 0).0, [0.0, 0.0, 1.0]);
        // 16-bit grey with half alpha: 0 grey over white gives 0.5.
        let grey16: ImageBuffer<LumaA<u16>, Vec<u16>> = ImageBuffer::from_pixel(1, 1, LumaA([0, 32768]));
        let out = composite_on_white(&DynamicImage::ImageLumaA16(grey16));
        assert!((out.get_pixel(0, 0)[0] - 0.5).abs() < 1e-3);
    }

    #[test]
    fn sixteen_bit_png_reads_at_full_precision() {
        let dir = std::env::temp_dir().join(format!("ttt-img16-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.png");
        let img: ImageBuffer<image::Rgb<u16>, Vec<u16>> = ImageBuffer::from_pixel(3, 2, image::Rgb([65535, 1000, 0]));
        img.save(&p).unwrap();
        assert_eq!(oriented_dimensions(&p).unwrap(), (3, 2));
        let rgb = load_rgb(&p).unwrap();
        assert!((rgb.get_pixel(2, 1)[1] - 1000.0 / 65535.0).abs() < 1e-6);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn exif_orientation_is_applied() {
        use image::ImageEncoder;
        let dir = std::env::temp_dir().join(format!("ttt-imgexif-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("rotated.jpg");
        // A little-endian TIFF block with one IFD entry: Orientation (0x0112) = 6 (rotate 90).
        let mut exif = b"II*\0".to_vec();
        exif.extend(8u32.to_le_bytes());
        exif.extend(1u16.to_le_bytes());
        exif.extend(0x0112u16.to_le_bytes());
        exif.extend(3u16.to_le_bytes());
        exif.extend(1u32.to_le_bytes());
        exif.extend([6, 0, 0, 0]);
        exif.extend(0u32.to_le_bytes());
        let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(std::fs::File::create(&p).unwrap(), 95);
        enc.set_exif_metadata(exif).unwrap();
        let pixels: Vec<u8> =
            (0..16 * 8).flat_map(|i| if i % 16 < 8 { [250, 10, 10] } else { [10, 10, 250] }).collect();
        enc.write_image(&pixels, 16, 8, image::ExtendedColorType::Rgb8).unwrap();
        assert_eq!(oriented_dimensions(&p).unwrap(), (8, 16));
        let rgb = load_rgb(&p).unwrap();
        assert_eq!(rgb.dimensions(), (8, 16));
        // Rotated 90 degrees clockwise: the red left half of the file is now on top.
        assert!(rgb.get_pixel(4, 2)[0] > 0.8 && rgb.get_pixel(4, 13)[2] > 0.8);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Found by the `image` fuzz target: a 25 kB PNG whose header says 192 x 16777307.
    #[test]
    fn a_header_claiming_billions_of_pixels_is_refused_before_allocating() {
        let dir = std::env::temp_dir().join(format!("ttt-imghuge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("huge.png");
        std::fs::write(&p, include_bytes!("../../../fuzz/regressions/image/huge-height.png")).unwrap();
        for e in [oriented_dimensions(&p).unwrap_err(), load_rgb(&p).unwrap_err()] {
            let e = e.to_string();
            assert!(e.contains("huge.png") && e.contains("192 x 16777307") && e.contains("megapixels"), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn undecodable_file_names_the_file() {
        let dir = std::env::temp_dir().join(format!("ttt-imgbad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("broken.jpg");
        std::fs::write(&p, b"not a jpeg at all").unwrap();
        let e = load_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("broken.jpg"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
