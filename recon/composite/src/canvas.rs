//! Composition of registered frames into one view: the band-limited canvas, the
//! normalised span, distance-transform feathering with later frames overwriting,
//! trimming, small-radius inpainting and the crop to the reference height.

use image::{GrayImage, Luma, Rgb, Rgb32FImage};
use imageproc::distance_transform::euclidean_squared_distance_transform;
use rayon::prelude::*;

use crate::homography::Homography;
use crate::registration::frame_corners;

/// How a (sub-)window becomes a composite.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CanvasOptions {
    /// The band keeps rows within this fraction of the reference height above and below it.
    pub band: f64,
    /// Feather radius: a frame's weight ramps from 0 at its border to 1 this many pixels in.
    pub feather: f32,
    /// The δ of the normalised accumulation (keeps uncovered pixels at zero weight finite).
    pub delta: f32,
    /// Margins whose rows or columns are covered less than this fraction are trimmed.
    pub trim_coverage: f32,
    /// Voids within this many pixels of covered ones are inpainted; farther ones stay white.
    pub inpaint_radius: u32,
    /// Crop the composite to the reference frame's rows (a regular token grid).
    pub crop_to_reference_height: bool,
}

impl Default for CanvasOptions {
    fn default() -> Self {
        Self {
            band: 0.25,
            feather: 16.0,
            delta: 1e-6,
            trim_coverage: 0.5,
            inpaint_radius: 3,
            crop_to_reference_height: true,
        }
    }
}

/// Per-pixel state of a composite.
pub mod coverage {
    /// No frame covers the pixel and inpainting did not reach it (left white).
    pub const VOID: u8 = 0;
    /// Filled by inpainting from covered neighbours.
    pub const INPAINTED: u8 = 128;
    /// Covered by at least one warped frame.
    pub const COVERED: u8 = 255;
}

/// One frame as composition sees it: its image and its warp to the reference.
#[derive(Clone, Copy, Debug)]
pub struct WarpInput<'a> {
    pub image: &'a Rgb32FImage,
    /// `H_{i->ref}`.
    pub to_reference: Homography,
}

/// A composite view: its pixels, where they came from, and where it sits relative to the reference.
#[derive(Clone, Debug)]
pub struct CompositeImage {
    pub image: Rgb32FImage,
    /// `coverage::*` per pixel.
    pub coverage: GrayImage,
    /// Index (into the inputs) of the frame with the largest weight at each pixel; `u16::MAX` where none.
    pub owner: Vec<u16>,
    /// Canvas pixel = reference pixel + offset (the global translation, after trimming and cropping).
    pub offset: [f64; 2],
    /// Normalised span of the inputs' supports.
    pub span: f64,
}

/// The x and y extent of a warped frame's support clipped to the rows `[y0, y1]`; `None` when
/// the warp sends a corner to infinity or the support misses the band.
pub fn clipped_extent(to_reference: &Homography, size: (u32, u32), rows: (f64, f64)) -> Option<[f64; 4]> {
    let quad: Vec<[f64; 2]> = frame_corners(size).iter().map(|&c| to_reference.apply(c)).collect::<Option<_>>()?;
    // Sutherland-Hodgman against the two horizontal lines of the band.
    let clip = |poly: Vec<[f64; 2]>, y: f64, keep_below: bool| -> Vec<[f64; 2]> {
        let inside = |p: &[f64; 2]| if keep_below { p[1] >= y } else { p[1] <= y };
        let mut out = Vec::new();
        for i in 0..poly.len() {
            let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
            let (ia, ib) = (inside(&a), inside(&b));
            if ia {
                out.push(a);
            }
            if ia != ib {
                let t = (y - a[1]) / (b[1] - a[1]);
                out.push([a[0] + t * (b[0] - a[0]), y]);
            }
        }
        out
    };
    let poly = clip(clip(quad, rows.0, true), rows.1, false);
    if poly.is_empty() {
        return None;
    }
    let fold = |f: fn(f64, f64) -> f64, k: usize, init: f64| poly.iter().fold(init, |m, p| f(m, p[k]));
    Some([
        fold(f64::min, 0, f64::INFINITY),
        fold(f64::max, 0, f64::NEG_INFINITY),
        fold(f64::min, 1, f64::INFINITY),
        fold(f64::max, 1, f64::NEG_INFINITY),
    ])
}

