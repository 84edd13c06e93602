//! The capture-like scenes: the four kinds of capture users bring.
//!
//! - `Turntable`: one to three things on a ring of cameras at one elevation, on
//!   white (as rendered object sets are), on a ground disc, or on terrain.
//! - `ForwardFacing`: things on a table (or terrain) before a backdrop wall,
//!   seen from a small spiral of handheld positions all facing it.
//! - `Tabletop`: an object on a desk in a furnished room, orbited at one height
//!   (a full circle or an arc), often on a sheet of paper.
//! - `Walkthrough`: a furnished room, the camera walking its length and turning.
//!
//! Things are spheres, boxes, cylinders, superquadrics, unions of those, and
//! thin structures (poles, wire frames, tables on legs); some are glossy. Every
//! scene draws its own image size (aspect 1:1 to 16:9, a tenth portrait, 1 to
//! 1.6 times the asked size) and lens (field of view, principal point).

use glam::{Quat, Vec3};

use ttt_scene::camera::Camera;

use super::shading::{Emitter, Lighting, Material};
use super::shapes::{Surfels, Terrain};
use super::texture::Texture;
use super::things::{exponent, thin, union};
use super::{ProceduralScene, Rng, SceneKind};

/// World up (OpenCV: image y points down).
pub(super) const UP: Vec3 = Vec3::NEG_Y;

/// Surfel density of things, per unit length (the classic scenes' too).
pub(super) const THING_DENSITY: f32 = 28.0;

/// The image size and lens shared by a scene's views.
struct Lens {
    width: u32,
    height: u32,
    /// Vertical field of view, radians.
    fov_y: f32,
    /// Half-tangent of the field of view of the short side once resized and cropped to the
    /// asked size (the crop narrows the view of a squarer or a portrait image).
    short_tan: f32,
    /// Principal point offset as a share of the width and of the height.
    offset: (f32, f32),
}

impl Lens {
    /// A random size at least `width` x `height`, and a field of view of the short side in `fov`.
    fn random(r: &mut Rng, width: u32, height: u32, fov: (f32, f32)) -> Self {
        let mut aspect = [1.0, 4.0 / 3.0, 1.5, 16.0 / 9.0][r.pick(4)];
        if r.pick(10) == 0 {
            aspect = 1.0 / aspect;
        }
        let scale = r.range(1.0, 1.6);
        // The height that makes both sides at least the asked ones, then scaled.
        let base = (height as f32).max(width as f32 / aspect);
        let h = (scale * base).ceil();
        let w = (h * aspect).ceil();
        let short_fov = r.range(fov.0, fov.1);
        let fov_y = if h <= w { short_fov } else { 2.0 * ((0.5 * short_fov).tan() * h / w).atan() };
        let offset = (r.range(-0.03, 0.03), r.range(-0.03, 0.03));
        // After `CropPlan::cover` to the asked aspect: the height is cut when this image is the squarer.
        let target = width as f32 / height as f32;
        let tan_y = (0.5 * fov_y).tan() * (w / h / target).min(1.0);
        let short_tan = tan_y.min(tan_y * target);
        Self { width: w as u32, height: h as u32, fov_y, short_tan, offset }
    }

    fn camera(&self, eye: Vec3, target: Vec3) -> Camera {
        let mut cam = Camera::look_at(self.width, self.height, self.fov_y, eye, target, UP);
        cam.intrinsics.cx += self.offset.0 * self.width as f32;
        cam.intrinsics.cy += self.offset.1 * self.height as f32;
        cam
    }
}

/// A scene being built: its surfels and their materials.
#[derive(Default)]
struct Builder {
    surfels: Surfels,
    materials: Vec<Material>,
}

impl Builder {
    /// Makes `m` the material of the surfels added from now on.
    fn use_material(&mut self, m: Material) {
        self.surfels.material = self.materials.len();
        self.materials.push(m);
    }

    /// A random material: matte six times in ten, else glossy.
    fn random_material(&mut self, r: &mut Rng) {
        let m = if r.pick(10) < 6 {
            Material::MATTE
        } else {
            Material { specular: r.range(0.15, 0.6), shininess: r.range(4.0, 20.0) }
        };
        self.use_material(m);
    }

