//! Training samples for `ttt-studio train`: procedural scenes rendered by the
//! CPU rasterizer, or random view subsets of a real posed dataset; cameras
//! normalised to the mean input camera as at inference.

use crate::lrm::{SurfaceTargets, TrainSample};
use crate::procedural::{generate, ProceduralSet};
use candle_core::{Device, Result, Tensor};
use image::Rgb32FImage;
use ttt_datasets::prepare::{CropPlan, Normalization, PreparedView, SceneTransform};
use ttt_model::ViewCamera;
use ttt_pipeline::images_tensor;
use ttt_raster::RenderSettings;
use ttt_scene::camera::Camera;
use ttt_scene::demo::SplitMix64;
use ttt_scene::Resolution;

/// Where samples come from.
pub enum TrainData {
    /// Procedural scenes of `set`; seed of scene `i` is `seed * 1_000_003 + i`. With
    /// `points`, samples carry the surface their input pixels see (for the point loss).
    Procedural { seed: u64, set: ProceduralSet, points: bool },
    /// Views of a real dataset, prepared once at the model resolution.
    Views(Vec<PreparedView>),
}

/// A procedural view with the geometry it sees: per pixel (row-major) the
/// expected depth along the camera axis, and the alpha the scene covers it with.
pub struct ViewGeometry {
    pub depth: Vec<f32>,
    pub alpha: Vec<f32>,
}

/// The procedural scene `index` of `set` with `views` views at `resolution`: the views
/// rendered, in trajectory order.
pub fn procedural_views(
    seed: u64,
    index: u64,
    set: ProceduralSet,
    views: usize,
    resolution: Resolution,
) -> Vec<PreparedView> {
    procedural_views_with_geometry(seed, index, set, views, resolution, &[]).into_iter().map(|(v, _)| v).collect()
}

/// `procedural_views` with the geometry of the views in `geometry_of` (for the point loss;
/// `None` for the others). Views of the capture-like kinds are rendered at their own size and
/// lens and resized and centre-cropped to `resolution` as a real capture is prepared
/// (`CropPlan`); their geometry is a second render at the cropped camera, so it is made only
/// where asked for.
pub fn procedural_views_with_geometry(
    seed: u64,
    index: u64,
    set: ProceduralSet,
    views: usize,
    resolution: Resolution,
    geometry_of: &[usize],
) -> Vec<(PreparedView, Option<ViewGeometry>)> {
    let kind = set.kind(index);
    let scene =
        generate(seed.wrapping_mul(1_000_003).wrapping_add(index), kind, views, resolution.width, resolution.height);
    // On white whatever the scene's background: the model renders its Gaussians on white.
    let settings = RenderSettings::WHITE;
    let target = (resolution.width, resolution.height);
    // Every view in one call: the scene's camera-independent projection work is shared
    // and the views render in parallel.
    let images = ttt_raster::cpu::render_views(&scene.gaussians, &scene.cameras, &settings);
    // Views of another size are resized and cropped to the target: their plan and camera.
    let crops: Vec<Option<(CropPlan, Camera)>> = scene
        .cameras
        .iter()
        .map(|native| {
            let plan = ((native.width, native.height) != target)
                .then(|| CropPlan::cover((native.width, native.height), target))?;
            let camera = plan.camera(native);
            Some((plan, camera))
        })
        .collect();
    let crop_cameras: Vec<Camera> = crops
        .iter()
        .enumerate()
        .filter_map(|(i, c)| c.as_ref().filter(|_| geometry_of.contains(&i)).map(|&(_, cam)| cam))
        .collect();
    let mut at_crops = ttt_raster::cpu::render_views(&scene.gaussians, &crop_cameras, &settings).into_iter();
    scene
        .cameras
        .iter()
        .zip(images)
        .zip(crops)
        .enumerate()
        .map(|(i, ((native, img), crop))| {
            let rgb = Rgb32FImage::from_raw(native.width, native.height, img.rgb.into_iter().flatten().collect())
                .expect("image size");
            let wanted = geometry_of.contains(&i);
            let (camera, rgb, geometry) = match crop {
                None => (*native, rgb, wanted.then_some(ViewGeometry { depth: img.depth, alpha: img.alpha })),
                Some((plan, camera)) => {
                    // The cropped cameras wanted were rendered in view order, so this is view i's.
                    let geometry = wanted.then(|| {
                        let at = at_crops.next().expect("one render per cropped view asked for");
                        ViewGeometry { depth: at.depth, alpha: at.alpha }
                    });
                    (camera, plan.image(&rgb), geometry)
                }
            };
            (PreparedView { frame: i, image_path: format!("procedural-{index}-{i}").into(), camera, rgb }, geometry)
        })
        .collect()
}

