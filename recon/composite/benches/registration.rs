//! Tokens against frames for raw frames and for composites, and the speed of
//! registration (features, matching, RANSAC) per frame, as IncVGGT's Fig. 3.
//!
//!     cargo bench -p ttt-composite --bench registration -- [--frames 120] [--size 640x480]
//!         [--dir FOLDER]... [--out FILE]
//!
//! Synthetic streams at the given size: a slow pan (4 px a frame), a faster pan
//! (16 px) and a camera turning in place (0.3 degrees a frame, focal 600 px),
//! each over a textured plane; every `--dir` adds a real folder (its images in
//! name order). Tokens count 14-px patches at the frames' own size. Reports the
//! median registration time per frame and the token curve at every window.

use std::path::PathBuf;
use std::time::Instant;

use image::Rgb32FImage;
use ttt_composite::synthetic::{crop, rotation_homography, textured, warped};
use ttt_composite::{tokens, CompositeOptions, Compositor};

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn all_args(name: &str) -> Vec<String> {
    let args: Vec<String> = std::env::args().collect();
    args.windows(2).filter(|w| w[0] == name).map(|w| w[1].clone()).collect()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One stream through the compositor: the record for the report.
fn run(name: &str, frames: &[Rgb32FImage]) -> serde_json::Value {
    let opts = CompositeOptions::default();
    let mut c = Compositor::new(opts);
    let (mut raw, mut fused) = (0usize, 0usize);
    let mut per_frame_ms = Vec::new();
    let mut curve = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        raw += tokens(f.dimensions(), 14);
        let compose_before = c.compose_seconds();
        let t = Instant::now();
        let out = c.push(f.clone());
        let ms = t.elapsed().as_secs_f64() * 1e3 - (c.compose_seconds() - compose_before) * 1e3;
        per_frame_ms.push(ms);
        fused += out.iter().map(|o| tokens(o.image.size(), 14)).sum::<usize>();
        if (i + 1) % opts.window == 0 {
            curve.push(serde_json::json!({ "frames": i + 1, "raw_tokens": raw, "composite_tokens": fused }));
        }
    }
    fused += c.finish().iter().map(|o| tokens(o.image.size(), 14)).sum::<usize>();
    let failed = c.pairs().iter().filter(|p| p.result.is_err()).count();
    let ms = median(&mut per_frame_ms[1..].to_vec());
    let (w, h) = frames[0].dimensions();
    println!(
        "{name:>12}: {} frames {w}x{h}: tokens {raw} -> {fused} ({:.2}x fewer), {} composites, {failed} of {} pairs unregistered; registration median {ms:.1} ms/frame ({:.1} frames/s)",
        frames.len(),
        raw as f64 / fused.max(1) as f64,
        c.windows().iter().map(|w| w.composites).sum::<usize>(),
        c.pairs().len(),
        1e3 / ms
    );
    serde_json::json!({
        "name": name, "frames": frames.len(), "width": w, "height": h,
        "raw_tokens": raw, "composite_tokens": fused, "ratio": raw as f64 / fused.max(1) as f64,
        "unregistered_pairs": failed, "registration_median_ms": ms, "registration_fps": 1e3 / ms,
        "curve": curve,
    })
}

fn main() {
    let n: u32 = arg("--frames").and_then(|v| v.parse().ok()).unwrap_or(120);
    let (w, h) = arg("--size")
        .and_then(|s| s.split_once('x').and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?))))
        .unwrap_or((640u32, 480u32));
    let mut records = Vec::new();
    for (name, step) in [("slow pan", 4u32), ("pan", 16)] {
        let base = textured(w + step * n, h, 1);
        let frames: Vec<Rgb32FImage> = (0..n).map(|i| crop(&base, step * i, 0, w, h)).collect();
        records.push(run(name, &frames));
    }
    // A camera turning in place over a plane seen head-on, 2.5 frame-widths wide.
    let base = textured(w * 5 / 2 + 2 * w, h * 3 / 2, 2);
    let to_base = |yaw: f64| {
        let origin = ttt_composite::Homography::translation(w as f64 / 4.0, h as f64 / 4.0);
        origin.compose(&rotation_homography(600.0, w, h, yaw))
    };
    let frames: Vec<Rgb32FImage> =
        (0..n).map(|i| warped(&base, &to_base((i as f64 * 0.3).to_radians()), w, h)).collect();
    records.push(run("rotation", &frames));
    for dir in all_args("--dir").iter().map(PathBuf::from) {
        let mut paths: Vec<PathBuf> =
            std::fs::read_dir(&dir).map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect()).unwrap_or_default();
        paths.retain(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| ["png", "jpg", "jpeg"].contains(&e.to_ascii_lowercase().as_str()))
        });
        paths.sort();
        let frames: Vec<Rgb32FImage> =
            paths.iter().filter_map(|p| image::open(p).ok().map(|i| i.to_rgb32f())).collect();
        if frames.is_empty() {
            eprintln!("{}: no images, skipped", dir.display());
            continue;
        }
        records.push(run(&dir.display().to_string(), &frames));
    }
    if let Some(out) = arg("--out") {
        let text = serde_json::to_string_pretty(&serde_json::json!({ "streams": records })).unwrap_or_default();
        if let Err(e) = std::fs::write(&out, text) {
            eprintln!("writing {out}: {e}");
        }
    }
}