    /// The shell of a room `w` wide (x), `d` deep (z) and `h` high, centred on the origin, its
    /// floor at y = 0 (sometimes glossy), every face facing in; `density` samples per unit.
    fn room(&mut self, r: &mut Rng, w: f32, d: f32, h: f32, density: f32) {
        let (floor, wall, ceiling) = (
            Texture::random_rich(r, (0.3, 4.0)),
            Texture::random_rich(r, (0.3, 4.0)),
            Texture::random_rich(r, (0.3, 2.0)),
        );
        let o = Vec3::new(-w / 2.0, 0.0, -d / 2.0);
        let (x, y, z) = (Vec3::X * w, UP * h, Vec3::Z * d);
        if r.pick(3) == 0 {
            self.use_material(Material { specular: r.range(0.1, 0.3), shininess: r.range(4.0, 12.0) });
        } else {
            self.use_material(Material::MATTE);
        }
        let s = &mut self.surfels;
        s.quad(o, x, z, floor, density); // floor faces up (-y)
        self.use_material(Material::MATTE);
        let s = &mut self.surfels;
        s.quad(o + y, z, x, ceiling, density);
        s.quad(o, y, z, wall, density);
        s.quad(o + x, z, y, wall, density);
        s.quad(o + z, y, x, wall, density);
        s.quad(o, x, y, wall, density);
    }

    /// One thing standing at `at` (its base), `scale` times the usual size: returns its height.
    fn thing(&mut self, r: &mut Rng, at: Vec3, scale: f32) -> f32 {
        self.random_material(r);
        let tex = Texture::random_rich(r, (1.5, 14.0));
        let d = THING_DENSITY;
        let s = &mut self.surfels;
        match r.pick(6) {
            0 => {
                let rad = scale * r.range(0.15, 0.4);
                s.sphere(at + UP * rad, rad, tex, d);
                2.0 * rad
            }
            1 => {
                let half = scale * Vec3::new(r.range(0.1, 0.35), r.range(0.1, 0.4), r.range(0.1, 0.35));
                s.cuboid(at + UP * half.y, half, tex, d);
                2.0 * half.y
            }
            2 => {
                let h = scale * r.range(0.3, 0.8);
                s.cylinder(at, scale * r.range(0.1, 0.28), h, tex, d, UP);
                h
            }
            3 => {
                let radii = scale * Vec3::new(r.range(0.12, 0.4), r.range(0.12, 0.45), r.range(0.12, 0.4));
                let e = (exponent(r), exponent(r));
                let rot = Quat::from_axis_angle(UP, r.range(0.0, std::f32::consts::TAU));
                s.superquadric(at + UP * radii.y, radii, e, rot, tex, d);
                2.0 * radii.y
            }
            4 => union(s, r, at, scale, tex),
            _ => thin(s, r, at, scale, tex),
        }
    }
}

/// A random sun `elevation` radians above the horizon: from any azimuth, or from the camera
/// side (-z) of a forward-facing capture when `toward_negative_z`.
fn sun_direction(r: &mut Rng, elevation: (f32, f32), toward_negative_z: bool) -> Vec3 {
    let e = r.range(elevation.0, elevation.1);
    let mut a = r.range(0.0, std::f32::consts::TAU);
    if toward_negative_z {
        // The camera side of a forward-facing capture (its backdrop is at +z).
        a = r.range(std::f32::consts::PI * 1.15, std::f32::consts::PI * 1.85);
    }
    Vec3::new(e.cos() * a.cos(), 0.0, e.cos() * a.sin()) + UP * e.sin()
}

/// A warm-to-cool white light of a brightness in `level`.
fn light_colour(r: &mut Rng, level: (f32, f32)) -> Vec3 {
    let level = r.range(level.0, level.1);
    let warm = r.range(-0.12, 0.12);
    Vec3::new(1.0 + warm, 1.0, 1.0 - warm) * level
}

