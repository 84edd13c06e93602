//! Times the CPU reference rasterizer and the wgpu renderer at 1280x720 for
//! 10k, 100k and 1M Gaussians; prints and writes the medians as JSON.
//!
//!     cargo bench -p ttt-render --bench rasterizers -- [--out FILE] [--runs N] [--sizes 10000,100000]
//!
//! The GPU time is one full frame as the viewer draws it after a camera move:
//! depth sort on the CPU, projection compute pass, splat pass, and waiting for
//! the device (no readback). On a machine without a GPU that device is lavapipe.

use std::time::Instant;

use glam::Vec3;
use ttt_raster::{cpu, RenderSettings};
use ttt_render::{GpuContext, SplatRenderer};
use ttt_scene::demo::demo_scene;
use ttt_scene::Camera;

mod support;
use support::{arg, median};

fn camera(frame: usize) -> Camera {
    // Orbit a little each frame so every GPU frame re-sorts, as when the user drags.
    let a = 0.6 + 0.01 * frame as f32;
    Camera::look_at(
        1280,
        720,
        50f32.to_radians(),
        Vec3::new(6.5 * a.cos(), -3.0, 6.5 * a.sin()),
        Vec3::new(0.0, 0.3, 0.0),
        Vec3::NEG_Y,
    )
}

fn main() {
    // Cargo runs benches in the package folder; paths are taken from the workspace root.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = root.join(arg("--out").unwrap_or_else(|| "target/bench-rasterizers.json".into()));
    let runs: usize = arg("--runs").and_then(|s| s.parse().ok()).unwrap_or(7);
    let sizes: Vec<usize> = arg("--sizes")
        .map(|s| s.split(',').filter_map(|v| v.parse().ok()).collect())
        .unwrap_or_else(|| vec![10_000, 100_000, 1_000_000]);
    let settings = RenderSettings::WHITE;
    let gpu = GpuContext::headless().ok();
    let adapter = gpu.as_ref().map(|g| g.adapter_info.name.clone()).unwrap_or_else(|| "none".into());
    println!("adapter: {adapter}; {} CPU threads; {runs} runs each, medians", rayon::current_num_threads());
    let mut rows = Vec::new();
    for &n in &sizes {
        let mut scene = demo_scene(n);
        // Keep coverage comparable across sizes: smaller splats when there are more.
        let shrink = 0.5 * (n as f32 / 30_000.0).ln();
        for s in &mut scene.log_scales {
            for v in s.iter_mut() {
                *v -= shrink;
            }
        }
        let cpu_ms: Vec<f64> = (0..runs)
            .map(|r| {
                let t = Instant::now();
                std::hint::black_box(cpu::render(&scene, &camera(r), &settings));
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        let gpu_ms = gpu.as_ref().map(|ctx| {
            let mut renderer = SplatRenderer::new(&ctx.device, None);
            renderer.set_scene(&ctx.device, &scene).expect("scene fits the device");
            (0..runs + 1)
                .map(|r| {
                    let t = Instant::now();
                    let mut enc = ctx.device.create_command_encoder(&Default::default());
                    renderer.prepare(&ctx.device, &ctx.queue, &mut enc, &camera(r), &settings);
                    ctx.queue.submit([enc.finish()]);
                    ctx.device.poll(wgpu::PollType::wait_indefinitely()).expect("device poll");
                    t.elapsed().as_secs_f64() * 1e3
                })
                .skip(1) // the first frame includes pipeline warm-up
                .collect::<Vec<_>>()
        });
        let cpu_med = median(cpu_ms);
        let gpu_med = gpu_ms.map(median);
        println!(
            "{n:>9} Gaussians @1280x720: cpu {cpu_med:9.1} ms   gpu {}",
            gpu_med.map(|g| format!("{g:9.1} ms")).unwrap_or_else(|| "n/a".into())
        );
        rows.push(serde_json::json!({ "gaussians": n, "width": 1280, "height": 720, "cpu_ms_median": cpu_med, "gpu_ms_median": gpu_med }));
    }
    let doc = serde_json::json!({ "adapter": adapter, "cpu_threads": rayon::current_num_threads(), "runs": runs, "results": rows });
    std::fs::write(&out, serde_json::to_string_pretty(&doc).expect("json")).expect("writing the results");
    println!("wrote {}", out.display());
}
