use glam::Vec3;
use ttt_scene::camera::Camera;
use ttt_scene::triplane::TriplaneField;

use super::*;

fn field(seed: u64) -> TriplaneField {
    let (r, c, h) = (8, 4, 8);
    let mut rng = SplitMix64::new(seed);
    let packed: Vec<f32> = (0..TriplaneField::packed_len(r, c, h)).map(|_| rng.range(-1.5, 1.5)).collect();
    TriplaneField::from_packed(&packed, r, c, h, 1.0)
}

fn camera(w: u32, h: u32) -> Camera {
    Camera::look_at(w, h, 0.8, Vec3::new(0.4, -0.3, -2.5), Vec3::ZERO, Vec3::NEG_Y)
}

#[test]
fn rays_that_miss_the_box_see_the_background_and_an_empty_field_is_transparent() {
    assert_eq!(box_span(Vec3::new(0.0, 3.0, -3.0), Vec3::Z, 1.0), None);
    let (near, far) = box_span(Vec3::new(0.0, 0.0, -3.0), Vec3::Z, 1.0).unwrap();
    assert!((near - 2.0).abs() < 1e-6 && (far - 4.0).abs() < 1e-6);
    // From inside the box the span starts at the origin.
    assert_eq!(box_span(Vec3::ZERO, Vec3::X, 1.0).map(|s| s.0), Some(0.0));
    let mut f = field(1);
    let hidden = f.mlp.hidden;
    f.mlp.w2[..hidden].iter_mut().for_each(|w| *w = 0.0);
    f.mlp.b2[0] = -60.0; // density ~ 0 everywhere
    let settings = VolumeSettings { background: [0.2, 0.4, 0.6], ..VolumeSettings::WHITE };
    let img = render(&f, &camera(12, 10), &settings);
    assert!(img.iter().all(|p| (0..3).all(|k| (p[k] - settings.background[k]).abs() < 1e-5)));
}

#[test]
fn an_opaque_field_shows_its_colour() {
    let mut f = field(2);
    let hidden = f.mlp.hidden;
    f.mlp.w2.iter_mut().for_each(|w| *w = 0.0);
    f.mlp.b2 = [200.0, 2.0, -2.0, 0.0].to_vec(); // dense, colour sigmoid(2, -2, 0)
    let cam = camera(9, 7);
    let img = render(&f, &cam, &VolumeSettings::WHITE);
    let centre = img[3 * 9 + 4];
    let want = [2f32, -2.0, 0.0].map(|x| 1.0 / (1.0 + (-x).exp()));
    assert!((0..3).all(|k| (centre[k] - want[k]).abs() < 1e-4), "{centre:?} vs {want:?}");
    assert_eq!(hidden, 8);
}

/// The backward against central differences of the rendered loss, for every parameter
/// group (planes, both layers), fixed and stratified sampling, without and with a shell
/// (its steps of unequal length; a camera inside the box, as the data's are, so the shell
/// shows through the box's thinner fog).
#[test]
fn the_render_backward_matches_finite_differences() {
    let inside = Camera::look_at(6, 5, 1.2, Vec3::new(0.2, -0.1, -0.4), Vec3::new(0.0, 0.0, 1.0), Vec3::NEG_Y);
    let mut shelled = field(3).with_shell(0.5);
    shelled.mlp.b2[0] = -2.0;
    for (f, cam, settings) in [
        (field(3), camera(6, 5), VolumeSettings { samples: 12, ..VolumeSettings::WHITE }),
        (field(3), camera(6, 5), VolumeSettings { samples: 12, stratified: Some(9), ..VolumeSettings::WHITE }),
        (shelled.clone(), inside, VolumeSettings { samples: 8, shell_samples: 6, ..VolumeSettings::WHITE }),
        (
            shelled,
            inside,
            VolumeSettings { samples: 8, shell_samples: 6, stratified: Some(2), ..VolumeSettings::WHITE },
        ),
    ] {
        let pixels = (cam.width * cam.height) as usize;
        let weights: Vec<[f32; 3]> =
            (0..pixels).map(|i| [((i % 5) as f32 - 2.0) * 0.3, 0.5, -((i % 3) as f32) * 0.4]).collect();
        let loss = |f: &TriplaneField| -> f64 {
            render(f, &cam, &settings)
                .iter()
                .zip(&weights)
                .map(|(p, w)| (0..3).map(|k| (p[k] * w[k]) as f64).sum::<f64>())
                .sum()
        };
        let grads = backward(&f, &cam, &settings, &weights);
        let packed = f.packed();
        let (r, c, h) = (f.resolution, f.channels, f.mlp.hidden);
        let mut rng = SplitMix64::new(4);
        let planes = 3 * c * r * r;
        // Every MLP parameter, and 60 plane values (the ones the rays touch have gradients).
        let mut indices: Vec<usize> = (planes..packed.len()).collect();
        indices.extend((0..60).map(|_| (rng.next_u64() as usize) % planes));
        indices.extend((0..planes).filter(|&i| grads[i] != 0.0).take(40));
        let mut nonzero = 0;
        for i in indices {
            let eps = 2e-3;
            let (mut hi, mut lo) = (packed.clone(), packed.clone());
            hi[i] += eps;
            lo[i] -= eps;
            let rebuild = |p: &[f32]| TriplaneField::from_packed(p, r, c, h, f.extent).with_shell(f.shell);
            let (up, mid, down) = (loss(&rebuild(&hi)), loss(&f), loss(&rebuild(&lo)));
            let fd = (up - down) / (2.0 * eps as f64);
            let g = grads[i] as f64;
            // ReLU and the cell boundaries are kinks: where a step crosses one, the gradient is
            // the one-sided difference on the side that does not.
            let close = |d: f64| (d - g).abs() < 3e-3 + 3e-2 * d.abs();
            let one_sided = [(up - mid) / eps as f64, (mid - down) / eps as f64];
            assert!(
                close(fd) || one_sided.iter().any(|&d| close(d)),
                "parameter {i}: analytic {g} vs finite {fd}, one-sided {one_sided:?} ({settings:?})"
            );
            nonzero += usize::from(g != 0.0);
        }
        assert!(nonzero > 50, "{nonzero} non-zero gradients checked");
    }
}

