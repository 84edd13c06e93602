use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::*;
use crate::features::{detect, to_gray, FeatureOptions};
use crate::matching::{match_features, MatchOptions};
use crate::synthetic::{corner_error, textured, warped};

/// A mild perspective map like the one between adjacent video frames.
fn truth() -> Homography {
    Homography([[1.02, 0.03, 6.5], [-0.02, 0.99, -3.25], [4e-5, -3e-5, 1.0]])
}

#[test]
fn four_points_are_fitted_exactly_and_collinear_ones_refused() {
    let h = truth();
    let src = [[10.0, 12.0], [300.0, 20.0], [280.0, 220.0], [15.0, 200.0]];
    let dst = src.map(|p| h.apply(p).unwrap());
    let fit = fit_four(&src, &dst).unwrap();
    assert!(corner_error(&fit, &h, (320, 240)) < 1e-6);
    let dlt = fit_dlt(&src, &dst).unwrap();
    assert!(corner_error(&dlt, &h, (320, 240)) < 1e-6);
    let line = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]];
    assert!(fit_dlt(&line, &line).is_none());
    assert!(has_collinear_triple(&[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [5.0, 9.0]], 1.0));
}

#[test]
fn compose_and_inverse_follow_the_matrix_algebra() {
    let (a, b) = (truth(), Homography::translation(5.0, -2.0));
    let p = [40.0, 70.0];
    let ab = a.compose(&b).apply(p).unwrap();
    let direct = a.apply(b.apply(p).unwrap()).unwrap();
    assert!((ab[0] - direct[0]).abs() < 1e-9 && (ab[1] - direct[1]).abs() < 1e-9);
    let back = a.inverse().unwrap().apply(a.apply(p).unwrap()).unwrap();
    assert!((back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9);
}

#[test]
fn ransac_recovers_the_map_within_half_a_pixel_at_twenty_percent_outliers() {
    let h = truth();
    let mut rng = StdRng::seed_from_u64(7);
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for i in 0..300 {
        let s = [rng.random_range(0.0..320.0), rng.random_range(0.0..240.0)];
        let d = if i % 5 == 0 {
            // 20% outliers anywhere in the frame.
            [rng.random_range(0.0..320.0), rng.random_range(0.0..240.0)]
        } else {
            let t = h.apply(s).unwrap();
            [t[0] + rng.random_range(-0.5..0.5), t[1] + rng.random_range(-0.5..0.5)]
        };
        src.push(s);
        dst.push(d);
    }
    let fit = ransac(&src, &dst, &RansacOptions::default()).unwrap();
    let err = corner_error(&fit.h, &h, (320, 240));
    assert!(err < 0.5, "corner error {err}");
    assert!(fit.inliers.len() >= 235 && fit.inliers.len() <= 245, "{} inliers", fit.inliers.len());
    assert!(fit
        .inliers
        .iter()
        .all(|i| i % 5 != 0 || h.apply(src[*i]).is_some_and(|t| (t[0] - dst[*i][0]).hypot(t[1] - dst[*i][1]) < 3.0)));
}

#[test]
fn a_warped_textured_image_is_registered_within_half_a_pixel() {
    let base = textured(400, 300, 3);
    let h = truth();
    // Frame b shows base through h: b's pixel p is base's h(p); so H_{b->base} = h.
    let b = warped(&base, &h, 400, 300);
    let opts = FeatureOptions::default();
    let (fa, fb) = (detect(&to_gray(&base), &opts), detect(&to_gray(&b), &opts));
    assert!(fa.len() > 300 && fb.len() > 300, "{} and {} features", fa.len(), fb.len());
    let m = match_features(&fb, &fa, &MatchOptions::default());
    let src: Vec<[f64; 2]> = m.iter().map(|&(i, _)| fb.points[i]).collect();
    let dst: Vec<[f64; 2]> = m.iter().map(|&(_, j)| fa.points[j]).collect();
    // Add 20% wrong matches on top of whatever the matcher let through.
    let mut rng = StdRng::seed_from_u64(11);
    let (mut src, mut dst) = (src, dst);
    for _ in 0..m.len() / 4 {
        src.push([rng.random_range(0.0..400.0), rng.random_range(0.0..300.0)]);
        dst.push([rng.random_range(0.0..400.0), rng.random_range(0.0..300.0)]);
    }
    let fit = ransac(&src, &dst, &RansacOptions::default()).unwrap();
    let err = corner_error(&fit.h, &h, (400, 300));
    assert!(err < 0.5, "corner error {err} px from {} matches, {} inliers", m.len(), fit.inliers.len());
}
