//! How far a bounded cache's answers drift from the full cache's on the same
//! stream: `stream-bench --against-full` runs a StreamVGGT stream with every
//! frame's keys and values beside the pruned one and compares their depth,
//! points and cameras frame by frame.

use candle_core::Tensor;
use ttt_geometry::pose::pose_to_camera;
use ttt_geometry::VggtOutput;

/// One frame's drift of a pruned stream from the full-cache stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drift {
    /// Mean |d - d_full| over mean |d_full|.
    pub depth: f64,
    /// Mean ||p - p_full|| over mean ||p_full|| (points in the first camera's frame).
    pub points: f64,
    /// Angle between the two world-to-camera rotations, degrees.
    pub rotation_deg: f64,
    /// ||t - t_full|| over the full stream's mean depth (scale-free).
    pub translation: f64,
}

/// Compares one frame's outputs (`S` = 1) at network size `h` x `w`.
pub fn drift(pruned: &VggtOutput, full: &VggtOutput, h: usize, w: usize) -> candle_core::Result<Drift> {
    let flat = |t: &Tensor| t.flatten_all().and_then(|t| t.to_vec1::<f32>());
    let (d, df) = (flat(&pruned.depth)?, flat(&full.depth)?);
    let depth_scale = mean(df.iter().map(|v| v.abs() as f64));
    let depth = mean(d.iter().zip(&df).map(|(a, b)| (a - b).abs() as f64)) / depth_scale.max(1e-12);
    let (p, pf) = (flat(&pruned.world_points)?, flat(&full.world_points)?);
    let norm = |v: &[f32]| (v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>()).sqrt();
    let points_scale = mean(pf.chunks(3).map(norm));
    let points = mean(p.chunks(3).zip(pf.chunks(3)).map(|(a, b)| {
        let diff: Vec<f32> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        norm(&diff)
    })) / points_scale.max(1e-12);
    let (e, _) = pose_to_camera(&flat(pruned.pose_enc())?, h, w);
    let (ef, _) = pose_to_camera(&flat(full.pose_enc())?, h, w);
    // ||R - Rf||_F = 2 sqrt(2) sin(angle / 2): exact zero for equal rotations, unlike acos of the trace.
    let frobenius: f64 =
        (0..3).flat_map(|i| (0..3).map(move |j| (e[i][j] as f64 - ef[i][j] as f64).powi(2))).sum::<f64>().sqrt();
    let rotation_deg = (2.0 * (frobenius / (2.0 * 2f64.sqrt())).clamp(0.0, 1.0).asin()).to_degrees();
    let dt: Vec<f32> = (0..3).map(|i| e[i][3] - ef[i][3]).collect();
    let translation = norm(&dt) / depth_scale.max(1e-12);
    Ok(Drift { depth, points, rotation_deg, translation })
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn output(depth: f32, point: f32, yaw: f32) -> VggtOutput {
        let dev = Device::Cpu;
        let (h, w) = (2, 3);
        // Pose encoding: translation, quaternion (x, y, z, w), two fields of view.
        let (s, c) = (yaw / 2.0).sin_cos();
        let pose = Tensor::from_vec(vec![0.0f32, 0.0, 1.0, 0.0, s, 0.0, c, 1.0, 1.0], (1, 9), &dev).unwrap();
        VggtOutput {
            pose_iterations: vec![pose],
            layers: vec![],
            grid: (1, 1),
            depth: Tensor::full(depth, (1, h, w, 1), &dev).unwrap(),
            depth_conf: Tensor::ones((1, h, w), candle_core::DType::F32, &dev).unwrap(),
            world_points: Tensor::full(point, (1, h, w, 3), &dev).unwrap(),
            world_points_conf: Tensor::ones((1, h, w), candle_core::DType::F32, &dev).unwrap(),
        }
    }

    #[test]
    fn drift_is_zero_for_the_same_answer_and_measures_each_difference() {
        let full = output(2.0, 1.0, 0.0);
        let same = drift(&output(2.0, 1.0, 0.0), &full, 2, 3).unwrap();
        assert_eq!(same, Drift { depth: 0.0, points: 0.0, rotation_deg: 0.0, translation: 0.0 });
        let off = drift(&output(2.2, 1.5, 10f32.to_radians()), &full, 2, 3).unwrap();
        assert!((off.depth - 0.1).abs() < 1e-5, "{off:?}");
        assert!((off.points - 0.5).abs() < 1e-5, "{off:?}");
        assert!((off.rotation_deg - 10.0).abs() < 1e-2, "{off:?}");
    }
}
