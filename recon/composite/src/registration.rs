//! Registration of adjacent frames: features, matches and a robust homography
//! `H_{i->i-1}` mapping frame i's pixels to frame i-1's, with the checks that
//! tell a fit worth warping by from one that is not.

use image::GrayImage;

use crate::features::{detect, FeatureOptions, Features};
use crate::homography::{ransac, Homography, RansacOptions};
use crate::matching::{match_features, MatchOptions};

/// Everything registration can be tuned by.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RegistrationOptions {
    pub features: FeatureOptions,
    pub matching: MatchOptions,
    pub ransac: RansacOptions,
    /// A fit needs at least this many inliers...
    pub min_inliers: usize,
    /// ...and at least this fraction of the matches.
    pub min_inlier_ratio: f64,
    /// The warped frame's area may differ from its own by at most this factor (either way).
    pub max_area_change: f64,
}

impl Default for RegistrationOptions {
    fn default() -> Self {
        Self {
            features: FeatureOptions::default(),
            matching: MatchOptions::default(),
            ransac: RansacOptions::default(),
            min_inliers: 25,
            min_inlier_ratio: 0.2,
            max_area_change: 1.5,
        }
    }
}

/// A homography between adjacent frames with the evidence behind it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairFit {
    /// `H_{i->i-1}`: frame i's pixels to frame i-1's.
    pub h: Homography,
    pub inliers: usize,
    pub matches: usize,
    /// Reprojection error over the inliers, in pixels.
    pub rms: f64,
}

/// Why two frames could not be registered (the later one then starts a new window).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RegistrationError {
    #[error("{matches} feature matches, fewer than the {needed} a homography needs")]
    TooFewMatches { matches: usize, needed: usize },
    #[error("{inliers} of {matches} matches agree with the best homography, fewer than needed ({needed})")]
    TooFewInliers { inliers: usize, matches: usize, needed: usize },
    #[error("the homography folds or flips the frame, or changes its area {area_ratio:.2}x")]
    Degenerate { area_ratio: f64 },
}

/// The four corners of a `w x h` frame, clockwise on screen from the top-left.
pub fn frame_corners(size: (u32, u32)) -> [[f64; 2]; 4] {
    let (w, h) = (size.0 as f64, size.1 as f64);
    [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]
}

/// Signed area of a polygon (positive for clockwise on screen, y down).
pub fn polygon_area(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    (0..n).map(|i| p[i][0] * p[(i + 1) % n][1] - p[(i + 1) % n][0] * p[i][1]).sum::<f64>() / 2.0
}

/// Whether `h` maps the frame to a convex quad of the same orientation and of similar area.
pub fn check_warp(h: &Homography, size: (u32, u32), max_area_change: f64) -> Result<(), RegistrationError> {
    let own = polygon_area(&frame_corners(size));
    let warped: Option<Vec<[f64; 2]>> = frame_corners(size).iter().map(|&c| h.apply(c)).collect();
    let Some(q) = warped else { return Err(RegistrationError::Degenerate { area_ratio: f64::INFINITY }) };
    let area_ratio = polygon_area(&q) / own;
    let convex = (0..4).all(|i| {
        let (a, b, c) = (q[i], q[(i + 1) % 4], q[(i + 2) % 4]);
        (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]) > 0.0
    });
    if !convex || !area_ratio.is_finite() || area_ratio <= 0.0 {
        return Err(RegistrationError::Degenerate { area_ratio });
    }
    if area_ratio > max_area_change || area_ratio < 1.0 / max_area_change {
        return Err(RegistrationError::Degenerate { area_ratio });
    }
    Ok(())
}

/// Registers frame `cur` (of `size`) to the previous frame: `H_{cur->prev}`.
pub fn register_pair(
    prev: &Features,
    cur: &Features,
    size: (u32, u32),
    opts: &RegistrationOptions,
) -> Result<PairFit, RegistrationError> {
    let matches = match_features(cur, prev, &opts.matching);
    let needed = opts.min_inliers.max(4);
    if matches.len() < needed {
        return Err(RegistrationError::TooFewMatches { matches: matches.len(), needed });
    }
    let src: Vec<[f64; 2]> = matches.iter().map(|&(i, _)| cur.points[i]).collect();
    let dst: Vec<[f64; 2]> = matches.iter().map(|&(_, j)| prev.points[j]).collect();
    let need_inliers = needed.max((opts.min_inlier_ratio * matches.len() as f64).ceil() as usize);
    let Some(fit) = ransac(&src, &dst, &opts.ransac) else {
        return Err(RegistrationError::TooFewInliers { inliers: 0, matches: matches.len(), needed: need_inliers });
    };
    if fit.inliers.len() < need_inliers {
        return Err(RegistrationError::TooFewInliers {
            inliers: fit.inliers.len(),
            matches: matches.len(),
            needed: need_inliers,
        });
    }
    check_warp(&fit.h, size, opts.max_area_change)?;
    Ok(PairFit { h: fit.h, inliers: fit.inliers.len(), matches: matches.len(), rms: fit.rms })
}

/// Features of a frame with registration's settings.
pub fn frame_features(gray: &GrayImage, opts: &RegistrationOptions) -> Features {
    detect(gray, &opts.features)
}
