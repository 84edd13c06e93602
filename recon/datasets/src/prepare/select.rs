//! Which frames are held out, which are inputs, which carry virtual views.
//!
//! Held-out test views: every 8th frame (0, 8, 16, ...) unless the dataset
//! declares a test split. Input views: k-means over camera centre and forward
//! axis of the remaining frames, one frame per cluster (the nearest to its
//! centroid), with a fixed seed so a run is repeatable.

use crate::{DatasetFrame, Split};

/// Every 8th frame, or the declared test split when there is one.
pub fn test_indices(frames: &[DatasetFrame]) -> Vec<usize> {
    let declared: Vec<usize> = (0..frames.len()).filter(|&i| frames[i].split == Some(Split::Test)).collect();
    if !declared.is_empty() {
        return declared;
    }
    (0..frames.len()).step_by(8).collect()
}

pub use ttt_scene::pose_selection::{kmeans_select, pose_features};

#[cfg(test)]
mod tests {
    use super::*;
    use ttt_scene::camera::Camera;

    #[test]
    fn every_eighth_frame_is_held_out() {
        let f = DatasetFrame {
            image_path: "a".into(),
            camera: Camera::look_at(4, 4, 1.0, glam::Vec3::Z, glam::Vec3::ZERO, glam::Vec3::NEG_Y),
            distortion: None,
            split: None,
        };
        let frames = vec![f; 23];
        assert_eq!(test_indices(&frames), vec![0, 8, 16]);
    }

    #[test]
    fn kmeans_spreads_picks_around_an_orbit_and_is_repeatable() {
        // 24 cameras on a circle: 4 picks should land about a quarter turn apart.
        let cams: Vec<Camera> = (0..24)
            .map(|i| {
                let a = i as f32 / 24.0 * std::f32::consts::TAU;
                Camera::look_at(
                    8,
                    8,
                    1.0,
                    glam::Vec3::new(4.0 * a.cos(), 0.0, 4.0 * a.sin()),
                    glam::Vec3::ZERO,
                    glam::Vec3::NEG_Y,
                )
            })
            .collect();
        let f = pose_features(&cams);
        let a = kmeans_select(&f, 4, 7);
        assert_eq!(a, kmeans_select(&f, 4, 7));
        assert_eq!(a.len(), 4);
        let mut gaps: Vec<usize> = a.windows(2).map(|w| w[1] - w[0]).collect();
        gaps.push(a[0] + 24 - a[3]);
        assert!(gaps.iter().all(|&g| (4..=8).contains(&g)), "{a:?}");
        assert_eq!(kmeans_select(&f, 30, 7).len(), 24);
    }
}
