//! Local features for registration: FAST-9 corners spread over the frame, each
//! described by a 256-bit BRIEF descriptor (imageproc's detector and descriptor).
//!
//! The descriptors are not steered by the corner's orientation (ORB's rBRIEF):
//! adjacent video frames differ by small rotations, where plain BRIEF matches
//! as well and costs less.

use std::sync::OnceLock;

use image::{GrayImage, Luma, Rgb32FImage};
use imageproc::binary_descriptors::brief::{brief, TestPair};
use imageproc::corners::corners_fast9;
use imageproc::point::Point;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// BRIEF's 31x31 patch needs this margin from every edge.
const EDGE: u32 = 17;
/// Bits per descriptor.
const BITS: usize = 256;

/// How corners are found and kept.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureOptions {
    /// At most this many features per frame.
    pub max_features: usize,
    /// FAST intensity threshold; lowered (down to 5) when a frame yields too few corners.
    pub fast_threshold: u8,
    /// Side of the cells that spread the kept corners over the frame, in pixels.
    pub cell: u32,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        Self { max_features: 1000, fast_threshold: 20, cell: 32 }
    }
}

/// A frame's features: positions (pixel centres, see `homography`) and descriptors.
#[derive(Clone, Debug, Default)]
pub struct Features {
    pub points: Vec<[f64; 2]>,
    pub descriptors: Vec<[u128; 2]>,
}

impl Features {
    /// Number of features.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Luma of an RGB image in [0, 1], as 8 bits (Rec. 601 weights).
pub fn to_gray(img: &Rgb32FImage) -> GrayImage {
    let (w, h) = img.dimensions();
    let mut g = GrayImage::new(w, h);
    for (p, q) in img.pixels().zip(g.pixels_mut()) {
        let y = 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
        *q = Luma([(y.clamp(0.0, 1.0) * 255.0).round() as u8]);
    }
    g
}

/// One fixed set of test pairs (isotropic Gaussian, sigma 6.6 about the patch centre, as
/// Calonder et al. draw them), so that descriptors of every frame compare.
fn test_pairs() -> &'static Vec<TestPair> {
    static PAIRS: OnceLock<Vec<TestPair>> = OnceLock::new();
    PAIRS.get_or_init(|| {
        let mut rng = StdRng::seed_from_u64(0xb41ef);
        let mut gauss = move || {
            // Box-Muller.
            let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
            16.0 + 6.6 * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let mut pairs = Vec::with_capacity(BITS);
        while pairs.len() < BITS {
            let c = [gauss(), gauss(), gauss(), gauss()];
            if c.iter().all(|v| (0.0..31.0).contains(v)) {
                let c = c.map(|v| v as u32);
                pairs.push(TestPair { p0: Point::new(c[0], c[1]), p1: Point::new(c[2], c[3]) });
            }
        }
        pairs
    })
}

/// Corners at `threshold` after 3x3 non-maximum suppression, strongest first.
fn corners(gray: &GrayImage, threshold: u8) -> Vec<(u32, u32, f32)> {
    let (w, h) = gray.dimensions();
    let found = corners_fast9(gray, threshold);
    let mut score = vec![0f32; (w * h) as usize];
    for c in &found {
        score[(c.y * w + c.x) as usize] = c.score + 1.0;
    }
    let mut kept: Vec<(u32, u32, f32)> = found
        .iter()
        .filter(|c| c.x >= EDGE && c.y >= EDGE && c.x + EDGE < w && c.y + EDGE < h)
        .filter(|c| {
            let s = score[(c.y * w + c.x) as usize];
            // Strict on earlier neighbours, so that of two equal neighbours exactly one survives.
            (-1i32..=1).all(|dy| {
                (-1i32..=1).all(|dx| {
                    let i = ((c.y as i32 + dy) as u32 * w + (c.x as i32 + dx) as u32) as usize;
                    let n = score[i];
                    let earlier = dy < 0 || dy == 0 && dx < 0;
                    (dx == 0 && dy == 0) || if earlier { n < s } else { n <= s }
                })
            })
        })
        .map(|c| (c.x, c.y, c.score))
        .collect();
    kept.sort_by(|a, b| b.2.total_cmp(&a.2).then(a.1.cmp(&b.1)).then(a.0.cmp(&b.0)));
    kept
}

/// Detects and describes a frame's features, spread over cells of `opts.cell` pixels.
pub fn detect(gray: &GrayImage, opts: &FeatureOptions) -> Features {
    let (w, h) = gray.dimensions();
    if w <= 2 * EDGE || h <= 2 * EDGE || opts.max_features == 0 {
        return Features::default();
    }
    let mut threshold = opts.fast_threshold.max(1);
    let mut found = corners(gray, threshold);
    while found.len() < opts.max_features / 4 && threshold > 5 {
        threshold = (threshold / 2).max(5);
        found = corners(gray, threshold);
    }
    // Strongest first, at most a fair share per cell (twice the even split), so that the
    // homography is pinned by the whole frame, not by one textured corner of it.
    let cell = opts.cell.max(8);
    let (cw, ch) = (w.div_ceil(cell), h.div_ceil(cell));
    let cap = (2 * opts.max_features).div_ceil((cw * ch) as usize).max(1);
    let mut per_cell = vec![0usize; (cw * ch) as usize];
    let mut keypoints = Vec::new();
    for (x, y, _) in found {
        let c = ((y / cell) * cw + x / cell) as usize;
        if per_cell[c] < cap {
            per_cell[c] += 1;
            keypoints.push(Point::new(x, y));
            if keypoints.len() == opts.max_features {
                break;
            }
        }
    }
    let Ok((descs, _)) = brief(gray, &keypoints, BITS, Some(test_pairs())) else {
        // Unreachable: every keypoint keeps BRIEF's margin and BITS is a multiple of 128.
        return Features::default();
    };
    Features {
        points: keypoints.iter().map(|p| [p.x as f64 + 0.5, p.y as f64 + 0.5]).collect(),
        descriptors: descs.iter().map(|d| [d.bits[0], d.bits[1]]).collect(),
    }
}