/// The rows of the band around a reference frame of height `h0`.
pub fn band_rows(h0: u32, band: f64) -> (f64, f64) {
    let h = h0 as f64;
    (-band * h, (1.0 + band) * h)
}

/// `span({H_{i->0}}) = |B_x(∪ S_i)| / W_0` over the band-limited supports; `None` when a warp is degenerate.
pub fn normalized_span(frames: &[(Homography, (u32, u32))], reference: (u32, u32), band: f64) -> Option<f64> {
    let rows = band_rows(reference.1, band);
    let (mut x0, mut x1) = (f64::INFINITY, f64::NEG_INFINITY);
    for (h, size) in frames {
        let e = clipped_extent(h, *size, rows)?;
        x0 = x0.min(e[0]);
        x1 = x1.max(e[1]);
    }
    Some((x1 - x0) / reference.0 as f64)
}

/// Bilinear sample at continuous pixel coordinates (centres at +0.5), clamped at the edges.
fn sample(img: &Rgb32FImage, x: f64, y: f64) -> [f32; 3] {
    let (w, h) = img.dimensions();
    let fx = (x - 0.5).clamp(0.0, w as f64 - 1.0);
    let fy = (y - 0.5).clamp(0.0, h as f64 - 1.0);
    let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = ((fx - x0 as f64) as f32, (fy - y0 as f64) as f32);
    let p = |x, y| img.get_pixel(x, y).0;
    let (a, b, c, d) = (p(x0, y0), p(x1, y0), p(x0, y1), p(x1, y1));
    std::array::from_fn(|k| {
        let top = a[k] + (b[k] - a[k]) * tx;
        let bottom = c[k] + (d[k] - c[k]) * tx;
        top + (bottom - top) * ty
    })
}

/// A frame warped onto the canvas: colours and validity.
struct Warped {
    rgb: Vec<[f32; 3]>,
    valid: Vec<bool>,
}

/// Inverse-maps every canvas pixel into the frame (`canvas = reference + offset`).
fn warp(input: &WarpInput, size: (u32, u32), offset: [f64; 2]) -> Option<Warped> {
    let from_reference = input.to_reference.inverse()?;
    let (iw, ih) = (input.image.width() as f64, input.image.height() as f64);
    let (w, h) = (size.0 as usize, size.1 as usize);
    let mut rgb = vec![[0f32; 3]; w * h];
    let mut valid = vec![false; w * h];
    rgb.par_chunks_mut(w).zip(valid.par_chunks_mut(w)).enumerate().for_each(|(row, (rgb, valid))| {
        for col in 0..w {
            let q = [col as f64 + 0.5 - offset[0], row as f64 + 0.5 - offset[1]];
            if let Some(s) = from_reference.apply(q) {
                if s[0] >= 0.0 && s[1] >= 0.0 && s[0] <= iw && s[1] <= ih {
                    rgb[col] = sample(input.image, s[0], s[1]);
                    valid[col] = true;
                }
            }
        }
    });
    Some(Warped { rgb, valid })
}

/// Feather weights `W(x) = min(d(x) / r, 1)`, `d` the Euclidean distance to the nearest pixel
/// outside the support (the canvas border counts as outside); 0 outside the support.
pub fn feather_weights(valid: &[bool], size: (u32, u32), radius: f32) -> Vec<f32> {
    let (w, h) = size;
    // Foreground of the transform = invalid pixels, with a one-pixel invalid frame around.
    let mut mask = GrayImage::from_pixel(w + 2, h + 2, Luma([255]));
    for y in 0..h {
        for x in 0..w {
            if valid[(y * w + x) as usize] {
                mask.put_pixel(x + 1, y + 1, Luma([0]));
            }
        }
    }
    let d2 = euclidean_squared_distance_transform(&mask);
    let r = radius.max(1e-3);
    (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| {
            if valid[(y * w + x) as usize] {
                ((d2.get_pixel(x + 1, y + 1)[0].sqrt() as f32) / r).min(1.0)
            } else {
                0.0
            }
        })
        .collect()
}

/// Effective weights with later frames overwriting: `E_i = W_i Π_{j>i} (1 - W_j)`.
pub fn overwrite_weights(weights: &[Vec<f32>]) -> Vec<Vec<f32>> {
    let n = weights.first().map_or(0, Vec::len);
    let mut out = weights.to_vec();
    let mut remaining = vec![1f32; n];
    for (e, w) in out.iter_mut().zip(weights).rev() {
        for p in 0..n {
            e[p] = w[p] * remaining[p];
            remaining[p] *= 1.0 - w[p];
        }
    }
    out
}

