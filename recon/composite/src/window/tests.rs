use glam::{Mat4, Vec3};

use super::*;
use crate::synthetic::{crop, textured};

#[test]
fn bisection_shares_the_middle_frame() {
    assert_eq!(bisect(10), Some((0..=5, 5..=9)));
    assert_eq!(bisect(5), Some((0..=2, 2..=4)));
    assert_eq!(bisect(3), Some((0..=1, 1..=2)));
    assert_eq!(bisect(2), Some((0..=0, 1..=1)));
    assert_eq!(bisect(1), None);
}

#[test]
fn tokens_count_partial_patches() {
    assert_eq!(tokens((518, 378), 14), 37 * 27);
    assert_eq!(tokens((15, 14), 14), 2);
}

/// A slow pan: crops of one textured strip, `step` pixels apart.
fn pan(frames: u32, step: u32) -> Vec<Rgb32FImage> {
    let base = textured(160 + step * frames, 120, 4);
    (0..frames).map(|i| crop(&base, step * i, 0, 160, 120)).collect()
}

#[test]
fn a_slow_pan_becomes_one_composite_per_window_with_the_true_warps() {
    let mut c = Compositor::new(CompositeOptions { window: 5, ..Default::default() });
    let mut out = Vec::new();
    for f in pan(10, 12) {
        out.extend(c.push(f));
    }
    out.extend(c.finish());
    assert_eq!(out.len(), 2);
    assert_eq!(out[0].frames, vec![0, 1, 2, 3, 4]);
    assert_eq!(out[1].frames, vec![5, 6, 7, 8, 9]);
    assert_eq!(c.pairs().len(), 9);
    for p in c.pairs() {
        let fit = p.result.as_ref().unwrap();
        // H_{i->i-1}: frame i's pixel x is frame i-1's x + 12.
        let q = fit.h.apply([80.0, 60.0]).unwrap();
        assert!((q[0] - 92.0).abs() < 0.3 && (q[1] - 60.0).abs() < 0.3, "pair {} -> {}: {q:?}", p.from, p.to);
        assert!(fit.inliers >= 25);
    }
    let (w, h) = out[0].image.size();
    assert!((206..=210).contains(&w) && h == 120, "{w}x{h}");
    let raw = 10 * tokens((160, 120), 14);
    let fused: usize = out.iter().map(|o| tokens(o.image.size(), 14)).sum();
    assert!(raw as f64 / fused as f64 > 3.0, "{raw} -> {fused}");
    assert_eq!(c.windows()[0].end, WindowEnd::Full);
}

#[test]
fn a_window_too_wide_for_the_gate_is_bisected_with_a_shared_frame() {
    // 5 frames, 40 px apart on 160-px frames: span 2.0 over the window, 1.5 over each half.
    let opts = CompositeOptions { window: 5, lambda: 1.6, ..Default::default() };
    let mut c = Compositor::new(opts);
    let mut out = Vec::new();
    for f in pan(5, 40) {
        out.extend(c.push(f));
    }
    assert_eq!(out.len(), 2);
    assert_eq!(out[0].frames, vec![0, 1, 2]);
    assert_eq!(out[1].frames, vec![2, 3, 4]);
    let span = c.windows()[0].span.unwrap();
    assert!((span - 2.0).abs() < 0.02, "{span}");
    assert!(out.iter().all(|o| (o.image.span - 1.5).abs() < 0.02));
}

#[test]
fn an_unregistrable_frame_starts_a_new_window() {
    let mut frames = pan(4, 10);
    // An unrelated frame in the middle of the pan.
    frames.insert(2, textured(160, 120, 99));
    let mut c = Compositor::new(CompositeOptions::default());
    let mut out = Vec::new();
    for f in frames {
        out.extend(c.push(f));
    }
    out.extend(c.finish());
    assert!(c.pairs()[1].result.is_err(), "{:?}", c.pairs()[1].result);
    assert_eq!(c.windows()[0].end, WindowEnd::RegistrationFailed);
    assert_eq!(out[0].frames, vec![0, 1]);
    // The stray frame cannot be joined to the pan either: it stands alone.
    assert_eq!(out[1].frames, vec![2]);
    assert_eq!(out[2].frames, vec![3, 4]);
}

#[test]
fn the_canvas_offset_moves_the_principal_point() {
    let base = textured(260, 120, 6);
    // Reference at x = 60; a frame 40 px to its left widens the canvas on that side.
    let frames = [crop(&base, 60, 0, 160, 120), crop(&base, 20, 0, 160, 120)];
    let mut c = Compositor::new(CompositeOptions::default());
    let mut out = Vec::new();
    for f in frames {
        out.extend(c.push(f));
    }
    out.extend(c.finish());
    let comp = &out[0];
    let offset = comp.image.offset;
    assert!((offset[0] - 40.0).abs() < 1.0 && offset[1] == 0.0, "{offset:?}");
    let reference = Camera::new(160, 120, Intrinsics { fx: 150.0, fy: 150.0, cx: 80.0, cy: 60.0 }, Mat4::IDENTITY);
    let cam = comp.camera(&reference);
    assert_eq!((cam.width, cam.height), comp.image.size());
    // A point the reference sees at pixel (u, v) lies at (u, v) + offset on the canvas.
    let p = Vec3::new(0.3, -0.1, 2.0);
    let k = reference.intrinsics;
    let (u, v) = (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
    let kc = cam.intrinsics;
    let (uc, vc) = (kc.fx * p.x / p.z + kc.cx, kc.fy * p.y / p.z + kc.cy);
    assert!((uc - u - offset[0] as f32).abs() < 1e-4 && (vc - v - offset[1] as f32).abs() < 1e-4);
}
