//! Scene normalisation before inference, as the official data pipeline does it:
//! re-express all poses relative to the first camera or to a mean camera, then
//! scale translations so the largest |t| component is 1. The inverse is kept so
//! results go back to the user's world frame.

use glam::{DMat3, DMat4, DQuat, DVec3};

use ttt_scene::camera::Camera;
use ttt_scene::gaussians::GaussianSet;
use ttt_scene::similarity::Similarity;

/// Which frame the scene is normalised to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Normalization {
    /// The first input camera becomes the identity.
    FirstCamera,
    /// The official mean pose of all input cameras becomes the identity.
    #[default]
    MeanCamera,
}

/// original = `frame` * (`scale` * normalised): a rigid frame and a uniform scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneTransform {
    /// The normalised frame's pose in the original world (rigid).
    pub frame: DMat4,
    /// Original units per normalised unit.
    pub scale: f64,
}

/// The official `mean_pose`: centre = mean camera centre; forward = normalised
/// sum of the cameras' z axes; "up" = sum of their y axes; x = up x forward.
pub fn mean_pose(c2ws: &[DMat4]) -> DMat4 {
    let n = c2ws.len().max(1) as f64;
    let center = c2ws.iter().map(|m| m.w_axis.truncate()).sum::<DVec3>() / n;
    let z = c2ws.iter().map(|m| m.z_axis.truncate()).sum::<DVec3>().normalize();
    let up = c2ws.iter().map(|m| m.y_axis.truncate()).sum::<DVec3>();
    let x = up.cross(z).normalize();
    let y = z.cross(x).normalize();
    DMat4::from_cols(x.extend(0.0), y.extend(0.0), z.extend(0.0), center.extend(1.0))
}

impl SceneTransform {
    /// The transform that normalises `cameras` (the input views).
    pub fn fit(cameras: &[Camera], how: Normalization) -> Self {
        let c2ws: Vec<DMat4> = cameras.iter().map(|c| c.c2w().as_dmat4()).collect();
        let frame = match how {
            Normalization::FirstCamera => c2ws.first().copied().unwrap_or(DMat4::IDENTITY),
            Normalization::MeanCamera => mean_pose(&c2ws),
        };
        let frame = if frame.is_finite() { frame } else { DMat4::IDENTITY };
        let inv = frame.inverse();
        let max_t = c2ws.iter().map(|m| (inv * *m).w_axis.truncate().abs().max_element()).fold(0.0f64, f64::max);
        let scale = if max_t > 1e-12 { max_t } else { 1.0 };
        Self { frame, scale }
    }

    /// A camera of the original world in the normalised frame.
    pub fn camera_to_normalized(&self, cam: &Camera) -> Camera {
        let mut c2w = self.frame.inverse() * cam.c2w().as_dmat4();
        c2w.w_axis = (c2w.w_axis.truncate() / self.scale).extend(1.0);
        Camera::new(cam.width, cam.height, cam.intrinsics, c2w.inverse().as_mat4())
    }

    /// A point of the original world in the normalised frame.
    pub fn point_to_normalized(&self, p: DVec3) -> DVec3 {
        self.frame.inverse().transform_point3(p) / self.scale
    }

    /// A point of the normalised frame in the original world.
    pub fn point_to_original(&self, p: DVec3) -> DVec3 {
        self.frame.transform_point3(p * self.scale)
    }

    /// Gaussians of the normalised frame in the original world: centres mapped,
    /// scales multiplied by `scale`, rotations and SH rotated by the frame.
    pub fn gaussians_to_original(&self, set: &GaussianSet) -> GaussianSet {
        let rot = DMat3::from_mat4(self.frame);
        let similarity = Similarity {
            rotation: DQuat::from_mat3(&rot).normalize(),
            scale: self.scale,
            translation: self.frame.w_axis.truncate(),
        };
        similarity.apply(set)
    }

    /// Gaussians of the original world in the normalised frame (the inverse of `gaussians_to_original`).
    pub fn gaussians_to_normalized(&self, set: &GaussianSet) -> GaussianSet {
        let inv = DQuat::from_mat3(&DMat3::from_mat4(self.frame)).normalize().inverse();
        let similarity = Similarity {
            rotation: inv,
            scale: 1.0 / self.scale,
            translation: -(inv * self.frame.w_axis.truncate()) / self.scale,
        };
        similarity.apply(set)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Mat4, Vec3};

    fn cams() -> Vec<Camera> {
        (0..5)
            .map(|i| {
                let a = i as f32 * 0.7;
                Camera::look_at(
                    32,
                    24,
                    0.8,
                    Vec3::new(3.0 * a.cos() + 1.0, 2.0, 3.0 * a.sin() - 4.0),
                    Vec3::new(1.0, 0.0, -4.0),
                    Vec3::NEG_Y,
                )
            })
            .collect()
    }

    #[test]
    fn normalised_translations_peak_at_one_and_invert_exactly() {
        for how in [Normalization::FirstCamera, Normalization::MeanCamera] {
            let cams = cams();
            let t = SceneTransform::fit(&cams, how);
            let normed: Vec<Camera> = cams.iter().map(|c| t.camera_to_normalized(c)).collect();
            let max_t = normed.iter().map(|c| c.center().abs().max_element()).fold(0.0f32, f32::max);
            assert!((max_t - 1.0).abs() < 1e-5, "{how:?}: {max_t}");
            if how == Normalization::FirstCamera {
                assert!(normed[0].w2c.abs_diff_eq(Mat4::IDENTITY, 1e-5));
            }
            // A point seen by camera 2 projects identically after normalising both.
            let p = Vec3::new(1.2, 0.3, -4.5);
            let pn = t.frame.inverse().transform_point3(p.as_dvec3()) / t.scale;
            let a = cams[2].to_camera(p);
            let b = normed[2].to_camera(pn.as_vec3()) * t.scale as f32;
            assert!((a - b).length() < 1e-4, "{a} {b}");
            assert!((t.point_to_original(pn) - p.as_dvec3()).length() < 1e-9);
        }
    }

    #[test]
    fn gaussians_round_trip_through_the_normalised_frame() {
        let t = SceneTransform::fit(&cams(), Normalization::MeanCamera);
        let set = ttt_scene::demo::demo_scene(30);
        let back = t.gaussians_to_original(&t.gaussians_to_normalized(&set));
        for i in 0..set.len() {
            for k in 0..3 {
                assert!((back.means[i][k] - set.means[i][k]).abs() < 1e-4);
                assert!((back.log_scales[i][k] - set.log_scales[i][k]).abs() < 1e-5);
            }
        }
        let p = DVec3::new(0.4, -1.0, 2.0);
        let one = GaussianSet { means: vec![p.as_vec3().to_array()], ..set.clone() };
        let n = t.gaussians_to_normalized(&GaussianSet {
            log_scales: vec![[0.0; 3]],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]],
            opacity_logits: vec![0.0],
            sh: one.sh[..one.coeffs_per_channel()].to_vec(),
            ..one
        });
        assert!((DVec3::from(n.means[0].map(|v| v as f64)) - t.point_to_normalized(p)).length() < 1e-5);
    }

    #[test]
    fn mean_pose_of_identical_cameras_is_that_camera() {
        let c = cams()[1].c2w().as_dmat4();
        let m = mean_pose(&[c, c, c]);
        assert!(m.abs_diff_eq(c, 1e-5));
    }
}
