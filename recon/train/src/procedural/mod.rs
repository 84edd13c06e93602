//! Procedural multi-view training scenes with exact cameras, deterministic
//! from a seed. Surfaces are sampled as flat Gaussians with baked lighting;
//! the caller renders them with the project's rasterizer (this crate does not
//! draw). Two families:
//!
//! - the classic scenes (`classic`): primitives on a ground disc seen by an
//!   orbiting camera, and rooms walked forward, Lambert light; the bundled
//!   model's data and its seed-77 test set;
//! - the capture-like scenes (`captures`): the four kinds of capture users
//!   bring (an object on a turntable ring, a forward-facing capture of a table
//!   and what is on it, an object on a desk in a room orbited, a room walked
//!   through), with superquadrics, unions,
//!   thin structures and terrain (`shapes`), noise and cell textures at many
//!   frequencies (`texture`), shadows and a specular term (`shading`),
//!   backdrops, and random intrinsics and image sizes.

mod captures;
mod classic;
mod shading;
mod shapes;
mod texture;
mod things;

use ttt_scene::camera::Camera;
use ttt_scene::demo::SplitMix64;
use ttt_scene::gaussians::GaussianSet;

/// The kinds of scenes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneKind {
    /// Classic: primitives on a ground disc, an orbit around them.
    Objects,
    /// Classic: a textured room, a camera moving forward.
    Room,
    /// An object (or a few) on a turntable ring, on white or on a ground.
    Turntable,
    /// A phone-style forward-facing capture: a table, what stands on it and a backdrop.
    ForwardFacing,
    /// A furnished room walked through, the camera turning as it goes.
    Walkthrough,
    /// An object on a desk in a furnished room, orbited at one height.
    Tabletop,
}

impl SceneKind {
    /// The name the model card and the CLI use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Objects => "objects",
            Self::Room => "rooms",
            Self::Turntable => "turntable",
            Self::ForwardFacing => "forward-facing",
            Self::Walkthrough => "walkthrough",
            Self::Tabletop => "tabletop",
        }
    }

    /// Whether the classic generator makes this kind.
    pub fn is_classic(self) -> bool {
        matches!(self, Self::Objects | Self::Room)
    }
}

/// Which scenes a sequence of procedural scenes cycles through.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProceduralSet {
    /// The classic scenes: two objects scenes, then a room.
    #[default]
    Classic,
    /// The capture-like scenes: turntable, forward-facing, tabletop, walkthrough in turn.
    Captures,
    /// Both, three classic scenes in eight: objects, turntable, tabletop, objects,
    /// forward-facing, room, tabletop, walkthrough.
    Mixed,
}

impl ProceduralSet {
    /// The kind of scene `index` of the sequence.
    pub fn kind(self, index: u64) -> SceneKind {
        use SceneKind::*;
        match self {
            Self::Classic => [Objects, Objects, Room][(index % 3) as usize],
            Self::Captures => [Turntable, ForwardFacing, Tabletop, Walkthrough][(index % 4) as usize],
            Self::Mixed => [Objects, Turntable, Tabletop, Objects, ForwardFacing, Room, Tabletop, Walkthrough]
                [(index % 8) as usize],
        }
    }

    /// The kinds the set draws, in order of first appearance.
    pub fn kinds(self) -> &'static [SceneKind] {
        use SceneKind::*;
        match self {
            Self::Classic => &[Objects, Room],
            Self::Captures => &[Turntable, ForwardFacing, Tabletop, Walkthrough],
            Self::Mixed => &[Objects, Turntable, Tabletop, ForwardFacing, Room, Walkthrough],
        }
    }

    /// The name the CLI and the model card use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Classic => "classic",
            Self::Captures => "captures",
            Self::Mixed => "mixed",
        }
    }
}

/// A generated scene: Gaussians and the cameras of its views (OpenCV axes).
#[derive(Clone, Debug)]
pub struct ProceduralScene {
    pub kind: SceneKind,
    pub gaussians: GaussianSet,
    /// The views' cameras. The classic kinds' are of the size asked for; the capture-like
    /// kinds' have their own image size and intrinsics (`crate::data` resamples them).
    pub cameras: Vec<Camera>,
    /// The scene's own background colour (the rooms': black). `crate::data` renders every
    /// view on white whatever it is, as the model renders its Gaussians.
    pub background: [f32; 3],
}

pub(crate) struct Rng(SplitMix64);