fn turntable(r: &mut Rng, views: usize, lens: &Lens) -> (Builder, Lighting, Vec<Camera>, [f32; 3]) {
    let mut b = Builder::default();
    let things = 1 + r.pick(3);
    let mut tallest: f32 = 0.0;
    for i in 0..things {
        let at = if i == 0 {
            Vec3::new(r.range(-0.1, 0.1), 0.0, r.range(-0.1, 0.1))
        } else {
            Vec3::new(r.range(-0.6, 0.6), 0.0, r.range(-0.6, 0.6))
        };
        let scale = if i == 0 { r.range(1.0, 1.6) } else { r.range(0.6, 1.0) };
        tallest = tallest.max(b.thing(r, at, scale));
    }
    match r.pick(20) {
        // On white, as rendered object sets: nothing else.
        0..=8 => {}
        9..=15 => {
            b.use_material(Material::MATTE);
            let ground = Texture::random_rich(r, (0.5, 8.0));
            b.surfels.ground_disc(ground);
        }
        _ => {
            b.use_material(Material::MATTE);
            let terrain = terrain(r, 0.02, 0.08);
            let tex = Texture::random_rich(r, (0.5, 8.0));
            b.surfels.height_field(Vec3::ZERO, 1.5, &terrain, tex, 20.0);
        }
    }
    // Far enough that the things fill half to most of the short side.
    let extent = 0.5 * tallest.max(if things > 1 { 1.4 } else { 0.6 });
    let radius = extent / lens.short_tan * r.range(1.1, 1.9);
    let elevation = r.range(0.15, 0.8);
    let start = r.range(0.0, std::f32::consts::TAU);
    let target = UP * (0.4 * tallest);
    let cameras = (0..views)
        .map(|i| {
            let a = start + std::f32::consts::TAU * i as f32 / views as f32;
            let eye = Vec3::new(radius * elevation.cos() * a.cos(), 0.0, radius * elevation.cos() * a.sin())
                + UP * (radius * elevation.sin())
                + target;
            lens.camera(eye, target)
        })
        .collect();
    let light = Lighting {
        emitter: Emitter::Sun { dir: sun_direction(r, (0.35, 1.4), false), centre: target, radius: 1.8 },
        colour: light_colour(r, (0.6, 0.85)),
        ambient: Vec3::splat(r.range(0.2, 0.45)),
    };
    (b, light, cameras, [1.0; 3])
}

/// Gentle terrain of amplitude in `amplitude` and a few hills per unit.
fn terrain(r: &mut Rng, lo: f32, hi: f32) -> Terrain {
    Terrain {
        amplitude: r.range(lo, hi),
        freq: r.range(1.5, 5.0),
        phase: [r.range(0.0, 6.3), r.range(0.0, 6.3), r.range(0.0, 6.3), r.range(0.0, 6.3)],
    }
}

fn forward_facing(r: &mut Rng, views: usize, lens: &Lens) -> (Builder, Lighting, Vec<Camera>, [f32; 3]) {
    let mut b = Builder::default();
    let wall_z = r.range(3.0, 5.0);
    b.use_material(Material::MATTE);
    let table = Texture::random_rich(r, (0.3, 3.0));
    let outdoor = r.pick(10) < 3;
    if outdoor {
        let t = terrain(r, 0.05, 0.2);
        b.surfels.height_field(Vec3::new(0.0, 0.0, 2.0), 4.0, &t, table, 9.0);
    } else {
        if r.pick(3) == 0 {
            b.use_material(Material { specular: r.range(0.1, 0.3), shininess: r.range(4.0, 12.0) });
        }
        b.surfels.quad(Vec3::new(-5.0, 0.0, -1.0), Vec3::Z * (wall_z + 1.0), Vec3::X * 10.0, table, 8.0);
    }
    b.use_material(Material::MATTE);
    let wall = Texture::random_rich(r, (0.3, 3.0));
    let height = 6.0;
    b.surfels.quad(Vec3::new(-6.0, 0.0, wall_z), UP * height, Vec3::X * 12.0, wall, 7.0);
    for _ in 0..2 + r.pick(4) {
        let at = Vec3::new(r.range(-0.9, 0.9), 0.0, r.range(0.9, 2.4));
        let scale = r.range(0.7, 1.2);
        b.thing(r, at, scale);
    }
    // Handheld positions on a spiral in the plane facing the scene, each looking at the focus.
    let focus = Vec3::new(r.range(-0.2, 0.2), -r.range(0.1, 0.35), r.range(1.4, 2.2));
    let centre = Vec3::new(0.0, -r.range(0.5, 1.2), -r.range(0.2, 0.8));
    let (rx, ry) = (r.range(0.12, 0.4), r.range(0.06, 0.2));
    let turns = r.range(1.0, 2.5);
    let forward = (focus - centre).normalize();
    let (side, lift) = (forward.cross(UP).normalize(), UP);
    let cameras = (0..views)
        .map(|i| {
            let t = (i as f32 + 0.5) / views as f32;
            let a = std::f32::consts::TAU * turns * t;
            let rad = t.sqrt();
            let eye =
                centre + side * (rx * rad * a.cos()) + lift * (ry * rad * a.sin()) + forward * r.range(-0.05, 0.05);
            let look = focus + Vec3::new(r.range(-0.08, 0.08), r.range(-0.05, 0.05), 0.0);
            lens.camera(eye, look)
        })
        .collect();
    let light = Lighting {
        emitter: Emitter::Sun {
            dir: sun_direction(r, (0.4, 1.3), true),
            centre: Vec3::new(0.0, 0.0, 1.7),
            radius: 2.0,
        },
        colour: light_colour(r, (0.55, 0.8)),
        ambient: Vec3::splat(r.range(0.25, 0.45)),
    };
    (b, light, cameras, [1.0; 3])
}

