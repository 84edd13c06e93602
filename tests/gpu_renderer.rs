//! The wgpu renderer (lavapipe in CI) against the CPU reference.
//!
//! Tolerance: the GPU composites the same splats in the same order, but
//! without the early stop (at most 1e-4 of colour per pixel) and, where the
//! device lacks float32 blending, in half floats (about 1e-3 per blend step,
//! accumulated over the splats of a pixel). Bounds: mean abs RGB 2e-3 and
//! max abs RGB 4e-2 with half floats; 1e-4 and 2e-3 with float32.

use glam::Vec3;
use ttt_raster::{cpu, RenderSettings};
use ttt_render::{render_offscreen, GpuContext};
use ttt_scene::demo::{demo_scene, random_scene};
use ttt_scene::Camera;
use ttt_studio_tests::gsplat_fixture::tiny_case;

fn context() -> GpuContext {
    GpuContext::headless().expect("a wgpu adapter (lavapipe: apt-get install mesa-vulkan-drivers libvulkan1)")
}

fn bounds(ctx: &GpuContext) -> (f32, f32) {
    if ctx.device.features().contains(wgpu_feature()) {
        (1e-4, 2e-3)
    } else {
        (2e-3, 4e-2)
    }
}

fn wgpu_feature() -> ttt_render::Features {
    ttt_render::Features::FLOAT32_BLENDABLE
}

fn compare(ctx: &GpuContext, scene: &ttt_scene::GaussianSet, cam: &Camera, settings: &RenderSettings, what: &str) {
    let cpu_img = cpu::render(scene, cam, settings);
    let gpu_img = render_offscreen(ctx, scene, cam, settings).expect("GPU render");
    let (mean, max) = (gpu_img.mean_abs_rgb_diff(&cpu_img), gpu_img.max_abs_rgb_diff(&cpu_img));
    let (mean_bound, max_bound) = bounds(ctx);
    println!("{what} on {}: mean |gpu - cpu| = {mean:.2e}, max = {max:.2e}", ctx.adapter_info.name);
    assert!(mean <= mean_bound, "{what}: mean difference {mean} > {mean_bound}");
    assert!(max <= max_bound, "{what}: max difference {max} > {max_bound}");
    let alpha_max = gpu_img.alpha.iter().zip(&cpu_img.alpha).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(alpha_max <= max_bound, "{what}: alpha differs by {alpha_max}");
}

#[test]
fn gpu_matches_cpu_on_the_gsplat_fixture() {
    let ctx = context();
    let case = tiny_case();
    compare(&ctx, &case.scene, &case.camera, &RenderSettings { background: [0.0; 3], sh_degree_cap: 3 }, "tiny_case");
}

#[test]
fn gpu_matches_cpu_on_random_and_demo_scenes() {
    let ctx = context();
    let cam = Camera::look_at(160, 120, 0.9, Vec3::new(2.0, -2.5, -6.0), Vec3::ZERO, Vec3::NEG_Y);
    let settings = RenderSettings { background: [1.0, 1.0, 1.0], sh_degree_cap: 3 };
    compare(&ctx, &random_scene(3000, 3, 11), &cam, &settings, "random SH3");
    let demo_cam = Camera::look_at(200, 130, 0.9, Vec3::new(3.0, -2.0, -4.0), Vec3::ZERO, Vec3::NEG_Y);
    compare(
        &ctx,
        &demo_scene(20_000),
        &demo_cam,
        &RenderSettings { background: [0.1, 0.2, 0.3], sh_degree_cap: 1 },
        "demo",
    );
}

#[test]
fn gpu_handles_empty_scenes() {
    let ctx = context();
    let cam = Camera::look_at(32, 16, 0.9, Vec3::new(0.0, 0.0, -3.0), Vec3::ZERO, Vec3::NEG_Y);
    let img = render_offscreen(
        &ctx,
        &ttt_scene::GaussianSet::empty(0),
        &cam,
        &RenderSettings { background: [0.5, 0.25, 1.0], sh_degree_cap: 3 },
    )
    .unwrap();
    assert!(img.rgb.iter().all(|c| *c == [0.5, 0.25, 1.0]));
}

/// The triplane field on the GPU against the CPU volume renderer: the same samples and
/// maths in float32; exp, log and the summation order differ (lavapipe's are not the CPU's),
/// so the bound is 1e-5 mean and 1e-4 max over RGB (measured on lavapipe: at most 1.1e-6 and 3.6e-6).
/// The field is 32 channels by 64 hidden units at 64 samples: past llvmpipe's limit of 65,535
/// loop iterations for one pass, so this also checks the multi-pass split; with and without
/// a shell (its 32 samples beyond the box, contracted).
#[test]
fn gpu_field_renderer_matches_the_cpu_volume_renderer() {
    use ttt_scene::demo::SplitMix64;
    use ttt_scene::triplane::TriplaneField;
    let ctx = context();
    let (r, c, h) = (16, 32, 64);
    let mut rng = SplitMix64::new(11);
    let packed: Vec<f32> = (0..TriplaneField::packed_len(r, c, h)).map(|_| rng.range(-0.6, 0.6)).collect();
    let mut plain = TriplaneField::from_packed(&packed, r, c, h, 1.0);
    plain.mlp.b2[0] = 3.0; // dense enough that the field, not the background, fills the image
                           // The shelled field thinner, so its shell samples show behind the box.
    let mut shelled = plain.clone().with_shell(0.5);
    shelled.mlp.b2[0] = -1.0;
    for (field, cam, what) in [
        (&plain, Camera::look_at(48, 36, 0.9, Vec3::new(0.5, -0.4, -2.6), Vec3::ZERO, Vec3::NEG_Y), "outside the box"),
        (&plain, Camera::look_at(40, 30, 1.2, Vec3::new(0.1, 0.2, -0.3), Vec3::Z, Vec3::NEG_Y), "inside it"),
        (&shelled, Camera::look_at(48, 36, 0.9, Vec3::new(0.5, -0.4, -2.6), Vec3::ZERO, Vec3::NEG_Y), "shell, outside"),
        (&shelled, Camera::look_at(40, 30, 1.2, Vec3::new(0.1, 0.2, -0.3), Vec3::Z, Vec3::NEG_Y), "shell, inside"),
    ] {
        let settings = ttt_volume::VolumeSettings::WHITE;
        let cpu_img = ttt_volume::render(field, &cam, &settings);
        let gpu_img = ttt_render::render_field_offscreen(
            &ctx,
            field,
            &cam,
            settings.samples as u32,
            settings.shell_samples as u32,
            settings.background,
        )
        .expect("GPU field render");
        let diffs: Vec<f32> =
            cpu_img.iter().zip(&gpu_img).flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs())).collect();
        let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
        let max = diffs.iter().copied().fold(0.0, f32::max);
        let spread =
            cpu_img.iter().map(|p| p[0]).fold(0f32, f32::max) - cpu_img.iter().map(|p| p[0]).fold(1f32, f32::min);
        println!(
            "field {what} on {}: mean |gpu - cpu| = {mean:.2e}, max = {max:.2e} (red spans {spread:.2})",
            ctx.adapter_info.name
        );
        assert!(spread > 0.05, "{what}: the test image is flat");
        assert!(mean <= 1e-5 && max <= 1e-4, "{what}: mean {mean:e}, max {max:e}");
    }
}
