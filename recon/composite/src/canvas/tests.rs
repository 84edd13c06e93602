use super::*;
use crate::synthetic::{crop, textured};

#[test]
fn span_of_translated_frames_is_the_union_over_the_reference_width() {
    let size = (100, 80);
    let frames = [
        (Homography::IDENTITY, size),
        (Homography::translation(30.0, 0.0), size),
        (Homography::translation(55.0, 4.0), size),
    ];
    let s = normalized_span(&frames, size, 0.25).unwrap();
    assert!((s - 1.55).abs() < 1e-9, "{s}");
    // A frame that sits wholly outside the band is refused.
    let off = [(Homography::IDENTITY, size), (Homography::translation(0.0, 500.0), size)];
    assert!(normalized_span(&off, size, 0.25).is_none());
}

#[test]
fn the_band_clips_a_frame_that_drifts_vertically() {
    let e = clipped_extent(&Homography::translation(10.0, 70.0), (100, 80), band_rows(80, 0.25)).unwrap();
    assert_eq!(e, [10.0, 110.0, 70.0, 100.0]);
}

#[test]
fn feather_weights_grow_toward_the_interior_and_are_zero_outside() {
    let (w, h) = (40u32, 30u32);
    let valid: Vec<bool> = (0..w * h).map(|i| (i % w) >= 5 && (i % w) < 35 && (i / w) >= 3).collect();
    let wts = feather_weights(&valid, (w, h), 8.0);
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            if !valid[i] {
                assert_eq!(wts[i], 0.0);
            } else {
                assert!(wts[i] > 0.0 && wts[i] <= 1.0);
            }
        }
    }
    // Along a row from the left border inward: non-decreasing, reaching 1 past the radius.
    let row = 20;
    let line: Vec<f32> = (5..20).map(|x| wts[(row * w + x) as usize]).collect();
    assert!(line.windows(2).all(|p| p[1] >= p[0]), "{line:?}");
    assert_eq!(line[0], 1.0 / 8.0);
    assert_eq!(*line.last().unwrap(), 1.0);
}

#[test]
fn normalized_weights_sum_to_one_where_frames_overlap_and_later_frames_win_inside() {
    let (w, h) = (60u32, 20u32);
    let a: Vec<bool> = (0..w * h).map(|i| (i % w) < 40).collect();
    let b: Vec<bool> = (0..w * h).map(|i| (i % w) >= 20).collect();
    let wts = vec![feather_weights(&a, (w, h), 6.0), feather_weights(&b, (w, h), 6.0)];
    let e = overwrite_weights(&wts);
    for p in 0..(w * h) as usize {
        let sum = e[0][p] + e[1][p];
        let norm = sum / (sum + 1e-6);
        if a[p] || b[p] {
            assert!((norm - 1.0).abs() < 1e-4, "pixel {p}: {norm}");
        }
    }
    // Deep inside b (and inside a), b overwrites a.
    let p = (10 * w + 32) as usize;
    assert_eq!(e[1][p], 1.0);
    assert_eq!(e[0][p], 0.0);
    // At b's border a still contributes: a feathered seam, not a cut.
    let p = (10 * w + 21) as usize;
    assert!(e[0][p] > 0.5 && e[1][p] > 0.0);
}

#[test]
fn inpainting_touches_only_void_pixels() {
    let mut img = textured(30, 20, 5);
    let mut cov = GrayImage::from_pixel(30, 20, Luma([coverage::COVERED]));
    for (x, y) in [(10, 10), (11, 10), (20, 5)] {
        cov.put_pixel(x, y, Luma([coverage::VOID]));
        img.put_pixel(x, y, Rgb([0.0; 3]));
    }
    // A large void in a corner: only its rim within the radius is filled.
    for y in 0..8 {
        for x in 0..8 {
            cov.put_pixel(x, y, Luma([coverage::VOID]));
        }
    }
    let before = img.clone();
    inpaint_voids(&mut img, &mut cov, 2);
    for (x, y, p) in before.enumerate_pixels() {
        let was_void = (x, y) == (10, 10) || (x, y) == (11, 10) || (x, y) == (20, 5) || x < 8 && y < 8;
        if !was_void {
            assert_eq!(img.get_pixel(x, y), p, "covered pixel ({x}, {y}) changed");
        }
    }
    assert_eq!(cov.get_pixel(10, 10)[0], coverage::INPAINTED);
    assert_eq!(cov.get_pixel(20, 5)[0], coverage::INPAINTED);
    assert!(img.get_pixel(20, 5)[0] > 0.0);
    assert_eq!(cov.get_pixel(0, 0)[0], coverage::VOID);
    assert_eq!(cov.get_pixel(6, 7)[0], coverage::INPAINTED);
}

#[test]
fn a_translated_pan_composes_back_into_the_scene() {
    let base = textured(300, 80, 9);
    let frames: Vec<Rgb32FImage> = (0..5).map(|i| crop(&base, 20 * i, 0, 120, 80)).collect();
    let inputs: Vec<WarpInput> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| WarpInput { image: f, to_reference: Homography::translation(20.0 * i as f64, 0.0) })
        .collect();
    let c = compose(&inputs, &CanvasOptions::default()).unwrap();
    assert_eq!(c.size(), (200, 80));
    assert_eq!(c.offset, [0.0, 0.0]);
    assert!((c.span - 200.0 / 120.0).abs() < 1e-9);
    let mut worst = 0f32;
    for (x, y, p) in c.image.enumerate_pixels() {
        let q = base.get_pixel(x, y);
        worst = worst.max((0..3).map(|k| (p[k] - q[k]).abs()).fold(0.0, f32::max));
    }
    assert!(worst < 1e-3, "worst {worst}");
    // Seams: ownership changes as later frames take over.
    assert_eq!(c.owner[(40 * 200 + 5) as usize], 0);
    assert_eq!(c.owner[(40 * 200 + 195) as usize], 4);
}

#[test]
fn offsets_follow_the_translation_that_keeps_coordinates_non_negative() {
    let base = textured(200, 120, 2);
    let reference = crop(&base, 60, 20, 100, 80);
    let left = crop(&base, 30, 20, 100, 80);
    // left's pixel p is the reference's p - (30, 0): it extends the canvas 30 px to the left.
    let inputs = [
        WarpInput { image: &reference, to_reference: Homography::IDENTITY },
        WarpInput { image: &left, to_reference: Homography::translation(-30.0, 0.0) },
    ];
    let c = compose(&inputs, &CanvasOptions::default()).unwrap();
    assert_eq!(c.offset, [30.0, 0.0]);
    assert_eq!(c.size(), (130, 80));
    // Canvas pixel (x, y) is base pixel (x + 30, y + 20).
    let (p, q) = (c.image.get_pixel(5, 40), base.get_pixel(35, 60));
    assert!((0..3).all(|k| (p[k] - q[k]).abs() < 1e-3));
}