fn walkthrough(r: &mut Rng, views: usize, lens: &Lens) -> (Builder, Lighting, Vec<Camera>, [f32; 3]) {
    let mut b = Builder::default();
    let (w, d, h) = (r.range(3.0, 5.0), r.range(5.0, 8.0), r.range(2.2, 3.0));
    b.room(r, w, d, h, 12.0);
    // Furniture along the walls, the middle left to walk.
    for _ in 0..3 + r.pick(5) {
        let side = if r.pick(2) == 0 { -1.0 } else { 1.0 };
        let at = Vec3::new(side * r.range(0.45 * w / 2.0, w / 2.0 - 0.5), 0.0, r.range(-d / 2.0 + 0.5, d / 2.0 - 0.5));
        let scale = r.range(1.0, 1.8);
        b.thing(r, at, scale);
    }
    let eye_h = h * r.range(0.45, 0.65);
    let (z0, z1) = (-d / 2.0 + 0.5, d / 2.0 - 2.0);
    // And one or two ahead, past the end of the walk.
    for _ in 0..1 + r.pick(2) {
        let at = Vec3::new(r.range(-0.6, 0.6), 0.0, r.range(z1 + 0.9, d / 2.0 - 0.4));
        let scale = r.range(0.8, 1.4);
        b.thing(r, at, scale);
    }
    let sway = r.range(-0.3, 0.3);
    // Looking along the room, a little down, turning to either side as it goes.
    let (look_around, phase, pitch) = (r.range(0.1, 0.4), r.range(0.0, 6.3), r.range(0.0, 0.25));
    let cameras = (0..views)
        .map(|i| {
            let t = i as f32 / (views.max(2) - 1) as f32;
            let eye = Vec3::new(sway * (t * 3.0).sin(), 0.0, z0 + (z1 - z0) * t) + UP * eye_h;
            let yaw = look_around * (std::f32::consts::TAU * t + phase).sin();
            let look = eye + Vec3::new(yaw.sin(), pitch, yaw.cos());
            lens.camera(eye, look)
        })
        .collect();
    let light = Lighting {
        emitter: Emitter::Lamp(Vec3::new(r.range(-0.3, 0.3), 0.0, r.range(-0.5, 0.5)) + UP * (h - 0.15)),
        colour: light_colour(r, (0.7, 1.0)),
        ambient: Vec3::splat(r.range(0.3, 0.5)),
    };
    (b, light, cameras, [0.0; 3])
}

