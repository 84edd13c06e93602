//! Row-wise kernels: each row of a `[rows, width]` buffer is normalised in one pass,
//! rows split over rayon's pool in blocks.

use rayon::prelude::*;

use crate::simd::{max, sum, sum_sq};

/// Rows handed to one rayon task: enough work per task to hide the scheduling.
fn rows_per_task(width: usize) -> usize {
    (16384 / width.max(1)).max(1)
}

dispatch! {
    fn layer_norm_rows(x: &[f32], w: &[f32], eps: f32, out: &mut [f32]) {
        let d = w.len();
        for (xr, yr) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            let mean = sum(xr) / d as f32;
            let mut acc = [0f32; 16];
            let mut tail = 0.0;
            let mut ch = xr.chunks_exact(16);
            for c in &mut ch {
                for i in 0..16 {
                    let v = c[i] - mean;
                    acc[i] += v * v;
                }
            }
            for &v in ch.remainder() {
                tail += (v - mean) * (v - mean);
            }
            let var = (acc.iter().sum::<f32>() + tail) / d as f32;
            let inv = 1.0 / (var + eps).sqrt();
            for i in 0..d {
                yr[i] = (xr[i] - mean) * inv * w[i];
            }
        }
    }
}

dispatch! {
    fn rms_norm_rows(x: &[f32], w: &[f32], eps: f32, out: &mut [f32]) {
        let d = w.len();
        for (xr, yr) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            let inv = 1.0 / (sum_sq(xr) / d as f32 + eps).sqrt();
            for i in 0..d {
                yr[i] = xr[i] * inv * w[i];
            }
        }
    }
}

dispatch! {
    fn softmax_rows(x: &mut [f32], width: usize) {
        for r in x.chunks_exact_mut(width) {
            let m = max(r);
            for v in r.iter_mut() {
                *v = crate::act::exp(*v - m);
            }
            let s = sum(r);
            for v in r.iter_mut() {
                *v /= s;
            }
        }
    }
}

/// Bias-free LayerNorm over rows of width `w.len()`: `(x - mean) / sqrt(var + eps) * w`.
pub fn layer_norm(x: &[f32], w: &[f32], eps: f32, out: &mut [f32]) {
    assert!(x.len() == out.len() && x.len().is_multiple_of(w.len().max(1)), "layer_norm: shapes");
    let step = rows_per_task(w.len()) * w.len();
    out.par_chunks_mut(step).zip(x.par_chunks(step)).for_each(|(o, x)| layer_norm_rows(x, w, eps, o));
}

/// RMSNorm over rows of width `w.len()`: `x / sqrt(mean(x^2) + eps) * w`.
pub fn rms_norm(x: &[f32], w: &[f32], eps: f32, out: &mut [f32]) {
    assert!(x.len() == out.len() && x.len().is_multiple_of(w.len().max(1)), "rms_norm: shapes");
    let step = rows_per_task(w.len()) * w.len();
    out.par_chunks_mut(step).zip(x.par_chunks(step)).for_each(|(o, x)| rms_norm_rows(x, w, eps, o));
}

/// RMSNorm of one small row block on the calling thread (inside an outer parallel loop).
pub fn rms_norm_serial(x: &[f32], w: &[f32], eps: f32, out: &mut [f32]) {
    assert!(x.len() == out.len() && x.len().is_multiple_of(w.len().max(1)), "rms_norm: shapes");
    rms_norm_rows(x, w, eps, out);
}

/// Softmax over rows of `width`, in place, on the calling thread.
pub fn softmax_serial(x: &mut [f32], width: usize) {
    assert!(width > 0 && x.len().is_multiple_of(width), "softmax: shapes");
    softmax_rows(x, width);
}

dispatch! {
    fn l2_rows(x: &mut [f32], rs: usize, off: usize, width: usize, eps: f32) {
        for r in x.chunks_mut(rs) {
            if r.len() < off + width {
                continue;
            }
            let seg = &mut r[off..off + width];
            let inv = 1.0 / (sum_sq(seg).sqrt() + eps);
            for v in seg.iter_mut() {
                *v *= inv;
            }
        }
    }
}

/// In place, for each row of a buffer with row stride `rs`, the segment
/// `[off, off + width)` becomes `seg / (||seg|| + eps)`.
pub fn l2_normalize_segments(x: &mut [f32], rs: usize, off: usize, width: usize, eps: f32) {
    assert!(rs > 0 && x.len().is_multiple_of(rs) && off + width <= rs, "l2_normalize: shapes");
    let step = rows_per_task(rs) * rs;
    x.par_chunks_mut(step).for_each(|c| l2_rows(c, rs, off, width, eps));
}

dispatch! {
    fn col_sq_sums(w: &[f32], cols: usize, acc: &mut [f32]) {
        for r in w.chunks_exact(cols) {
            for j in 0..cols {
                acc[j] += r[j] * r[j];
            }
        }
    }
}

