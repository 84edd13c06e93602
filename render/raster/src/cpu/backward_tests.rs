//! Finite-difference checks of the backward pass on random small scenes.

use ttt_scene::demo::SplitMix64;
use ttt_scene::{Camera, GaussianSet};

use super::*;

fn uniform(r: &mut SplitMix64, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * ((r.next_u64() >> 40) as f32 / (1u64 << 24) as f32)
}

/// Gaussians of a few pixels' size in front of a 40x32 camera, opacities
/// 0.2-0.8 (no alpha clamp, no early stop), SH degree 3.
fn scene(seed: u64, n: usize) -> (GaussianSet, Camera) {
    let mut r = SplitMix64::new(seed);
    let cam = Camera::look_at(40, 32, 0.9, glam::Vec3::new(0.3, -0.2, -4.0), glam::Vec3::ZERO, glam::Vec3::NEG_Y);
    let mut set = GaussianSet::empty(3);
    for _ in 0..n {
        let mean = [uniform(&mut r, -0.8, 0.8), uniform(&mut r, -0.6, 0.6), uniform(&mut r, -0.5, 0.5)];
        let ls = [0, 1, 2].map(|_| uniform(&mut r, -2.6, -1.7));
        let q = [
            uniform(&mut r, -1.0, 1.0),
            uniform(&mut r, -1.0, 1.0),
            uniform(&mut r, -1.0, 1.0),
            uniform(&mut r, -1.0, 1.0),
        ];
        let o = uniform(&mut r, -1.4, 1.4);
        let sh: Vec<[f32; 3]> =
            (0..16).map(|k| [0, 1, 2].map(|_| uniform(&mut r, -0.6, 0.6) / (1.0 + k as f32))).collect();
        set.push(mean, ls, q, o, &sh);
    }
    (set, cam)
}

/// The scalar loss sum_p w_p . rgb_p.
fn loss(set: &GaussianSet, cam: &Camera, w: &[[f32; 3]], settings: &RenderSettings) -> f64 {
    let img = crate::cpu::render(set, cam, settings);
    img.rgb.iter().zip(w).map(|(c, w)| (0..3).map(|k| c[k] as f64 * w[k] as f64).sum::<f64>()).sum()
}

