//! `ttt-studio composite` run as a user would: a slow pan folder becomes a few
//! composites with their cameras and a report; bad options fail cleanly.

use std::path::Path;

use image::{Rgb, RgbImage};

#[path = "cli_support.rs"]
mod cli_support;
use cli_support::{assert_clean_failure, scratch, stderr, studio};

/// A blurred field of random rectangles: texture for the features (a tiny LCG, fixed seed).
fn texture(w: u32, h: u32) -> RgbImage {
    let mut state = 12345u64;
    let mut next = move |n: u32| {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 33) % n as u64) as u32
    };
    let mut img = RgbImage::from_pixel(w, h, Rgb([120, 130, 140]));
    for _ in 0..(w * h / 120) {
        let (x0, y0, rw, rh) = (next(w), next(h), 4 + next(24), 4 + next(24));
        let c = Rgb([next(256) as u8, next(256) as u8, next(256) as u8]);
        for y in y0..(y0 + rh).min(h) {
            for x in x0..(x0 + rw).min(w) {
                img.put_pixel(x, y, c);
            }
        }
    }
    image::imageops::blur(&img, 1.2)
}

/// 30 frames of 160x120, 5 px apart (a slow pan to the right), with cameras that share one
/// pose and move the principal point with the crop.
fn write_pan(dir: &Path) {
    let base = texture(160 + 5 * 30, 120);
    let mut frames = Vec::new();
    for i in 0..30 {
        let name = format!("frame_{i:04}.png");
        image::imageops::crop_imm(&base, 5 * i, 0, 160, 120).to_image().save(dir.join(&name)).unwrap();
        frames.push(format!(
            r#"{{"file_path":"{name}","w":160,"h":120,"fx":150,"fy":150,"cx":{},"cy":60,
            "w2c":[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}"#,
            80.0 - 5.0 * i as f32
        ));
    }
    std::fs::write(dir.join("opencv_cameras.json"), format!(r#"{{"frames":[{}]}}"#, frames.join(","))).unwrap();
}

#[test]
fn a_slow_pan_becomes_three_composites_with_a_report_and_cameras() {
    let dir = scratch("composite-pan");
    let (input, out) = (dir.join("frames"), dir.join("out"));
    std::fs::create_dir_all(&input).unwrap();
    write_pan(&input);
    let o = studio(&["composite", "--input", input.to_str().unwrap(), "--out", out.to_str().unwrap(), "--seams"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("composite.json")).unwrap()).unwrap();
    assert_eq!(report["frames_in"], 30);
    assert_eq!(report["composites_out"], 3);
    let (tin, tout) = (report["tokens_in"].as_u64().unwrap(), report["tokens_out"].as_u64().unwrap());
    assert_eq!(tin, 30 * 12 * 9);
    assert!(tin as f64 / tout as f64 >= 3.0, "{tin} -> {tout}");
    let pairs = report["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 29);
    assert_eq!(pairs[0]["from"], "frame_0001.png");
    assert_eq!(pairs[0]["to"], "frame_0000.png");
    for p in pairs {
        // Frame i's pixel x is frame i-1's x + 5: H = [[1, 0, 5], [0, 1, 0], [0, 0, 1]].
        let h: Vec<Vec<f64>> = serde_json::from_value(p["H"].clone()).unwrap();
        let want = [[1.0, 0.0, 5.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        for r in 0..3 {
            for c in 0..3 {
                let tol = if c == 2 && r < 2 { 0.3 } else { 2e-3 };
                assert!((h[r][c] - want[r][c]).abs() < tol, "{}: H = {h:?}", p["from"]);
            }
        }
        assert!(p["inliers"].as_u64().unwrap() >= 25);
    }
    let composites = report["composites"].as_array().unwrap();
    assert_eq!(composites[0]["frames"].as_array().unwrap().len(), 10);
    let first = image::open(out.join("composite_0000.png")).unwrap();
    assert!((200..=210).contains(&first.width()) && first.height() == 120, "{}x{}", first.width(), first.height());
    assert!(out.join("seams/composite_0002.png").is_file());
    // The cameras: the reference's, principal point moved by the canvas offset (0 for a pan to the right).
    let cams: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("opencv_cameras.json")).unwrap()).unwrap();
    let frames = cams["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    assert_eq!(frames[1]["file_path"], "composite_0001.png");
    assert_eq!(frames[1]["w"].as_u64().unwrap(), composites[1]["width"].as_u64().unwrap());
    let offset = composites[1]["offset"][0].as_f64().unwrap();
    assert!((frames[1]["cx"].as_f64().unwrap() - (80.0 - 50.0 + offset)).abs() < 1e-3);
}

#[test]
fn composite_refuses_bad_options_and_folders() {
    let dir = scratch("composite-bad");
    let out = dir.join("out");
    let o = studio(&["composite", "--input", dir.join("missing").to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_clean_failure(&o, &["missing"]);
    let o = studio(&["composite", "--input", dir.to_str().unwrap(), "--out", out.to_str().unwrap(), "--lambda", "0.5"]);
    assert_clean_failure(&o, &["--lambda"]);
    let o = studio(&["composite", "--input", dir.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_clean_failure(&o, &["no .png or .jpg images"]);
    assert!(!out.join("composite.json").exists());
}

/// StreamVGGT streams the composites instead of the frames: one camera per composite.
#[test]
fn geometry_streams_composites_of_a_pan() {
    let dir = scratch("composite-geometry");
    let (input, out) = (dir.join("frames"), dir.join("out"));
    std::fs::create_dir_all(&input).unwrap();
    write_pan(&input);
    std::fs::remove_file(input.join("opencv_cameras.json")).unwrap();
    let f = cli_support::fixture("streamvggt-parity");
    let (weights, config) = (f.join("weights.safetensors"), f.join("config.json"));
    let base = ["geometry", "--checkpoint", weights.to_str().unwrap(), "--config", config.to_str().unwrap()];
    let io = ["--input", input.to_str().unwrap(), "--out", out.to_str().unwrap(), "--composite"];
    let o = studio(&[&base[..], &io[..]].concat());
    assert_clean_failure(&o, &["--streaming"]);
    let o = studio(&[&base[..], &io[..], &["--streaming", "--memory", "topk", "--k", "2"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("composites/composite.json")).unwrap()).unwrap();
    assert_eq!(report["composites_out"], 3);
    let cams: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("opencv_cameras.json")).unwrap()).unwrap();
    let frames = cams["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    assert_eq!(frames[0]["file_path"], "composites/composite_0000.png");
    assert_eq!(frames[0]["w"].as_u64().unwrap(), report["composites"][0]["width"].as_u64().unwrap());
    assert!(out.join("depth/composite_0002.npy").is_file());
}