#[test]
fn the_op_renders_like_the_renderer_and_reaches_the_field() {
    use candle_core::{Device, Tensor, Var};
    let f = field(5);
    let cam = camera(8, 6);
    let settings = VolumeSettings { samples: 16, ..VolumeSettings::WHITE };
    let packed = Var::from_tensor(&Tensor::new(f.packed(), &Device::Cpu).unwrap()).unwrap();
    let op = RenderFieldOp {
        camera: cam,
        settings,
        resolution: f.resolution,
        channels: f.channels,
        hidden: f.mlp.hidden,
        extent: f.extent,
        shell: f.shell,
        pixels: None,
    };
    let img = render_packed(packed.as_tensor(), op).unwrap();
    assert_eq!(img.dims(), [6, 8, 3]);
    let direct: Vec<f32> = render(&f, &cam, &settings).into_iter().flatten().collect();
    assert_eq!(img.flatten_all().unwrap().to_vec1::<f32>().unwrap(), direct);
    let grads = img.sqr().unwrap().mean_all().unwrap().backward().unwrap();
    let g = grads.get(&packed).unwrap();
    assert!(g.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap() > 0.0);
}

/// A subset of pixels renders and differentiates like the same pixels of the whole image.
#[test]
fn a_pixel_subset_matches_the_whole_image() {
    let f = field(6);
    let cam = camera(10, 8);
    let settings = VolumeSettings { samples: 16, stratified: Some(3), ..VolumeSettings::WHITE };
    let full = render(&f, &cam, &settings);
    let pixels: Vec<u32> = vec![0, 7, 13, 42, 79, 55];
    let some = render_pixels(&f, &cam, &settings, &pixels);
    for (k, &p) in pixels.iter().enumerate() {
        assert_eq!(some[k], full[p as usize]);
    }
    let d: Vec<[f32; 3]> = pixels.iter().map(|&p| [p as f32 * 0.01, -0.3, 0.2]).collect();
    let mut dense = vec![[0f32; 3]; 80];
    for (k, &p) in pixels.iter().enumerate() {
        dense[p as usize] = d[k];
    }
    let a = backward_pixels(&f, &cam, &settings, &pixels, &d);
    let b = backward(&f, &cam, &settings, &dense);
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
    assert!(worst < 1e-5, "{worst}");
}

/// The viewport's shortcuts (rays stopped below 1e-3 transmittance, empty cells skipped)
/// stay within one 8-bit step of the exact render on a field like an object, skip most of
/// its box, and skip nothing of a field that is fog everywhere.
#[test]
fn the_viewport_render_is_the_exact_one_within_an_8_bit_step() {
    let sphere = TriplaneField::sphere(32, 4, 8, 0.5, 7);
    let cam = camera(40, 30);
    let exact = render(&sphere, &cam, &VolumeSettings::WHITE);
    let occupancy = Occupancy::of(&sphere, Occupancy::VIEWPORT_SIGMA);
    assert!(occupancy.fraction() < 0.25, "a sphere of radius 0.5 fills {}", occupancy.fraction());
    let fast = render_viewport(&sphere, &cam, &VolumeSettings::VIEWPORT, Some(&occupancy));
    let worst =
        exact.iter().zip(&fast).flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs())).fold(0f32, f32::max);
    assert!(worst < 1.0 / 255.0, "worst difference {worst}");
    // The sphere is opaque and in view: it is not all background.
    assert!(exact.iter().any(|p| (p[0] - 1.0).abs() > 0.1 || (p[1] - 1.0).abs() > 0.1));
    let fog = field(4);
    assert_eq!(Occupancy::of(&fog, Occupancy::VIEWPORT_SIGMA).fraction(), 1.0);
    // With a shell: the sphere sits in the box (radius 0.75 of it), the shell is empty and
    // skipped too, the long shell rays within the same step.
    let shelled = TriplaneField::sphere(48, 4, 8, 0.5, 7).with_shell(0.5);
    for cam in [cam, Camera::look_at(30, 20, 1.2, Vec3::new(0.1, -0.2, -0.9), Vec3::ZERO, Vec3::NEG_Y)] {
        let exact = render(&shelled, &cam, &VolumeSettings::WHITE);
        let occupancy = Occupancy::of(&shelled, Occupancy::VIEWPORT_SIGMA);
        assert!(occupancy.fraction() < 0.2, "a sphere in a shelled field fills {}", occupancy.fraction());
        let fast = render_viewport(&shelled, &cam, &VolumeSettings::VIEWPORT, Some(&occupancy));
        let worst =
            exact.iter().zip(&fast).flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs())).fold(0f32, f32::max);
        assert!(worst < 1.0 / 255.0, "shelled: worst difference {worst}");
        assert!(exact.iter().any(|p| (p[0] - 1.0).abs() > 0.1 || (p[1] - 1.0).abs() > 0.1));
    }
}

