//! The viewer camera: orbit, pan, zoom and fly around a target point.

use glam::Vec3;
use ttt_scene::{Camera, GaussianSet};

/// Which world axis points up on screen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpAxis {
    /// -y: the OpenCV convention of COLMAP and tttLRM scenes (y points down).
    NegY,
    PosY,
    PosZ,
    NegZ,
}

impl UpAxis {
    /// All choices, for a combo box.
    pub const ALL: [UpAxis; 4] = [UpAxis::NegY, UpAxis::PosY, UpAxis::PosZ, UpAxis::NegZ];

    /// The up vector.
    pub fn vector(self) -> Vec3 {
        match self {
            UpAxis::NegY => Vec3::NEG_Y,
            UpAxis::PosY => Vec3::Y,
            UpAxis::PosZ => Vec3::Z,
            UpAxis::NegZ => Vec3::NEG_Z,
        }
    }

    /// A short label.
    pub fn label(self) -> &'static str {
        match self {
            UpAxis::NegY => "-Y (OpenCV)",
            UpAxis::PosY => "+Y (OpenGL)",
            UpAxis::PosZ => "+Z",
            UpAxis::NegZ => "-Z",
        }
    }
}

/// The viewer's vertical field of view, degrees.
const DEFAULT_FOV_Y: f32 = 50.0;

/// An orbit camera: a target, a distance and two angles around the up axis.
#[derive(Clone, Debug, PartialEq)]
pub struct OrbitCamera {
    pub target: Vec3,
    pub distance: f32,
    /// Angle around the up axis, radians.
    pub yaw: f32,
    /// Elevation above the horizontal plane, radians.
    pub pitch: f32,
    /// Vertical field of view, radians.
    pub fov_y: f32,
    pub up: UpAxis,
    /// The view `reset` returns to.
    home: (Vec3, f32, f32, f32),
}

impl Default for OrbitCamera {
    fn default() -> Self {
        Self::new(Vec3::ZERO, 5.0)
    }
}

impl OrbitCamera {
    /// A camera looking at `target` from `distance`, slightly from above.
    pub fn new(target: Vec3, distance: f32) -> Self {
        let (yaw, pitch) = (0.6, 0.35);
        Self {
            target,
            distance,
            yaw,
            pitch,
            fov_y: DEFAULT_FOV_Y.to_radians(),
            up: UpAxis::NegY,
            home: (target, distance, yaw, pitch),
        }
    }

    /// Frames a scene: target its centroid, back off to see most of it.
    pub fn framing(set: &GaussianSet, up: UpAxis) -> Self {
        let n = set.len().max(1) as f32;
        let finite = set.means.iter().filter(|m| m.iter().all(|v| v.is_finite()));
        let centre = finite.clone().fold(Vec3::ZERO, |a, m| a + Vec3::from(*m)) / n;
        // RMS spread is robust to a few far-away floaters, unlike the bounding box.
        let rms = (finite.fold(0.0, |a, m| a + (Vec3::from(*m) - centre).length_squared()) / n).sqrt();
        let mut cam = Self::new(centre, 1.6 * rms.max(0.05) / (0.5 * DEFAULT_FOV_Y.to_radians()).tan());
        cam.up = up;
        cam
    }