/// The surface each input pixel sees, in the decoder's patch-major order and
/// the normalised frame; see `crate::lrm::point_loss`. Pixels mostly
/// background (alpha <= 0.5) are unknown.
fn surface_targets(
    views: &[(&PreparedView, &ViewGeometry)],
    t: &SceneTransform,
    patch: usize,
) -> Result<SurfaceTargets> {
    let (mut origins, mut distances, mut known) = (Vec::new(), Vec::new(), Vec::new());
    for (view, geo) in views {
        let cam = view.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let centre = t.point_to_normalized(cam.center().as_dvec3());
        let c2w = cam.c2w();
        for pr in 0..h / patch {
            for pc in 0..w / patch {
                for i in 0..patch {
                    for j in 0..patch {
                        let (row, col) = (pr * patch + i, pc * patch + j);
                        let px = row * w + col;
                        let (z, a) = (geo.depth[px], geo.alpha[px]);
                        let dir = ttt_scene::camera::pixel_direction(cam.intrinsics, row as f32, col as f32);
                        let p = t.point_to_normalized(c2w.transform_point3(dir * z).as_dvec3());
                        let dist = (p - centre).length();
                        let ok = a > 0.5 && z > 0.0 && dist > 1e-6;
                        origins.extend_from_slice(&centre.as_vec3().to_array());
                        distances.push(if ok { dist as f32 } else { 1.0 });
                        known.push(if ok { 1.0f32 } else { 0.0 });
                    }
                }
            }
        }
    }
    let g = known.len();
    let dev = Device::Cpu;
    Ok(SurfaceTargets {
        origins: Tensor::from_vec(origins, (g, 3), &dev)?,
        distances: Tensor::from_vec(distances, (g, 1), &dev)?,
        known: Tensor::from_vec(known, (g, 1), &dev)?,
    })
}

/// A sample from `views`: `inputs` (normalised frame) and `targets`; with the
/// views' geometry (`patch` the model's), the surface the input pixels see.
pub fn sample_from(
    views: &[PreparedView],
    inputs: &[usize],
    targets: &[usize],
    geometry: Option<(&[Option<ViewGeometry>], usize)>,
) -> Result<TrainSample> {
    let input_views: Vec<PreparedView> = inputs.iter().map(|&i| views[i].clone()).collect();
    let cams: Vec<Camera> = input_views.iter().map(|v| v.camera).collect();
    let t = SceneTransform::fit(&cams, Normalization::MeanCamera);
    let cameras: Vec<ViewCamera> = cams.iter().map(|c| ViewCamera::from_camera(&t.camera_to_normalized(c))).collect();
    let targets = targets
        .iter()
        .map(|&i| {
            Ok((t.camera_to_normalized(&views[i].camera), ttt_pipeline::hwc_tensor(&views[i].rgb, &Device::Cpu)?))
        })
        .collect::<Result<Vec<_>>>()?;
    let points = match geometry {
        Some((geo, patch)) => {
            let seen = inputs
                .iter()
                .map(|&i| geo[i].as_ref().map(|g| (&views[i], g)))
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| candle_core::Error::Msg("an input view's geometry was not rendered".into()))?;
            Some(surface_targets(&seen, &t, patch)?)
        }
        None => None,
    };
    Ok(TrainSample { images: images_tensor(&input_views, &Device::Cpu)?, cameras, targets, points })
}

/// Evenly spread `k` of `0..n`, and the rest.
pub fn split_even(n: usize, k: usize) -> (Vec<usize>, Vec<usize>) {
    let inputs: Vec<usize> = (0..k).map(|i| (i * n) / k).collect();
    let rest = (0..n).filter(|i| !inputs.contains(i)).collect();
    (inputs, rest)
}

