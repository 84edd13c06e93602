//! The CPU reference rasterizer against gsplat 1.5's own render of `tiny_case`
//! (../shared/fixtures/gsplat-reference). Bound: 1e-4 max abs on RGB and alpha.

use ttt_raster::{cpu, RenderSettings};
use ttt_studio_tests::gsplat_fixture::tiny_case;

const BOUND: f32 = 1e-4;

#[test]
fn cpu_rasterizer_matches_gsplat_tiny_case() {
    let case = tiny_case();
    // gsplat composited over transparent black: a black background gives the same sums.
    let img = cpu::render(&case.scene, &case.camera, &RenderSettings { background: [0.0; 3], sh_degree_cap: 3 });
    let mut max_rgb = 0.0f32;
    let mut max_a = 0.0f32;
    for (p, e) in img.rgb.iter().zip(&img.alpha).zip(&case.expected) {
        let ((rgb, a), e) = ((p.0, p.1), e);
        for c in 0..3 {
            max_rgb = max_rgb.max((rgb[c] - e[c]).abs());
        }
        max_a = max_a.max((a - e[3]).abs());
    }
    println!("tiny_case: max |rgb - gsplat| = {max_rgb:.3e}, max |alpha - gsplat| = {max_a:.3e}");
    assert!(max_rgb <= BOUND, "RGB differs from gsplat by {max_rgb}");
    assert!(max_a <= BOUND, "alpha differs from gsplat by {max_a}");
    // The fixture is not trivial: it covers a good part of the image.
    assert!(case.expected.iter().filter(|e| e[3] > 0.1).count() > 1000);
}

#[test]
fn tiny_case_is_sensitive_to_the_low_pass() {
    // Guards the test itself: without the 0.3 blur the README reports a 0.033 error.
    let case = tiny_case();
    let mut scene = case.scene.clone();
    for s in &mut scene.log_scales {
        for v in s.iter_mut() {
            *v += 0.2;
        }
    }
    let img = cpu::render(&scene, &case.camera, &RenderSettings::default());
    let max = img.rgb.iter().zip(&case.expected).map(|(p, e)| (p[0] - e[0]).abs()).fold(0.0, f32::max);
    assert!(max > 1e-2, "a visibly different scene must fail the bound ({max})");
}

#[test]
fn differentiable_op_matches_gsplat_and_has_finite_gradients_on_tiny_case() {
    // The candle op renders exactly the reference rasterizer's image, so it
    // meets the same bound; its backward on the fixture is finite everywhere.
    let case = tiny_case();
    let settings = RenderSettings { background: [0.0; 3], sh_degree_cap: 3 };
    let packed = ttt_raster::packed::pack(&case.scene, &candle_core::Device::Cpu).unwrap();
    let var = candle_core::Var::from_tensor(&packed).unwrap();
    let img = ttt_raster::diff::render_packed(var.as_tensor(), &case.camera, &settings, case.scene.sh_degree).unwrap();
    let rgb: Vec<f32> = img.flatten_all().unwrap().to_vec1().unwrap();
    let max = rgb
        .chunks_exact(3)
        .zip(&case.expected)
        .map(|(p, e)| (0..3).map(|c| (p[c] - e[c]).abs()).fold(0.0f32, f32::max))
        .fold(0.0f32, f32::max);
    assert!(max <= BOUND, "op RGB differs from gsplat by {max}");
    let grads = img.sqr().unwrap().sum_all().unwrap().backward().unwrap();
    let g: Vec<f32> = grads.get(&var).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    assert!(g.iter().all(|v| v.is_finite()));
    assert!(g.iter().filter(|v| **v != 0.0).count() > g.len() / 2, "most parameters of a visible scene get gradient");
}