    /// Frames a set of cameras: targets the point their optical axes pass closest
    /// to (least squares), from a little farther out than the farthest camera,
    /// so the cameras and what they look at are in view. `None` for no cameras.
    pub fn framing_cameras(cameras: &[Camera], up: UpAxis) -> Option<Self> {
        let first = cameras.first()?;
        // Sum over axes of (I - d d^T) x = sum (I - d d^T) c: the closest point to all lines.
        let (mut a, mut b) = (glam::Mat3::ZERO, Vec3::ZERO);
        for cam in cameras {
            let d = cam.c2w().transform_vector3(Vec3::Z).normalize();
            let p = glam::Mat3::IDENTITY - glam::Mat3::from_cols(d * d.x, d * d.y, d * d.z);
            a += p;
            b += p * cam.center();
        }
        let centroid = cameras.iter().map(Camera::center).sum::<Vec3>() / cameras.len() as f32;
        // Parallel axes (a forward-moving capture) leave the system singular: look ahead of the centroid.
        let target = if a.determinant().abs() > 1e-4 {
            a.inverse() * b
        } else {
            centroid + first.c2w().transform_vector3(Vec3::Z).normalize()
        };
        let reach = cameras.iter().map(|c| (c.center() - target).length()).fold(0.0f32, f32::max).max(1e-3);
        // Look from behind the first camera, along its axis, as its picture shows the scene.
        let mut cam = Self::new(target, 1.6 * reach);
        cam.up = up;
        let back = -first.c2w().transform_vector3(Vec3::Z).normalize();
        let (e1, up_v, e2) = cam.basis();
        cam.pitch = back.dot(up_v).clamp(-1.0, 1.0).asin().clamp(-1.55, 1.55);
        cam.yaw = back.dot(e2).atan2(back.dot(e1));
        cam.home = (cam.target, cam.distance, cam.yaw, cam.pitch);
        Some(cam)
    }

    /// Back to the view this camera was created with.
    pub fn reset(&mut self) {
        (self.target, self.distance, self.yaw, self.pitch) = self.home;
        self.fov_y = DEFAULT_FOV_Y.to_radians();
    }