/// The LaCT weight renormalisation of a row-major `[rows, cols]` matrix in place:
/// each column is divided by (its L2 norm + eps) and multiplied by `target[col]`.
pub fn renormalize_columns(w: &mut [f32], cols: usize, target: &[f32], eps: f32) {
    assert!(cols > 0 && w.len().is_multiple_of(cols) && target.len() == cols, "renormalize_columns: shapes");
    // Column sums over disjoint row blocks, then added in block order.
    let step = rows_per_task(cols).max(64) * cols;
    let partial: Vec<Vec<f32>> = w
        .par_chunks(step)
        .map(|c| {
            let mut acc = vec![0f32; cols];
            col_sq_sums(c, cols, &mut acc);
            acc
        })
        .collect();
    let mut norm = vec![0f32; cols];
    for p in &partial {
        for j in 0..cols {
            norm[j] += p[j];
        }
    }
    let denom: Vec<f32> = norm.iter().map(|s| s.sqrt() + eps).collect();
    w.par_chunks_mut(step).for_each(|c| renorm_rows(c, cols, &denom, target));
}

dispatch! {
    fn renorm_rows(w: &mut [f32], cols: usize, denom: &[f32], target: &[f32]) {
        // w / (n + eps) * t, as the reference computes it: the division first.
        for r in w.chunks_exact_mut(cols) {
            for j in 0..cols {
                r[j] = r[j] / denom[j] * target[j];
            }
        }
    }
}

/// Frobenius norm squared of a buffer (parallel partial sums).
pub fn sum_of_squares(x: &[f32]) -> f32 {
    x.par_chunks(1 << 16).map(sum_sq_chunk).collect::<Vec<f32>>().iter().sum()
}

dispatch! {
    fn sum_sq_chunk(x: &[f32]) -> f32 {
        sum_sq(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize) -> Vec<f32> {
        (0..n).map(|i| ((i * 7919 % 1013) as f32 / 1013.0 - 0.4) * 3.0).collect()
    }

    #[test]
    fn norms_match_the_definitions() {
        let d = 37;
        let x = values(5 * d);
        let w: Vec<f32> = (0..d).map(|i| 0.5 + i as f32 / d as f32).collect();
        let mut ln = vec![0f32; x.len()];
        let mut rms = vec![0f32; x.len()];
        layer_norm(&x, &w, 1e-5, &mut ln);
        rms_norm(&x, &w, 1e-5, &mut rms);
        for r in 0..5 {
            let row: Vec<f64> = x[r * d..(r + 1) * d].iter().map(|&v| v as f64).collect();
            let mean = row.iter().sum::<f64>() / d as f64;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d as f64;
            let ms = row.iter().map(|v| v * v).sum::<f64>() / d as f64;
            for i in 0..d {
                let want = (row[i] - mean) / (var + 1e-5).sqrt() * w[i] as f64;
                assert!((ln[r * d + i] as f64 - want).abs() < 1e-5, "ln {r},{i}");
                let want = row[i] / (ms + 1e-5).sqrt() * w[i] as f64;
                assert!((rms[r * d + i] as f64 - want).abs() < 1e-5, "rms {r},{i}");
            }
        }
    }

    #[test]
    fn softmax_rows_sum_to_one_and_keep_order() {
        let mut x = values(3 * 50);
        x[7] = 80.0; // large logits must not overflow
        let orig = x.clone();
        softmax_serial(&mut x, 50);
        for r in 0..3 {
            let row = &x[r * 50..(r + 1) * 50];
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            let m = orig[r * 50..(r + 1) * 50].iter().cloned().fold(f32::MIN, f32::max);
            let z: f64 = orig[r * 50..(r + 1) * 50].iter().map(|&v| ((v - m) as f64).exp()).sum();
            for i in 0..50 {
                let want = ((orig[r * 50 + i] - m) as f64).exp() / z;
                assert!((row[i] as f64 - want).abs() < 1e-6 * (1.0 + want), "{r},{i}");
            }
        }
    }

    #[test]
    fn segments_and_columns() {
        let mut x = values(4 * 10);
        let orig = x.clone();
        l2_normalize_segments(&mut x, 10, 3, 5, 1e-5);
        for r in 0..4 {
            let n: f32 = orig[r * 10 + 3..r * 10 + 8].iter().map(|v| v * v).sum::<f32>().sqrt();
            for i in 0..10 {
                let want = if (3..8).contains(&i) { orig[r * 10 + i] / (n + 1e-5) } else { orig[r * 10 + i] };
                assert!((x[r * 10 + i] - want).abs() < 1e-6);
            }
        }
        let mut w = values(300 * 6);
        let target = [1.0, 2.0, 0.5, 3.0, 1.5, 0.25];
        renormalize_columns(&mut w, 6, &target, 1e-5);
        for j in 0..6 {
            let n: f32 = (0..300).map(|i| w[i * 6 + j].powi(2)).sum::<f32>().sqrt();
            assert!((n - target[j]).abs() < 1e-4 * target[j], "{j}: {n}");
        }
        assert!((sum_of_squares(&[3.0, 4.0]) - 25.0).abs() < 1e-6);
    }
}