/// An object on a desk in a room, orbited at one height (as a phone capture of a figurine on a
/// desk is): the desk on four legs, often a sheet of paper under the object, a few small things
/// beside it, furniture along the walls, a lamp under the ceiling.
fn tabletop(r: &mut Rng, views: usize, lens: &Lens) -> (Builder, Lighting, Vec<Camera>, [f32; 3]) {
    let mut b = Builder::default();
    let top_h = r.range(0.6, 0.8);
    let desk = UP * top_h;
    let (at, scale) = (desk + Vec3::new(r.range(-0.05, 0.05), 0.0, r.range(-0.05, 0.05)), r.range(1.0, 1.6));
    let object = b.thing(r, at, scale);
    // A desk wider than the object, on four legs.
    let half = Vec3::new(r.range(0.5, 1.0).max(1.2 * object), 0.02, r.range(0.35, 0.6).max(0.9 * object));
    b.random_material(r);
    let wood = Texture::random_rich(r, (0.5, 6.0));
    let d = THING_DENSITY;
    b.surfels.cuboid(UP * (top_h - half.y), half, wood, d);
    let leg_r = r.range(0.02, 0.04);
    for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let foot = Vec3::new(sx * (half.x - 0.06), 0.0, sz * (half.z - 0.06));
        b.surfels.tube(foot, foot + UP * (top_h - 2.0 * half.y), leg_r, wood, d);
    }
    if r.pick(2) == 0 {
        // A sheet of paper (or card) under the object and around it, near white, just above the
        // top so it never fights it.
        b.use_material(Material::MATTE);
        let pw = (object * r.range(1.3, 2.2)).min(1.9 * half.x);
        let pd = (object * r.range(1.0, 1.6)).min(1.9 * half.z);
        let white = Vec3::splat(r.range(0.8, 0.95));
        let paper = Texture::Noise { a: white, b: white * 0.93, freq: 6.0, octaves: 1, seed: r.pick(1 << 30) as u32 };
        let corner = desk + UP * 0.003 + Vec3::new(-pw / 2.0 + r.range(-0.05, 0.05), 0.0, -pd / 2.0);
        b.surfels.quad(corner, Vec3::X * pw, Vec3::Z * pd, paper, 60.0);
    }
    let mut tallest = object;
    for _ in 0..r.pick(3) {
        let (at, scale) =
            (desk + Vec3::new(r.range(-0.8, 0.8) * half.x, 0.0, r.range(-0.8, 0.8) * half.z), r.range(0.3, 0.6));
        tallest = tallest.max(b.thing(r, at, scale));
    }
    // The orbit: far enough that the object fills half to most of the short side.
    let radius = 0.5 * tallest.max(0.6) / lens.short_tan * r.range(1.1, 1.9);
    let elevation = r.range(0.2, 0.7);
    let target = desk + UP * (0.4 * tallest);
    let ground = radius * elevation.cos();
    let eye_h = top_h + 0.4 * tallest + radius * elevation.sin();
    // The room holds the orbit with room to spare.
    let (w, dd) = (2.0 * (ground + r.range(0.6, 2.0)), 2.0 * (ground + r.range(0.6, 2.0)));
    let h = r.range(2.4, 3.2).max(eye_h + 0.5);
    // Fewer samples per unit on a big room's faces (they are seen from further).
    b.room(r, w, dd, h, 12.0 * (6.0 / w.max(dd)).min(1.0));
    for _ in 0..2 + r.pick(4) {
        // Along a wall, out of the orbit's way.
        let (along, out) = (r.range(-0.4, 0.4), r.range(0.25, 0.45));
        let at = match r.pick(4) {
            0 => Vec3::new(w * out, 0.0, dd * along),
            1 => Vec3::new(-w * out, 0.0, dd * along),
            2 => Vec3::new(w * along, 0.0, dd * out),
            _ => Vec3::new(w * along, 0.0, -dd * out),
        };
        let scale = r.range(1.5, 2.5);
        if Vec3::new(at.x, 0.0, at.z).length() > ground + 0.4 {
            b.thing(r, at, scale);
        }
    }
    let full = r.pick(2) == 0;
    let span = if full { std::f32::consts::TAU } else { r.range(1.2, 4.0) };
    let start = r.range(0.0, std::f32::consts::TAU);
    let cameras = (0..views)
        .map(|i| {
            // A full orbit does not repeat its first view; an arc runs end to end.
            let t = if full { i as f32 / views as f32 } else { i as f32 / (views.max(2) - 1) as f32 };
            let a = start + span * t;
            let g = ground * (1.0 + r.range(-0.05, 0.05));
            let eye = Vec3::new(g * a.cos(), 0.0, g * a.sin()) + UP * (eye_h + r.range(-0.03, 0.03));
            let look = target + Vec3::new(r.range(-0.03, 0.03), r.range(-0.03, 0.03), r.range(-0.03, 0.03));
            lens.camera(eye, look)
        })
        .collect();
    let light = Lighting {
        emitter: Emitter::Lamp(Vec3::new(r.range(-0.4, 0.4), 0.0, r.range(-0.4, 0.4)) + UP * (h - 0.15)),
        colour: light_colour(r, (0.7, 1.0)),
        ambient: Vec3::splat(r.range(0.3, 0.5)),
    };
    (b, light, cameras, [0.0; 3])
}

/// A capture-like scene from its random stream.
pub(super) fn generate(mut r: Rng, kind: SceneKind, views: usize, width: u32, height: u32) -> ProceduralScene {
    let lens = match kind {
        SceneKind::Walkthrough => Lens::random(&mut r, width, height, (0.8, 1.3)),
        _ => Lens::random(&mut r, width, height, (0.5, 1.0)),
    };
    let (b, light, cameras, background) = match kind {
        SceneKind::ForwardFacing => forward_facing(&mut r, views, &lens),
        SceneKind::Walkthrough => walkthrough(&mut r, views, &lens),
        SceneKind::Tabletop => tabletop(&mut r, views, &lens),
        _ => turntable(&mut r, views, &lens),
    };
    ProceduralScene { kind, gaussians: light.gaussians(&b.surfels.list, &b.materials), cameras, background }
}