    /// Orthonormal basis (right, up, back) with `up` the chosen world up.
    fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let up = self.up.vector();
        let any = if up.x.abs() < 0.9 { Vec3::X } else { Vec3::Y };
        let e1 = up.cross(any).normalize();
        let e2 = up.cross(e1);
        (e1, up, e2)
    }

    /// Unit vector from the target towards the eye.
    fn offset_dir(&self) -> Vec3 {
        let (e1, up, e2) = self.basis();
        (e1 * self.yaw.cos() + e2 * self.yaw.sin()) * self.pitch.cos() + up * self.pitch.sin()
    }

    /// The eye position.
    pub fn eye(&self) -> Vec3 {
        self.target + self.offset_dir() * self.distance
    }

    /// Looks through `camera`: its centre, viewing direction and vertical field
    /// of view, orbiting a target `distance` ahead. An orbit camera has no roll,
    /// so a camera rolled about its axis is matched up to that roll.
    pub fn snap_to(&mut self, camera: &Camera, distance: f32) {
        let eye = camera.center();
        let forward = (camera.c2w().transform_vector3(Vec3::Z)).normalize();
        let (e1, up, e2) = self.basis();
        let back = -forward;
        self.pitch = back.dot(up).clamp(-1.0, 1.0).asin().clamp(-1.55, 1.55);
        self.yaw = back.dot(e2).atan2(back.dot(e1));
        self.distance = distance.max(1e-3);
        self.target = eye + forward * self.distance;
        self.fov_y = 2.0 * (0.5 * camera.height as f32 / camera.intrinsics.fy).atan();
    }

    /// Rotates around the target by pixel deltas.
    pub fn orbit(&mut self, dx: f32, dy: f32) {
        self.yaw -= dx * 0.008;
        self.pitch = (self.pitch + dy * 0.008).clamp(-1.55, 1.55);
    }

    /// Moves target and eye in the image plane by pixel deltas (`height` = viewport pixels).
    pub fn pan(&mut self, dx: f32, dy: f32, height: f32) {
        let world_per_px = 2.0 * self.distance * (0.5 * self.fov_y).tan() / height.max(1.0);
        let fwd = -self.offset_dir();
        let right = fwd.cross(self.up.vector()).normalize();
        let up = right.cross(fwd);
        self.target += (-right * dx + up * dy) * world_per_px;
    }

    /// Zooms by a scroll amount (positive = closer).
    pub fn zoom(&mut self, scroll: f32) {
        self.distance = (self.distance * (-scroll * 0.002).exp()).clamp(1e-3, 1e6);
    }

    /// Flies: moves eye and target together, `forward`/`right`/`up` in -1..=1, for `dt` seconds.
    pub fn fly(&mut self, forward: f32, right: f32, up: f32, dt: f32) {
        let fwd = -self.offset_dir();
        let r = fwd.cross(self.up.vector()).normalize();
        let speed = self.distance.max(0.1) * dt;
        self.target += (fwd * forward + r * right + self.up.vector() * up) * speed;
    }

    /// The pinhole camera for a viewport of `width` x `height` pixels.
    pub fn camera(&self, width: u32, height: u32) -> Camera {
        Camera::look_at(width.max(1), height.max(1), self.fov_y, self.eye(), self.target, self.up.vector())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_stays_centred_while_orbiting() {
        let mut cam = OrbitCamera::new(Vec3::new(1.0, 2.0, 3.0), 4.0);
        for _ in 0..5 {
            cam.orbit(37.0, -12.0);
            let c = cam.camera(100, 80);
            let p = c.to_camera(cam.target);
            assert!(p.x.abs() < 1e-4 && p.y.abs() < 1e-4 && (p.z - 4.0).abs() < 1e-4);
        }
    }

    #[test]
    fn reset_restores_home_and_zoom_changes_distance() {
        let mut cam = OrbitCamera::new(Vec3::ZERO, 4.0);
        cam.orbit(100.0, 50.0);
        cam.pan(10.0, 5.0, 100.0);
        cam.zoom(120.0);
        assert!(cam.distance < 4.0);
        cam.reset();
        assert_eq!(cam, OrbitCamera::new(Vec3::ZERO, 4.0));
    }

    #[test]
    fn snapping_looks_through_the_camera() {
        let target = Camera::look_at(96, 64, 0.8, Vec3::new(2.0, -1.0, -3.0), Vec3::new(0.2, 0.1, 0.0), Vec3::NEG_Y);
        let mut cam = OrbitCamera::new(Vec3::ZERO, 4.0);
        cam.snap_to(&target, 2.5);
        let got = cam.camera(96, 64);
        assert!((got.center() - target.center()).length() < 1e-4, "{:?}", got.center());
        assert!((got.intrinsics.fy - target.intrinsics.fy).abs() < 1e-3);
        // Same picture: points project to the same pixels.
        for p in [Vec3::new(0.2, 0.1, 0.0), Vec3::new(0.5, -0.3, 0.4)] {
            let (a, b) = (got.to_camera(p), target.to_camera(p));
            assert!((a / a.z - b / b.z).length() < 1e-4, "{a} vs {b}");
        }
    }

    #[test]
    fn framing_cameras_targets_where_they_look() {
        let target = Vec3::new(0.5, -0.2, 1.0);
        let cams: Vec<Camera> = (0..6)
            .map(|i| {
                let a = i as f32;
                Camera::look_at(
                    32,
                    24,
                    0.8,
                    target + Vec3::new(2.0 * a.cos(), -0.5, 2.0 * a.sin()),
                    target,
                    Vec3::NEG_Y,
                )
            })
            .collect();
        let framed = OrbitCamera::framing_cameras(&cams, UpAxis::NegY).unwrap();
        assert!((framed.target - target).length() < 1e-3, "{}", framed.target);
        assert!(framed.distance > 2.0);
        assert!(OrbitCamera::framing_cameras(&[], UpAxis::NegY).is_none());
    }

    #[test]
    fn up_is_up_on_screen() {
        for up in UpAxis::ALL {
            let mut cam = OrbitCamera::new(Vec3::ZERO, 4.0);
            cam.up = up;
            let c = cam.camera(100, 80);
            // A point above the target projects above the image centre (smaller y).
            let p = c.to_camera(up.vector() * 0.5);
            assert!(p.y < 0.0, "{up:?}");
        }
    }
}
