//! Times the two triplane field renderers at 1280x720: the CPU volume renderer
//! (ttt-volume, all cores) and the wgpu compute renderer (lavapipe where there
//! is no GPU), 64 fixed samples per ray in the box and half as many in the
//! shell, the shipped decoder's shape (96^2 cells with a shell of 0.5, 32
//! channels, 64 hidden units), a camera looking into the box;
//! prints and writes the medians as JSON. The cost does not depend on what the
//! field holds (no early ray termination), so the field is random.
//!
//!     cargo bench -p ttt-render --bench field -- [--out FILE] [--runs N] [--samples 64] [--cpu-only]
//!
//! The GPU time is one frame as the viewer would draw it: the compute passes
//! and the wait for the device, no readback.

use std::time::Instant;

use glam::Vec3;
use ttt_render::{FieldRenderer, GpuContext};
use ttt_scene::demo::SplitMix64;
use ttt_scene::triplane::TriplaneField;
use ttt_scene::Camera;

mod support;
use support::{arg, median};

fn main() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = root.join(arg("--out").unwrap_or_else(|| "target/bench-field.json".into()));
    let runs: usize = arg("--runs").and_then(|s| s.parse().ok()).unwrap_or(5);
    let samples: usize = arg("--samples").and_then(|s| s.parse().ok()).unwrap_or(64);
    let (r, c, h) = (96, 32, 64);
    let mut rng = SplitMix64::new(3);
    let packed: Vec<f32> = (0..TriplaneField::packed_len(r, c, h)).map(|_| rng.range(-0.5, 0.5)).collect();
    let field = TriplaneField::from_packed(&packed, r, c, h, 1.0).with_shell(0.5);
    let camera = Camera::look_at(1280, 720, 50f32.to_radians(), Vec3::new(0.4, -0.6, -2.8), Vec3::ZERO, Vec3::NEG_Y);
    let settings =
        ttt_volume::VolumeSettings { samples, shell_samples: samples / 2, ..ttt_volume::VolumeSettings::WHITE };
    let cpu: Vec<f64> = (0..runs.min(3))
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(ttt_volume::render(&field, &camera, &settings));
            t.elapsed().as_secs_f64()
        })
        .collect();
    let cpu_ms = median(cpu) * 1e3;
    println!("CPU volume renderer: {cpu_ms:.0} ms at 1280x720, {samples} + {} samples", samples / 2);
    // Radius 0.5 of the box (a third of the planes' half side, which the shell makes 1.5 box half-sides).
    let sphere = TriplaneField::sphere(r, c, h, 0.5 / 1.5, 5).with_shell(0.5);
    let occupancy_time = Instant::now();
    let occupancy = ttt_volume::Occupancy::of(&sphere, ttt_volume::Occupancy::VIEWPORT_SIGMA);
    let occupancy_ms = occupancy_time.elapsed().as_secs_f64() * 1e3;
    let time_cpu = |camera: &Camera, settings: &ttt_volume::VolumeSettings, skip: bool| {
        let times = (0..runs.min(3))
            .map(|_| {
                let t = Instant::now();
                let occupancy = skip.then_some(&occupancy);
                std::hint::black_box(ttt_volume::render_viewport(&sphere, camera, settings, occupancy));
                t.elapsed().as_secs_f64()
            })
            .collect();
        median(times) * 1e3
    };
    let viewport = ttt_volume::VolumeSettings { samples, ..ttt_volume::VolumeSettings::VIEWPORT };
    let sphere_exact_ms = time_cpu(&camera, &settings, false);
    let sphere_viewport_ms = time_cpu(&camera, &viewport, true);
    let preview = camera.resized(PREVIEW[0], PREVIEW[1]);
    let preview_ms = time_cpu(&preview, &ttt_volume::VolumeSettings { samples: samples / 2, ..viewport }, true);
    println!(
        "CPU, opaque sphere: exact {sphere_exact_ms:.0} ms; viewport (empty space skipped, {:.1} % of cells kept, built in {occupancy_ms:.0} ms; rays stopped below 1e-3) {sphere_viewport_ms:.0} ms at 1280x720; preview {}x{} at {} samples {preview_ms:.1} ms",
        occupancy.fraction() * 100.0,
        PREVIEW[0],
        PREVIEW[1],
        samples / 2
    );
    let cpu_only = std::env::args().any(|a| a == "--cpu-only");
    let gpu_ms = match GpuContext::headless() {
        Ok(_) if cpu_only => None,
        Ok(ctx) => {
            let mut renderer = FieldRenderer::new(&ctx.device);
            renderer.set_field(&ctx.device, &field).expect("field upload");
            let frame = |renderer: &mut FieldRenderer| {
                let t = Instant::now();
                let mut encoder = ctx.device.create_command_encoder(&Default::default());
                renderer.prepare(&ctx.device, &mut encoder, &camera, samples as u32, samples as u32 / 2, [1.0; 3]);
                ctx.queue.submit([encoder.finish()]);
                let _ = ctx.device.poll(wgpu::PollType::wait_indefinitely());
                t.elapsed().as_secs_f64()
            };
            frame(&mut renderer);
            let ms = median((0..runs).map(|_| frame(&mut renderer)).collect()) * 1e3;
            println!("GPU field renderer on {}: {ms:.0} ms", ctx.adapter_info.name);
            Some((ms, ctx.adapter_info.name.clone()))
        }
        Err(e) => {
            println!("no GPU adapter: {e}");
            None
        }
    };
    let doc = serde_json::json!({
        "size": [1280, 720], "samples": samples, "field": {"resolution": r, "channels": c, "hidden": h},
        "cpu_ms_median": cpu_ms, "cpu_sphere_exact_ms_median": sphere_exact_ms,
        "cpu_sphere_viewport_ms_median": sphere_viewport_ms, "occupancy_ms": occupancy_ms,
        "occupied_fraction": occupancy.fraction(), "cpu_sphere_preview_ms_median": preview_ms,
        "preview_size": PREVIEW, "gpu_ms_median": gpu_ms.as_ref().map(|g| g.0), "adapter": gpu_ms.map(|g| g.1),
        "threads": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
    });
    std::fs::write(&out, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    println!("wrote {}", out.display());
}

/// The preview size of a 1280x720 viewport (the workbench's moving-camera render: a quarter
/// of each side).
const PREVIEW: [u32; 2] = [320, 180];