/// The inverse contraction: plane coordinates back to the point, and the edge pulled in.
#[test]
fn point_at_inverts_the_plane_coordinates() {
    for f in [field(1), field(1).with_shell(0.5)] {
        for p in [Vec3::new(0.2, -0.7, 0.4), Vec3::new(1.5, 0.3, -0.2), Vec3::new(-4.0, 7.0, 30.0)] {
            let back = f.point_at(f.plane_coordinates(p));
            if f.shell > 0.0 || p.abs().max_element() <= 1.0 {
                assert!((back - p).length() < 1e-3 * p.length().max(1.0), "{p} -> {back} (shell {})", f.shell);
            }
        }
    }
    let f = field(1).with_shell(0.5);
    assert!(f.point_at(Vec3::new(1.0, 0.0, 0.0)).is_finite());
}

/// The shell's bins tile `[start, shell_t(REACH)]` without gaps, grow with distance, and
/// hold their samples; a field with a shell draws what lies beyond the box (a ray from
/// inside meets an opaque shell's colour, which the box's samples alone never reach).
#[test]
fn the_shell_is_sampled_beyond_the_box_in_growing_steps() {
    let (mut ts, mut deltas) = (Vec::new(), Vec::new());
    shell_ts(1.5, 1.0, 8, None, &mut ts, &mut deltas);
    let mut edge = 1.5;
    for (t, d) in ts.iter().zip(&deltas) {
        assert!(*t > edge && *t < edge + d, "sample {t} outside its bin [{edge}, {}]", edge + d);
        edge += d;
    }
    assert!((edge - shell_t(1.5, 1.0, SHELL_REACH)).abs() < 1e-4 && (edge - 10.5).abs() < 1e-3, "{edge}");
    assert!(deltas.windows(2).all(|w| w[1] > w[0]), "{deltas:?}");
    // Stratified samples stay in their bins.
    let (mut ts2, mut deltas2) = (Vec::new(), Vec::new());
    shell_ts(1.5, 1.0, 8, Some(&mut SplitMix64::new(3)), &mut ts2, &mut deltas2);
    assert_eq!(deltas2, deltas);
    assert!(ts2.iter().zip(&ts).all(|(a, b)| (a - b).abs() < 0.5 * deltas[7]) && ts2 != ts);

    // Empty inside the box (|p|_inf < 1: the plane coordinates stay within 1/1.5), opaque
    // red beyond it: channel 0 of every plane holds its cell's max-norm, so the summed feature
    // is about 2 |z| + max(|x|, |y|) along these near-axial rays, and hidden unit 0 fires past
    // 1.6 (|z| past 0.8 on the axis: in the shell).
    let (r, c, h) = (24, 2, 4);
    let mut f =
        TriplaneField::from_packed(&vec![0.0; TriplaneField::packed_len(r, c, h)], r, c, h, 1.0).with_shell(0.5);
    for plane in 0..3 {
        for row in 0..r {
            for col in 0..r {
                let x = ((col as f32 + 0.5) / r as f32) * 2.0 - 1.0;
                let y = ((row as f32 + 0.5) / r as f32) * 2.0 - 1.0;
                f.planes[((plane * r + row) * r + col) * c] = x.abs().max(y.abs());
            }
        }
    }
    f.mlp.w1[0] = 1.0;
    f.mlp.b1[0] = -1.6;
    f.mlp.w2[0] = 400.0;
    f.mlp.b2 = vec![-30.0, 6.0, -6.0, -6.0];
    let cam = Camera::look_at(6, 4, 0.6, Vec3::ZERO, Vec3::Z, Vec3::NEG_Y);
    let with_shell = render(&f, &cam, &VolumeSettings::WHITE);
    assert!(with_shell.iter().all(|p| p[0] > 0.9 && p[1] < 0.1), "{with_shell:?}");
    let boxed = render(&f, &cam, &VolumeSettings { shell_samples: 0, ..VolumeSettings::WHITE });
    assert!(boxed.iter().all(|p| p[1] > 0.99), "the box alone is empty: {boxed:?}");
}
