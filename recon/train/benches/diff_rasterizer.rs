//! Times the differentiable CPU rasterizer: forward and forward+backward per
//! view at 256x256 and 512x512 for 100k and 1M Gaussians, and refinement
//! steps per second (render + loss + backward + Adam); prints medians, writes JSON.
//!
//!     cargo bench -p ttt-train --bench diff_rasterizer -- [--out FILE] [--runs N] [--sizes 100000,1000000]
//!     cargo bench -p ttt-train --bench diff_rasterizer -- --scene gsplat   (the gsplat comparison scene)

use std::sync::atomic::AtomicBool;
use std::time::Instant;

use glam::Vec3;
use ttt_raster::diff::CpuDiffRenderer;
use ttt_raster::{cpu, RenderSettings};
use ttt_scene::demo::{demo_scene, SplitMix64};
use ttt_scene::{Camera, GaussianSet};
use ttt_train::{refine, RefineOptions, RefineView};

#[path = "../../../render/gpu/benches/support/mod.rs"]
mod support;
use support::{arg, median};

fn camera(res: u32, frame: usize) -> Camera {
    let a = 0.6 + 0.05 * frame as f32;
    Camera::look_at(
        res,
        res,
        50f32.to_radians(),
        Vec3::new(6.5 * a.cos(), -3.0, 6.5 * a.sin()),
        Vec3::new(0.0, 0.3, 0.0),
        Vec3::NEG_Y,
    )
}

/// The demo scene with splats scaled by sqrt(30k / n), as the rasterizer bench.
fn scene(n: usize) -> GaussianSet {
    let mut s = demo_scene(n);
    let shrink = 0.5 * (n as f32 / 30_000.0).ln();
    for l in &mut s.log_scales {
        for v in l.iter_mut() {
            *v -= shrink;
        }
    }
    s
}

/// The scene of the gsplat comparison (issue 13): means uniform in a cube of side 10,
/// per-axis log-scales log(0.1 (1e4/n)^(1/3)) + 0.5 N(0,1), opacity logits uniform in
/// [-2, 3], uniform random rotations, SH degree 3 with N(0, 0.3) coefficients.
fn gsplat_comparison_scene(n: usize, seed: u64) -> GaussianSet {
    let mut rng = SplitMix64::new(seed);
    let mut u = || (rng.next_u64() >> 11) as f32 / (1u64 << 53) as f32;
    let mut set = GaussianSet::empty(3);
    let base = (0.1 * (1e4 / n as f32).cbrt()).ln();
    for _ in 0..n {
        let mut normal = || {
            let (a, b) = (u().max(1e-7), u());
            (-2.0 * a.ln()).sqrt() * (std::f32::consts::TAU * b).cos()
        };
        let scale = [base + 0.5 * normal(), base + 0.5 * normal(), base + 0.5 * normal()];
        let q = [normal(), normal(), normal(), normal()];
        let sh: Vec<[f32; 3]> = (0..16).map(|_| [0.3 * normal(), 0.3 * normal(), 0.3 * normal()]).collect();
        let opacity = -2.0 + 5.0 * u();
        let p = [10.0 * u() - 5.0, 10.0 * u() - 5.0, 10.0 * u() - 5.0];
        set.push(p, scale, q, opacity, &sh);
    }
    set
}

/// A camera 8 units from the cube's centre, looking at it.
fn comparison_camera(res: u32, frame: usize) -> Camera {
    let a = 0.3 + 0.05 * frame as f32;
    Camera::look_at(
        res,
        res,
        60f32.to_radians(),
        Vec3::new(8.0 * a.sin(), -1.0, -8.0 * a.cos()),
        Vec3::ZERO,
        Vec3::NEG_Y,
    )
}