/// Fills voids (coverage 0) within `radius` pixels of covered ones, one ring per pass, each
/// ring from the mean of its already-filled 8-neighbours (the order of Telea's fast marching,
/// with a plain average in place of its gradient term). Covered pixels are never touched.
pub fn inpaint_voids(image: &mut Rgb32FImage, coverage: &mut GrayImage, radius: u32) {
    let (w, h) = image.dimensions();
    for _ in 0..radius {
        let snapshot = coverage.clone();
        let colours = image.clone();
        let mut changed = false;
        for y in 0..h {
            for x in 0..w {
                if snapshot.get_pixel(x, y)[0] != coverage::VOID {
                    continue;
                }
                let (mut acc, mut wsum) = ([0f32; 3], 0f32);
                for dy in -1i32..=1 {
                    for dx in -1i32..=1 {
                        let (nx, ny) = (x as i32 + dx, y as i32 + dy);
                        if (dx, dy) == (0, 0) || nx < 0 || ny < 0 || nx >= w as i32 || ny >= h as i32 {
                            continue;
                        }
                        if snapshot.get_pixel(nx as u32, ny as u32)[0] == coverage::VOID {
                            continue;
                        }
                        let wt = if dx == 0 || dy == 0 { 1.0 } else { std::f32::consts::FRAC_1_SQRT_2 };
                        let c = colours.get_pixel(nx as u32, ny as u32).0;
                        for k in 0..3 {
                            acc[k] += wt * c[k];
                        }
                        wsum += wt;
                    }
                }
                if wsum > 0.0 {
                    image.put_pixel(x, y, Rgb(acc.map(|a| a / wsum)));
                    coverage.put_pixel(x, y, Luma([coverage::INPAINTED]));
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
}

/// Rows or columns `[first, last)` to keep: margins covered less than `min_fraction` are dropped.
fn trimmed_range(count: usize, covered_fraction: impl Fn(usize) -> f32, min_fraction: f32) -> (usize, usize) {
    let mut first = 0;
    while first < count && covered_fraction(first) < min_fraction {
        first += 1;
    }
    let mut last = count;
    while last > first && covered_fraction(last - 1) < min_fraction {
        last -= 1;
    }
    (first, last)
}

/// Composes frames (the first is the reference, its warp the identity) into one view.
/// `None` when a warp is degenerate or nothing survives trimming.
pub fn compose(inputs: &[WarpInput], opts: &CanvasOptions) -> Option<CompositeImage> {
    let reference = inputs.first()?.image.dimensions();
    let sizes: Vec<(Homography, (u32, u32))> = inputs.iter().map(|f| (f.to_reference, f.image.dimensions())).collect();
    let span = normalized_span(&sizes, reference, opts.band)?;
    // The band-limited canvas: the union of clipped supports, translated to non-negative coordinates.
    let rows = band_rows(reference.1, opts.band);
    let mut ext = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
    for (h, size) in &sizes {
        let e = clipped_extent(h, *size, rows)?;
        ext = [ext[0].min(e[0]), ext[1].max(e[1]), ext[2].min(e[2]), ext[3].max(e[3])];
    }
    let (x0, y0) = (ext[0].floor(), ext[2].floor());
    let size = ((ext[1].ceil() - x0).max(1.0) as u32, (ext[3].ceil() - y0).max(1.0) as u32);
    let offset = [-x0, -y0];
    let n = (size.0 * size.1) as usize;

    let warped: Vec<Warped> = inputs.iter().map(|f| warp(f, size, offset)).collect::<Option<_>>()?;
    let weights: Vec<Vec<f32>> = warped.par_iter().map(|wp| feather_weights(&wp.valid, size, opts.feather)).collect();
    let effective = overwrite_weights(&weights);

    let mut image = Rgb32FImage::from_pixel(size.0, size.1, Rgb([1.0, 1.0, 1.0]));
    let mut cover = GrayImage::new(size.0, size.1);
    let mut owner = vec![u16::MAX; n];
    for p in 0..n {
        let (mut acc, mut wsum, mut best) = ([0f32; 3], 0f32, (0f32, u16::MAX));
        for (i, (wp, e)) in warped.iter().zip(&effective).enumerate() {
            let e = e[p];
            if wp.valid[p] && e > 0.0 {
                for k in 0..3 {
                    acc[k] += e * wp.rgb[p][k];
                }
                wsum += e;
                if e > best.0 {
                    best = (e, i as u16);
                }
            }
        }
        if wsum > 0.0 {
            let (x, y) = ((p as u32) % size.0, (p as u32) / size.0);
            image.put_pixel(x, y, Rgb(acc.map(|a| a / (wsum + opts.delta))));
            cover.put_pixel(x, y, Luma([coverage::COVERED]));
            owner[p] = best.1;
        }
    }
    let mut out = CompositeImage { image, coverage: cover, owner, offset, span };
    if opts.crop_to_reference_height {
        let top = offset[1].round() as u32;
        out = out.crop(0, top, size.0, reference.1.min(size.1.saturating_sub(top)))?;
    }
    out = out.trim(opts.trim_coverage)?;
    inpaint_voids(&mut out.image, &mut out.coverage, opts.inpaint_radius);
    Some(out)
}

impl CompositeImage {
    /// Canvas size `(width, height)`.
    pub fn size(&self) -> (u32, u32) {
        self.image.dimensions()
    }

    /// The sub-rectangle at (x, y) of size (w, h); `None` when empty.
    pub fn crop(&self, x: u32, y: u32, w: u32, h: u32) -> Option<CompositeImage> {
        if w == 0 || h == 0 {
            return None;
        }
        let (cw, _) = self.size();
        let image = image::imageops::crop_imm(&self.image, x, y, w, h).to_image();
        let coverage = image::imageops::crop_imm(&self.coverage, x, y, w, h).to_image();
        let owner =
            (y..y + h).flat_map(|r| (x..x + w).map(move |c| (r * cw + c) as usize)).map(|i| self.owner[i]).collect();
        let offset = [self.offset[0] - x as f64, self.offset[1] - y as f64];
        Some(CompositeImage { image, coverage, owner, offset, span: self.span })
    }

    /// Drops the margins (left, right, top, bottom) covered less than `min_fraction`.
    pub fn trim(&self, min_fraction: f32) -> Option<CompositeImage> {
        let (w, h) = self.size();
        let covered = |x: u32, y: u32| self.coverage.get_pixel(x, y)[0] == coverage::COVERED;
        let col = |c: usize| (0..h).filter(|&y| covered(c as u32, y)).count() as f32 / h as f32;
        let (c0, c1) = trimmed_range(w as usize, col, min_fraction);
        let row = |r: usize| {
            (c0 as u32..c1 as u32).filter(|&x| covered(x, r as u32)).count() as f32 / (c1 - c0).max(1) as f32
        };
        let (r0, r1) = trimmed_range(h as usize, row, min_fraction);
        self.crop(c0 as u32, r0 as u32, (c1 - c0) as u32, (r1 - r0) as u32)
    }

    /// The image with seams (where the owning frame changes) drawn in red and voids in magenta.
    pub fn seam_overlay(&self) -> Rgb32FImage {
        self.seam_overlay_thick(1)
    }

    /// `seam_overlay` with seams `thickness` pixels wide (so they survive a downscaled preview).
    pub fn seam_overlay_thick(&self, thickness: u32) -> Rgb32FImage {
        let (w, h) = self.size();
        let r = thickness.saturating_sub(1) as i64 / 2;
        let owner = |x: i64, y: i64| self.owner[(y as u32 * w + x as u32) as usize];
        let mut seam = vec![false; (w * h) as usize];
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let o = owner(x, y);
                let right = x + 1 < w as i64 && owner(x + 1, y) != o;
                let down = y + 1 < h as i64 && owner(x, y + 1) != o;
                if (right || down) && o != u16::MAX {
                    for yy in (y - r).max(0)..=(y + r + (thickness as i64 + 1) % 2).min(h as i64 - 1) {
                        for xx in (x - r).max(0)..=(x + r + (thickness as i64 + 1) % 2).min(w as i64 - 1) {
                            seam[(yy as u32 * w + xx as u32) as usize] = true;
                        }
                    }
                }
            }
        }
        let mut out = self.image.clone();
        for y in 0..h {
            for x in 0..w {
                if self.coverage.get_pixel(x, y)[0] == coverage::VOID {
                    out.put_pixel(x, y, Rgb([1.0, 0.0, 1.0]));
                } else if seam[(y * w + x) as usize] {
                    out.put_pixel(x, y, Rgb([1.0, 0.0, 0.0]));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests;