/// Every parameter as (name, getter/setter index): flat views into the set.
fn params(set: &mut GaussianSet) -> Vec<(&'static str, &mut f32)> {
    let mut out: Vec<(&'static str, &mut f32)> = Vec::new();
    out.extend(set.means.iter_mut().flatten().map(|v| ("mean", v)));
    out.extend(set.log_scales.iter_mut().flatten().map(|v| ("log_scale", v)));
    out.extend(set.rotations.iter_mut().flatten().map(|v| ("quat", v)));
    out.extend(set.opacity_logits.iter_mut().map(|v| ("opacity", v)));
    out.extend(set.sh.iter_mut().flatten().map(|v| ("sh", v)));
    out
}

#[test]
fn gradients_match_central_differences() {
    let settings = RenderSettings { background: [0.9, 0.4, 0.1], sh_degree_cap: 3 };
    let mut worst_ratio = 0.0f64;
    let (mut skipped, mut total) = (0usize, 0usize);
    for seed in [1u64, 2] {
        let (set, cam) = scene(seed, 12);
        let mut r = SplitMix64::new(seed + 100);
        let w: Vec<[f32; 3]> =
            (0..cam.width * cam.height).map(|_| [0, 1, 2].map(|_| uniform(&mut r, -1.0, 1.0))).collect();
        let (_, grads) = render_backward(&set, &cam, &settings, &w);
        let mut g = grads.clone();
        let analytic: Vec<(&str, f32)> = params(&mut g).into_iter().map(|(n, v)| (n, *v)).collect();
        let mut probe = set.clone();
        let base = loss(&probe, &cam, &w, &settings);
        let n_params = analytic.len();
        let mut failures = Vec::new();
        for p in 0..n_params {
            let (name, an) = analytic[p];
            let orig = *params(&mut probe)[p].1;
            // The forward has true jumps (the 1/255 alpha cut-off ring, tile
            // and depth-order changes): where the one-sided differences
            // disagree the step crossed one, so retry with a smaller step;
            // a parameter that is never smooth is skipped and counted.
            let mut checked = None;
            for h in [1e-3f32, 2.5e-4, 6e-5] {
                *params(&mut probe)[p].1 = orig + h;
                let up = loss(&probe, &cam, &w, &settings);
                *params(&mut probe)[p].1 = orig - h;
                let down = loss(&probe, &cam, &w, &settings);
                *params(&mut probe)[p].1 = orig;
                let noise = 4e-6 / h as f64;
                let (fwd, bwd) = ((up - base) / h as f64, (base - down) / h as f64);
                if (fwd - bwd).abs() <= 0.05 * fwd.abs().max(bwd.abs()) + 4.0 * noise {
                    checked = Some(((up - down) / (2.0 * h as f64), noise));
                    break;
                }
            }
            let Some((fd, noise)) = checked else {
                skipped += 1;
                continue;
            };
            // Bound: 1% relative plus the float32 noise of the difference.
            let bound = 0.01 * fd.abs().max(an.abs() as f64) + 2.0 * noise;
            let err = (fd - an as f64).abs();
            worst_ratio = worst_ratio.max(err / bound);
            if err > bound {
                failures.push(format!("{name} #{p}: analytic {an} vs finite difference {fd}"));
            }
            total += 1;
        }
        assert!(
            failures.is_empty(),
            "seed {seed}: {} of {n_params} parameters off:\n{}",
            failures.len(),
            failures.join("\n")
        );
        // The check is not vacuous: every parameter group has gradient.
        for group in ["mean", "log_scale", "quat", "opacity", "sh"] {
            assert!(analytic.iter().any(|(n, v)| *n == group && v.abs() > 1e-2), "{group} has no gradient");
        }
    }
    eprintln!("checked {total} parameters, skipped {skipped} at jumps; worst |error| / bound = {worst_ratio:.3}");
    assert!(skipped * 50 <= total, "{skipped} of {total} parameters never smooth");
}

#[test]
fn rendered_image_is_the_forward_image() {
    let (set, cam) = scene(5, 10);
    let settings = RenderSettings::WHITE;
    let zeros = vec![[0.0f32; 3]; (cam.width * cam.height) as usize];
    let (img, grads) = render_backward(&set, &cam, &settings, &zeros);
    assert_eq!(img, crate::cpu::render(&set, &cam, &settings));
    assert!(grads.means.iter().flatten().all(|v| *v == 0.0));
}

#[test]
fn screen_gradient_is_the_projected_mean_gradient_in_ndc() {
    // One axis-aligned Gaussian on the optical axis: moving it parallel to the
    // image plane translates its splat (the covariance changes to second order
    // only), so the NDC gradient is the pixel-space finite difference times
    // half the image size.
    let settings = RenderSettings { background: [1.0; 3], sh_degree_cap: 0 };
    let cam = Camera::look_at(40, 32, 0.9, glam::Vec3::new(0.0, 0.0, -4.0), glam::Vec3::ZERO, glam::Vec3::NEG_Y);
    let mut set = GaussianSet::empty(0);
    set.push([0.0, 0.0, 0.0], [-1.9, -2.1, -2.0], [1.0, 0.0, 0.0, 0.0], 0.5, &[[0.8, -0.3, 0.2]]);
    let mut r = SplitMix64::new(7);
    let w: Vec<[f32; 3]> = (0..40 * 32).map(|_| [0, 1, 2].map(|_| uniform(&mut r, -1.0, 1.0))).collect();
    let (_, screen) = gradients_and_screen(&set, &cam, &settings, &w);
    let got = screen[0].expect("the Gaussian is in view") as f64;
    // World x and y are the camera's x and -y at this pose; u moves by fx * dx / z pixels.
    let z = 4.0f64;
    let fx = cam.intrinsics.fx as f64;
    let fy = cam.intrinsics.fy as f64;
    let h = 1e-3f32;
    let diff = |axis: usize| {
        let (mut a, mut b) = (set.clone(), set.clone());
        a.means[0][axis] += h;
        b.means[0][axis] -= h;
        (loss(&a, &cam, &w, &settings) - loss(&b, &cam, &w, &settings)) / (2.0 * h as f64)
    };
    let du = diff(0) * z / fx * 20.0;
    let dv = diff(1) * z / fy * 16.0;
    let want = du.hypot(dv);
    assert!((got - want).abs() <= 0.02 * want, "screen gradient {got} vs finite differences {want}");
    // A camera that does not see it reports None.
    let away =
        Camera::look_at(40, 32, 0.9, glam::Vec3::new(0.0, 0.0, 4.0), glam::Vec3::new(0.0, 0.0, 8.0), glam::Vec3::NEG_Y);
    assert_eq!(gradients_and_screen(&set, &away, &settings, &w).1, vec![None]);
}

#[test]
fn the_kept_forward_gives_the_gradients_of_a_fresh_walk_bit_for_bit() {
    // Large enough for splats to overlap, stop early and share tiles.
    let (set, cam) = scene(9, 60);
    let settings = RenderSettings { background: [0.2, 0.5, 0.7], sh_degree_cap: 3 };
    let mut r = SplitMix64::new(11);
    let w: Vec<[f32; 3]> = (0..40 * 32).map(|_| [0, 1, 2].map(|_| uniform(&mut r, -1.0, 1.0))).collect();
    let fresh = gradients_and_screen(&set, &cam, &settings, &w);
    let (img, mut record) = render_recorded(&set, &cam, &settings);
    assert_eq!(img, crate::cpu::render(&set, &cam, &settings));
    assert!(record.composited.as_ref().is_some_and(|c| c.tiles.iter().any(|t| t.contribs.len() > 0)));
    assert_eq!(record.gradients_and_screen(&set, &w), fresh);
    // A record too large to keep its walks falls back to walking again, with the same result.
    record.composited = None;
    assert_eq!(record.gradients_and_screen(&set, &w), fresh);
}

#[test]
fn several_views_render_as_alone_and_sum_their_gradients() {
    let (set, cam) = scene(5, 60);
    let settings = RenderSettings { background: [0.2, 0.5, 0.7], sh_degree_cap: 3 };
    let side = Camera::look_at(40, 32, 0.9, glam::Vec3::new(-1.5, -0.4, -3.6), glam::Vec3::ZERO, glam::Vec3::NEG_Y);
    let top = Camera::look_at(40, 32, 0.8, glam::Vec3::new(0.2, -3.0, -2.5), glam::Vec3::ZERO, glam::Vec3::NEG_Y);
    let cameras = [cam, side, top];
    let mut r = SplitMix64::new(13);
    let ws: Vec<Vec<[f32; 3]>> =
        (0..3).map(|_| (0..40 * 32).map(|_| [0, 1, 2].map(|_| uniform(&mut r, -1.0, 1.0))).collect()).collect();
    let rendered = render_recorded_views(&set, &cameras, &settings);
    let images = crate::cpu::render_views(&set, &cameras, &settings);
    for (((img, _), plain), c) in rendered.iter().zip(&images).zip(&cameras) {
        assert_eq!(img, &crate::cpu::render(&set, c, &settings));
        assert_eq!(plain, img);
    }
    let records: Vec<ForwardRecord> = rendered.into_iter().map(|(_, r)| r).collect();
    let d_rgbs: Vec<&[[f32; 3]]> = ws.iter().map(|w| w.as_slice()).collect();
    let summed = gradients_views(&set, &records, &d_rgbs);
    // The per-view gradients, summed: the same up to the order of the sums.
    let alone: Vec<GaussianSet> = cameras.iter().zip(&ws).map(|(c, w)| gradients(&set, c, &settings, w)).collect();
    let flat = |g: &GaussianSet| -> Vec<f32> { crate::packed::pack_floats(g) };
    let want: Vec<f32> = (0..flat(&alone[0]).len()).map(|j| alone.iter().map(|g| flat(g)[j]).sum()).collect();
    let got = flat(&summed);
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.0);
    for (j, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!((g - w).abs() <= 1e-5 * scale, "parameter {j}: {g} against {w} (scale {scale})");
    }
    // One view through the multi-view path is the single-view backward, bit for bit.
    let one = render_recorded_views(&set, &cameras[..1], &settings).into_iter().map(|(_, r)| r).collect::<Vec<_>>();
    assert_eq!(gradients_views(&set, &one, &d_rgbs[..1]), alone[0]);
}
