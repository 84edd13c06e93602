//! Moving a Gaussian set by a similarity (rotation, uniform scale, translation):
//! centres mapped, log-scales shifted by ln(scale), rotations and SH turned with it.

use glam::{DMat3, DQuat, DVec3};

use crate::gaussians::GaussianSet;

/// `x -> rotation * (scale * x) + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub rotation: DQuat,
    pub scale: f64,
    pub translation: DVec3,
}

impl Similarity {
    /// The identity.
    pub const IDENTITY: Similarity = Similarity { rotation: DQuat::IDENTITY, scale: 1.0, translation: DVec3::ZERO };

    /// A pure rotation.
    pub fn rotation(rotation: DQuat) -> Self {
        Self { rotation, ..Self::IDENTITY }
    }

    /// `self` after `other`: x -> self(other(x)).
    pub fn after(&self, other: &Similarity) -> Similarity {
        Similarity {
            rotation: (self.rotation * other.rotation).normalize(),
            scale: self.scale * other.scale,
            translation: self.apply_point(other.translation),
        }
    }

    /// Maps a point.
    pub fn apply_point(&self, p: DVec3) -> DVec3 {
        self.rotation * (p * self.scale) + self.translation
    }

    /// The set moved by this similarity.
    pub fn apply(&self, set: &GaussianSet) -> GaussianSet {
        let q = self.rotation.normalize();
        let ln_s = self.scale.ln() as f32;
        let mut out = set.clone();
        for m in &mut out.means {
            *m = self.apply_point(DVec3::new(m[0] as f64, m[1] as f64, m[2] as f64)).as_vec3().to_array();
        }
        for s in &mut out.log_scales {
            *s = s.map(|v| v + ln_s);
        }
        for r in &mut out.rotations {
            // Stored (w, x, y, z), raw: rotate without normalising (keeps the norm).
            let g = q * DQuat::from_xyzw(r[1] as f64, r[2] as f64, r[3] as f64, r[0] as f64);
            *r = [g.w as f32, g.x as f32, g.y as f32, g.z as f32];
        }
        crate::sh_rotation::rotate_sh(&mut out.sh, out.sh_degree, DMat3::from_quat(q).as_mat3());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_half_turn_and_back_is_the_identity_and_composition_matches() {
        let set = crate::demo::demo_scene(40);
        let half = Similarity::rotation(DQuat::from_rotation_z(std::f64::consts::PI));
        let back = half.apply(&half.apply(&set));
        for (a, b) in set.means.iter().zip(&back.means) {
            assert!((0..3).all(|i| (a[i] - b[i]).abs() < 1e-5), "{a:?} {b:?}");
        }
        for (a, b) in set.sh.iter().zip(&back.sh) {
            assert!((0..3).all(|i| (a[i] - b[i]).abs() < 1e-5), "{a:?} {b:?}");
        }
        let s =
            Similarity { rotation: DQuat::from_rotation_y(0.3), scale: 2.0, translation: DVec3::new(1.0, 2.0, 3.0) };
        let t =
            Similarity { rotation: DQuat::from_rotation_x(-0.7), scale: 0.5, translation: DVec3::new(0.0, -1.0, 0.5) };
        let p = DVec3::new(0.2, -0.4, 1.1);
        assert!((s.after(&t).apply_point(p) - s.apply_point(t.apply_point(p))).length() < 1e-12);
        let moved = s.apply(&set);
        assert!((moved.log_scales[0][0] - set.log_scales[0][0] - 2f32.ln()).abs() < 1e-6);
    }
}
