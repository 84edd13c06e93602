//! What the model benches share: arguments, medians, a ring of cameras.

use ttt_model::ViewCamera;

/// The value after `name` on the command line.
pub fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

/// The median (upper middle for an even count).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Camera `i` of `n` on a circle of radius 3 looking at the origin, for `w` x `h` images.
pub fn camera(i: usize, n: usize, h: usize, w: usize) -> ViewCamera {
    let a = std::f32::consts::TAU * i as f32 / n as f32;
    let (s, c) = a.sin_cos();
    ViewCamera {
        fxfycxcy: [0.9 * w as f32, 0.9 * w as f32, w as f32 / 2.0, h as f32 / 2.0],
        c2w: [[c, 0.0, -s, 3.0 * s], [0.0, 1.0, 0.0, 0.0], [s, 0.0, c, -3.0 * c], [0.0, 0.0, 0.0, 1.0]],
    }
}