fn main() {
    ttt_kernels::malloc::retain_freed_memory();
    ttt_model::threads::fix_thread_counts();
    if arg("--scene").as_deref() == Some("gsplat") {
        return comparison();
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = root.join(arg("--out").unwrap_or_else(|| "target/bench-diff-rasterizer.json".into()));
    let runs: usize = arg("--runs").and_then(|s| s.parse().ok()).unwrap_or(5);
    let sizes: Vec<usize> = arg("--sizes")
        .map(|s| s.split(',').filter_map(|v| v.parse().ok()).collect())
        .unwrap_or_else(|| vec![100_000, 1_000_000]);
    let settings = RenderSettings::WHITE;
    println!("{} CPU threads; {runs} runs each, medians", rayon::current_num_threads());
    let mut rows = Vec::new();
    for &n in &sizes {
        let set = scene(n);
        for res in [256u32, 512] {
            let mut rng = SplitMix64::new(1);
            let d_rgb: Vec<[f32; 3]> =
                (0..res * res).map(|_| [0, 1, 2].map(|_| (rng.next_u64() % 1000) as f32 / 1000.0 - 0.5)).collect();
            let fwd: Vec<f64> = (0..runs)
                .map(|r| {
                    let t = Instant::now();
                    std::hint::black_box(cpu::render(&set, &camera(res, r), &settings));
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            let both: Vec<f64> = (0..runs)
                .map(|r| {
                    let t = Instant::now();
                    std::hint::black_box(cpu::render_backward(&set, &camera(res, r), &settings, &d_rgb));
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            let (f, b) = (median(fwd), median(both));
            println!("{n:>9} Gaussians @{res}x{res}: forward {f:8.1} ms   forward+backward {b:8.1} ms");
            rows.push(serde_json::json!({"gaussians": n, "resolution": res, "forward_ms_median": f, "forward_backward_ms_median": b}));
        }
    }
    // Refinement: 4 views of the 100k scene at 256x256, targets rendered from
    // the scene itself with colours shifted, 3 x `runs` steps.
    let n = sizes[0];
    let truth = scene(n);
    let mut start = truth.clone();
    for c in &mut start.sh {
        c[0] += 0.3;
    }
    let views: Vec<RefineView> = (0..4)
        .map(|i| {
            let cam = camera(256, 10 * i);
            let img = cpu::render(&truth, &cam, &settings);
            let data: Vec<f32> = img.rgb.into_iter().flatten().collect();
            RefineView {
                camera: cam,
                image: candle_core::Tensor::from_vec(data, (256, 256, 3), &candle_core::Device::Cpu).expect("tensor"),
            }
        })
        .collect();
    let renderer = CpuDiffRenderer { settings };
    let steps = 3 * runs;
    let opts = RefineOptions { prune_every: 0, ..RefineOptions::new(steps, 6.5) };
    let result = refine(&start, &views, &renderer, &opts, &mut |_| {}, &AtomicBool::new(false)).expect("refine");
    let steps_per_s = result.steps_done as f64 / result.seconds;
    println!(
        "refine: {n} Gaussians @256x256, {} steps: {steps_per_s:.2} steps/s (loss {:.4} -> {:.4})",
        result.steps_done,
        result.losses[0],
        result.losses[result.losses.len() - 1]
    );
    let doc = serde_json::json!({
        "cpu_threads": rayon::current_num_threads(), "runs": runs, "results": rows,
        "refine": {"gaussians": n, "resolution": 256, "steps": result.steps_done, "steps_per_s": steps_per_s},
    });
    std::fs::write(&out, serde_json::to_string_pretty(&doc).expect("json")).expect("writing the results");
    println!("wrote {}", out.display());
}

/// Forward and forward+backward on the gsplat comparison scene, 10k and 100k at 256x256.
fn comparison() {
    let runs: usize = arg("--runs").and_then(|s| s.parse().ok()).unwrap_or(7);
    let settings = RenderSettings::WHITE;
    for n in [10_000, 100_000] {
        let set = gsplat_comparison_scene(n, 1);
        let mut rng = SplitMix64::new(2);
        let d_rgb: Vec<[f32; 3]> =
            (0..256 * 256).map(|_| [0, 1, 2].map(|_| (rng.next_u64() % 1000) as f32 / 1000.0 - 0.5)).collect();
        let time = |f: &mut dyn FnMut(usize)| -> f64 {
            f(0);
            median(
                (0..runs)
                    .map(|r| {
                        let t = Instant::now();
                        f(r);
                        t.elapsed().as_secs_f64() * 1e3
                    })
                    .collect(),
            )
        };
        let fwd = time(&mut |r| {
            std::hint::black_box(cpu::render(&set, &comparison_camera(256, r), &settings));
        });
        let both = time(&mut |r| {
            std::hint::black_box(cpu::render_backward(&set, &comparison_camera(256, r), &settings, &d_rgb));
        });
        println!("gsplat scene {n:>7} Gaussians @256x256: forward {fwd:7.1} ms   forward+backward {both:7.1} ms");
    }
}