impl TrainData {
    /// The sample of `step`: `inputs` input views, `targets` other views (plus
    /// inputs when none are left); procedural samples carry their surface
    /// points for a model of patch size `patch`.
    pub fn sample(
        &self,
        step: usize,
        inputs: usize,
        targets: usize,
        resolution: Resolution,
        patch: usize,
    ) -> Result<TrainSample> {
        match self {
            Self::Procedural { seed, set, points } => {
                let n = inputs + targets;
                let (inp, rest) = split_even(n, inputs);
                // Only the inputs' geometry is read, and only by the point loss.
                let geometry_of = if *points { inp.clone() } else { Vec::new() };
                let (views, geometry): (Vec<PreparedView>, Vec<Option<ViewGeometry>>) =
                    procedural_views_with_geometry(*seed, step as u64, *set, n, resolution, &geometry_of)
                        .into_iter()
                        .unzip();
                sample_from(&views, &inp, &rest, points.then_some((geometry.as_slice(), patch)))
            }
            Self::Views(all) => {
                let mut rng = SplitMix64::new(step as u64 ^ 0xA5A5);
                let mut idx: Vec<usize> = (0..all.len()).collect();
                for i in (1..idx.len()).rev() {
                    idx.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
                }
                let k = inputs.min(all.len().saturating_sub(1)).max(1);
                let mut inp: Vec<usize> = idx[..k].to_vec();
                inp.sort_unstable();
                let mut tgt: Vec<usize> = idx[k..(k + targets).min(idx.len())].to_vec();
                if tgt.is_empty() {
                    tgt = inp.clone();
                }
                sample_from(all, &inp, &tgt, None)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capture_like_views_are_resampled_to_the_model_size_with_their_cameras() {
        let res = Resolution::new(96, 64);
        let mut focals = Vec::new();
        for index in 0..6 {
            let views = procedural_views_with_geometry(3, index, ProceduralSet::Captures, 6, res, &[0, 1, 2, 3, 4, 5]);
            assert_eq!(views.len(), 6);
            let scene = generate(
                3u64.wrapping_mul(1_000_003).wrapping_add(index),
                ProceduralSet::Captures.kind(index),
                6,
                96,
                64,
            );
            for (v, geo) in &views {
                let geo = geo.as_ref().expect("asked for");
                assert_eq!((v.camera.width, v.camera.height), (96, 64));
                assert_eq!(v.rgb.dimensions(), (96, 64));
                assert_eq!((geo.depth.len(), geo.alpha.len()), (96 * 64, 96 * 64));
                // The resized and cropped photo is what its camera sees: close to a render at that camera.
                let direct = ttt_raster::cpu::render(&scene.gaussians, &v.camera, &RenderSettings::WHITE);
                let diff: f32 =
                    v.rgb.as_raw().iter().zip(direct.rgb.iter().flatten()).map(|(a, b)| (a - b).abs()).sum::<f32>()
                        / (96 * 64 * 3) as f32;
                assert!(diff < 0.04, "scene {index} view {}: mean difference {diff}", v.frame);
            }
            focals.push(views[0].0.camera.intrinsics.fx);
        }
        focals.sort_by(f32::total_cmp);
        assert!(focals[5] > 1.3 * focals[0], "the lens varies between scenes: {focals:?}");
    }

    #[test]
    fn every_set_gives_training_samples_with_surface_points() {
        for set in [ProceduralSet::Classic, ProceduralSet::Captures, ProceduralSet::Mixed] {
            let data = TrainData::Procedural { seed: 1, set, points: true };
            for step in 0..3 {
                let s = data.sample(step, 4, 2, Resolution::new(48, 32), 8).unwrap();
                assert_eq!(s.images.dims(), &[4, 3, 32, 48]);
                assert_eq!(s.targets.len(), 2);
                let known: f32 = s.points.as_ref().unwrap().known.sum_all().unwrap().to_scalar().unwrap();
                assert!(known > 0.0, "{set:?} step {step}: no input pixel sees a surface");
            }
        }
        // Without the point loss the same images come without the geometry renders.
        let with = TrainData::Procedural { seed: 1, set: ProceduralSet::Captures, points: true };
        let without = TrainData::Procedural { seed: 1, set: ProceduralSet::Captures, points: false };
        let (a, b) = (
            with.sample(1, 4, 2, Resolution::new(48, 32), 8).unwrap(),
            without.sample(1, 4, 2, Resolution::new(48, 32), 8).unwrap(),
        );
        assert!(b.points.is_none());
        let diff: f32 = (a.images - b.images).unwrap().abs().unwrap().sum_all().unwrap().to_scalar().unwrap();
        assert_eq!(diff, 0.0);
        let views = procedural_views_with_geometry(1, 1, ProceduralSet::Captures, 4, Resolution::new(48, 32), &[2]);
        let asked: Vec<bool> = views.iter().map(|(_, g)| g.is_some()).collect();
        assert_eq!(asked, [false, false, true, false]);
    }
}
