//! The pose encoding `[t_x, t_y, t_z, q_x, q_y, q_z, q_w, fov_h, fov_w]` to
//! cameras: extrinsics `[R(q) | t]` (camera from world, OpenCV axes; R from a
//! possibly non-unit q with s = 2/|q|^2) and pinhole intrinsics in pixels of
//! the network input, principal point at the centre.

use candle_core::Tensor;

/// Camera-from-world `[R | t]` (3 x 4) and the intrinsic matrix (3 x 3) of one encoding.
pub fn pose_to_camera(p: &[f32], height: usize, width: usize) -> ([[f32; 4]; 3], [[f32; 3]; 3]) {
    let (t, q) = ([p[0], p[1], p[2]], [p[3], p[4], p[5], p[6]]);
    let [i, j, k, r] = q;
    let s = 2.0 / (i * i + j * j + k * k + r * r);
    let rot = [
        [1.0 - s * (j * j + k * k), s * (i * j - k * r), s * (i * k + j * r)],
        [s * (i * j + k * r), 1.0 - s * (i * i + k * k), s * (j * k - i * r)],
        [s * (i * k - j * r), s * (j * k + i * r), 1.0 - s * (i * i + j * j)],
    ];
    let ext = [0, 1, 2].map(|row| [rot[row][0], rot[row][1], rot[row][2], t[row]]);
    let (fov_h, fov_w) = (p[7], p[8]);
    let fy = (height as f32 / 2.0) / (fov_h / 2.0).tan();
    let fx = (width as f32 / 2.0) / (fov_w / 2.0).tan();
    let intr = [[fx, 0.0, width as f32 / 2.0], [0.0, fy, height as f32 / 2.0], [0.0, 0.0, 1.0]];
    (ext, intr)
}

/// Extrinsics `[1, S, 3, 4]` and intrinsics `[1, S, 3, 3]` of pose encodings `[S, 9]` (the official layout).
pub fn cameras_tensor(pose: &Tensor, height: usize, width: usize) -> candle_core::Result<(Tensor, Tensor)> {
    let rows: Vec<Vec<f32>> = pose.to_vec2()?;
    let (mut e, mut k): (Vec<f32>, Vec<f32>) = (Vec::new(), Vec::new());
    for p in &rows {
        let (ext, intr) = pose_to_camera(p, height, width);
        e.extend(ext.iter().flatten());
        k.extend(intr.iter().flatten());
    }
    let s = rows.len();
    Ok((Tensor::from_vec(e, (1, s, 3, 4), pose.device())?, Tensor::from_vec(k, (1, s, 3, 3), pose.device())?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_identity_quaternion_at_any_scale_is_the_identity_rotation() {
        let (e, k) = pose_to_camera(&[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 2.0, 1.0, 1.5], 100, 200);
        assert_eq!(e, [[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0]]);
        assert!((k[0][0] - 100.0 / (0.75f32).tan()).abs() < 1e-3 && k[0][2] == 100.0 && k[1][2] == 50.0);
    }
}