impl Rng {
    fn f(&mut self) -> f32 {
        (self.0.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f()
    }
    fn pick(&mut self, n: usize) -> usize {
        (self.0.next_u64() % n as u64) as usize
    }
    fn color(&mut self) -> glam::Vec3 {
        glam::Vec3::new(self.range(0.05, 0.95), self.range(0.05, 0.95), self.range(0.05, 0.95))
    }
}

/// Generates scene `seed` of `kind` with `views` cameras for images of `width` x `height`
/// (the capture-like kinds draw their own size around it). World up is -y (OpenCV
/// convention: the camera's image y points down).
pub fn generate(seed: u64, kind: SceneKind, views: usize, width: u32, height: u32) -> ProceduralScene {
    let r = Rng(SplitMix64::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5DEE_CE66));
    if kind.is_classic() {
        classic::generate(r, kind, views, width, height)
    } else {
        captures::generate(r, kind, views, width, height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    /// Share of `scene`'s Gaussians in front of `cam` and inside its image (with a margin).
    fn visible_share(scene: &ProceduralScene, cam: &Camera) -> f64 {
        let (w, h) = (cam.width as f32, cam.height as f32);
        let seen = scene
            .gaussians
            .means
            .iter()
            .filter(|m| {
                let p = cam.to_camera(Vec3::from(**m));
                let k = cam.intrinsics;
                p.z > 0.05
                    && (k.fx * p.x / p.z + k.cx - 0.5 * w).abs() < w
                    && (k.fy * p.y / p.z + k.cy - 0.5 * h).abs() < h
            })
            .count();
        seen as f64 / scene.gaussians.len() as f64
    }

    #[test]
    fn scenes_are_deterministic_and_seen_by_their_cameras() {
        for kind in [SceneKind::Objects, SceneKind::Room] {
            let a = generate(3, kind, 8, 48, 32);
            let b = generate(3, kind, 8, 48, 32);
            assert_eq!(a.gaussians, b.gaussians);
            assert_eq!(a.cameras, b.cameras);
            assert_ne!(generate(4, kind, 8, 48, 32).gaussians, a.gaussians);
            a.gaussians.validate().unwrap();
            assert!(a.gaussians.len() > 2000, "{kind:?}: {}", a.gaussians.len());
            for cam in &a.cameras {
                let share = visible_share(&a, cam);
                assert!(share > 0.1, "{kind:?}: a camera sees {:.1}% of the scene", 100.0 * share);
            }
        }
    }

    /// A fingerprint of a scene: weighted sums of its means and colours, its size, and its cameras.
    fn fingerprint(s: &ProceduralScene) -> (usize, f64, f64) {
        let g = &s.gaussians;
        let f = g
            .means
            .iter()
            .enumerate()
            .map(|(i, m)| (i % 7 + 1) as f64 * (m[0] as f64 + 2.0 * m[1] as f64 + 3.0 * m[2] as f64))
            .sum::<f64>()
            + g.sh
                .iter()
                .enumerate()
                .map(|(i, c)| (i % 5 + 1) as f64 * (c[0] as f64 - c[1] as f64 + 0.5 * c[2] as f64))
                .sum::<f64>();
        let c = s.cameras.iter().map(|c| c.center().x as f64 + c.intrinsics.fx as f64).sum();
        (g.len(), f, c)
    }

    #[test]
    fn the_classic_scenes_are_those_the_bundled_model_was_trained_and_scored_on() {
        // Pinned from the generator before the capture-like kinds were added (one file then):
        // the classic kinds must keep every draw, or the seed-77 test set and resumed runs change.
        let pinned = [
            (SceneKind::Objects, 3, (5218, -12818.570161641452, 860.0409338027239)),
            (SceneKind::Objects, 77_000_003, (4896, -2106.915951183466, 688.9340072274208)),
            (SceneKind::Room, 3, (9440, -64231.80300969776, 861.7053932512063)),
            (SceneKind::Room, 77_000_003, (13640, -112150.43185241148, 705.3373347525485)),
        ];
        for (kind, seed, want) in pinned {
            assert_eq!(fingerprint(&generate(seed, kind, 12, 96, 64)), want, "{kind:?} seed {seed}");
        }
    }

    #[test]
    fn capture_like_scenes_are_deterministic_varied_and_seen_by_their_cameras() {
        for kind in [SceneKind::Turntable, SceneKind::ForwardFacing, SceneKind::Tabletop, SceneKind::Walkthrough] {
            let mut sizes = std::collections::BTreeSet::new();
            let mut focals = std::collections::BTreeSet::new();
            for seed in 0..6 {
                let a = generate(seed, kind, 10, 96, 64);
                assert_eq!(a.kind, kind);
                let b = generate(seed, kind, 10, 96, 64);
                assert_eq!(a.gaussians, b.gaussians, "{kind:?} is deterministic");
                assert_eq!(a.cameras, b.cameras);
                a.gaussians.validate().unwrap();
                assert_eq!(a.cameras.len(), 10);
                // A small thing alone on white has a few hundred.
                assert!(a.gaussians.len() > 300 && a.gaussians.len() < 150_000, "{kind:?}: {}", a.gaussians.len());
                for cam in &a.cameras {
                    let share = visible_share(&a, cam);
                    assert!(share > 0.05, "{kind:?} seed {seed}: a camera sees {:.1}% of the scene", 100.0 * share);
                    // At or above the asked size (the data resamples down), no wilder than 2:1.
                    assert!(cam.width >= 96 && cam.height >= 64, "{}x{}", cam.width, cam.height);
                    assert!((cam.width as f32 / cam.height as f32) < 2.0);
                }
                sizes.insert((a.cameras[0].width, a.cameras[0].height));
                focals.insert((a.cameras[0].intrinsics.fy / a.cameras[0].height as f32 * 1000.0) as i32);
            }
            assert!(sizes.len() >= 3, "{kind:?}: image sizes {sizes:?}");
            assert!(focals.len() >= 4, "{kind:?}: focal lengths {focals:?}");
        }
    }

    #[test]
    fn sets_cycle_through_their_kinds() {
        for set in [ProceduralSet::Classic, ProceduralSet::Captures, ProceduralSet::Mixed] {
            let seen: Vec<SceneKind> = (0..12).map(|i| set.kind(i)).collect();
            for k in set.kinds() {
                assert!(seen.contains(k), "{set:?} never draws {k:?}");
            }
            assert!(seen.iter().all(|k| set.kinds().contains(k)));
        }
        assert_eq!(ProceduralSet::Classic.kind(2), SceneKind::Room);
        assert_eq!(ProceduralSet::Classic.kind(4), SceneKind::Objects);
        let mixed: Vec<bool> = (0..8).map(|i| ProceduralSet::Mixed.kind(i).is_classic()).collect();
        assert_eq!(mixed.iter().filter(|c| **c).count(), 3, "three classic in eight");
        let tabletops = (0..8).filter(|i| ProceduralSet::Mixed.kind(*i) == SceneKind::Tabletop).count();
        assert_eq!(tabletops, 2, "the tabletop, the kind nearest the real captures, twice in eight");
    }
}
