//! Training tttLRM end to end: gradients reach every weight through the LaCT
//! updates, attention, decoder and rasterizer, for both schedules; a short
//! run lowers the loss and a checkpoint resumes exactly.

use std::sync::atomic::AtomicBool;

use ttt_model::random_init::random_state_dict;
use ttt_model::{ModelConfig, Schedule};
use ttt_raster::diff::CpuDiffRenderer;
use ttt_raster::RenderSettings;
use ttt_train::data::TrainData;
use ttt_train::losses::LossWeights;
use ttt_train::lrm::{sample_loss, Objective, TrainableModel};
use ttt_train::procedural::ProceduralSet;
use ttt_train::trainer::{TrainOptions, Trainer};

fn tiny_config() -> ModelConfig {
    let mut c = ModelConfig::new(32, 2, 16, 32, 2);
    c.image_size = Some((16, 24));
    c.miniupdate_views = 2;
    c
}

/// Names of the weights that get no finite, non-zero gradient from `objective`.
fn dead_weights(
    model: &TrainableModel,
    sample: &ttt_train::lrm::TrainSample,
    schedule: Schedule,
    objective: Objective,
) -> Vec<String> {
    let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
    let m = model.model().unwrap();
    let weights = LossWeights { l1: 0.0, l2: 1.0, ssim: 0.0, points: 0.0 };
    let (loss, renders) = sample_loss(&m, sample, schedule, &renderer, &weights, objective).unwrap();
    assert_eq!(renders.len(), sample.targets.len());
    let grads = loss.backward().unwrap();
    let mut dead = Vec::new();
    for (name, var) in &model.vars {
        let g = grads.get(var).map(|g| g.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap()).unwrap_or(0.0);
        if !(g > 0.0 && g.is_finite()) {
            dead.push(name.clone());
        }
    }
    dead
}

#[test]
fn every_weight_gets_a_gradient_in_both_schedules() {
    let config = tiny_config();
    let weights = random_state_dict(&config, 1, &candle_core::Device::Cpu).unwrap();
    let model = TrainableModel::from_state_dict(config, &weights).unwrap();
    let data = TrainData::Procedural { seed: 5, set: ProceduralSet::Classic, points: true };
    let sample = data.sample(0, 4, 2, ttt_scene::Resolution::new(24, 16), 8).unwrap();
    let head = ["novel_view.0.weight", "novel_view.1.weight"];
    let decoder = ["decoder.0.weight", "decoder.1.weight"];
    for schedule in [Schedule::Full, Schedule::Ar] {
        // The Gaussian objective never reads the novel-view head, pretraining never the Gaussian decoder.
        assert_eq!(dead_weights(&model, &sample, schedule, Objective::Gaussians), head, "{schedule:?}");
        assert_eq!(dead_weights(&model, &sample, schedule, Objective::NovelView), decoder, "{schedule:?}");
        assert!(dead_weights(&model, &sample, schedule, Objective::Both).is_empty(), "{schedule:?}");
    }
}

#[test]
fn novel_view_pretraining_learns() {
    let config = tiny_config();
    let weights = random_state_dict(&config, 3, &candle_core::Device::Cpu).unwrap();
    let options = TrainOptions { total_steps: 30, peak_lr: 3e-3, warmup_steps: 3, ..TrainOptions::default() };
    let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
    let loss = LossWeights { l1: 0.0, l2: 1.0, ssim: 0.0, points: 0.0 };
    let data = TrainData::Procedural { seed: 4, set: ProceduralSet::Classic, points: true };
    let mut sample = |_step: usize| data.sample(0, 4, 2, ttt_scene::Resolution::new(24, 16), 8);
    let cancel = AtomicBool::new(false);
    let mut t = Trainer::new(config, &weights, options).unwrap();
    t.state.objective = Objective::NovelView;
    t.train(30, &mut |_| Schedule::Full, &mut sample, &renderer, &loss, &mut |_| {}, &cancel).unwrap();
    let h = &t.state.history;
    let first: f32 = h[..3].iter().map(|e| e.loss).sum();
    let last: f32 = h[27..].iter().map(|e| e.loss).sum();
    assert!(last < 0.7 * first, "novel-view loss {first} -> {last}");
}

#[test]
fn a_short_run_learns_and_resumes_exactly() {
    let dir = std::env::temp_dir().join(format!("ttt-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = tiny_config();
    let weights = random_state_dict(&config, 2, &candle_core::Device::Cpu).unwrap();
    let options = TrainOptions { total_steps: 40, peak_lr: 3e-3, warmup_steps: 5, ..TrainOptions::default() };
    let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
    let loss = LossWeights { l1: 0.0, l2: 1.0, ssim: 0.0, points: 0.0 };
    // The same scene every step, so the loss must fall.
    let data = TrainData::Procedural { seed: 9, set: ProceduralSet::Classic, points: true };
    let mut sample = |_step: usize| data.sample(0, 4, 2, ttt_scene::Resolution::new(24, 16), 8);
    let cancel = AtomicBool::new(false);
    let mut a = Trainer::new(config, &weights, options).unwrap();
    a.train(20, &mut |_| Schedule::Full, &mut sample, &renderer, &loss, &mut |_| {}, &cancel).unwrap();
    a.save(&dir).unwrap();
    let h = &a.state.history;
    let first: f32 = h[..3].iter().map(|e| e.loss).sum();
    let last: f32 = h[17..].iter().map(|e| e.loss).sum();
    assert!(last < 0.8 * first, "loss {first} -> {last}");
    // Resume and continue in lockstep with the original run.
    let mut b = Trainer::resume(&dir).unwrap();
    assert_eq!(b.state.step, 20);
    a.train(3, &mut |_| Schedule::Full, &mut sample, &renderer, &loss, &mut |_| {}, &cancel).unwrap();
    b.train(3, &mut |_| Schedule::Full, &mut sample, &renderer, &loss, &mut |_| {}, &cancel).unwrap();
    let (la, lb): (Vec<f32>, Vec<f32>) = (
        a.state.history[20..].iter().map(|e| e.loss).collect(),
        b.state.history[20..].iter().map(|e| e.loss).collect(),
    );
    assert_eq!(la, lb, "a resumed run must continue exactly");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn procedural_samples_know_the_surface_each_input_pixel_sees() {
    let data = TrainData::Procedural { seed: 5, set: ProceduralSet::Classic, points: true };
    let sample = data.sample(0, 4, 2, ttt_scene::Resolution::new(24, 16), 8).unwrap();
    let t = sample.points.clone().expect("procedural samples carry their geometry");
    let (o, d, k) =
        (t.origins.to_vec2::<f32>().unwrap(), t.distances.to_vec2::<f32>().unwrap(), t.known.to_vec2::<f32>().unwrap());
    assert_eq!(o.len(), 4 * 24 * 16);
    let known = k.iter().filter(|k| k[0] > 0.0).count();
    assert!(known > o.len() / 4, "{known} of {} pixels see the scene", o.len());
    // Patch-major order (view, patch row, patch col, row, col): the surface point
    // of each known pixel projects to the centre of that pixel in its camera.
    let mut idx = 0;
    let mut surface = Vec::new();
    for cam in &sample.cameras {
        let c2w = glam::Mat4::from_cols_array_2d(&cam.c2w).transpose();
        let w2c = c2w.inverse();
        let [fx, fy, cx, cy] = cam.fxfycxcy;
        for pr in 0..2 {
            for pc in 0..3 {
                for i in 0..8 {
                    for j in 0..8 {
                        let (col, row) = ((pc * 8 + j) as f32 + 0.5, (pr * 8 + i) as f32 + 0.5);
                        let dir =
                            c2w.transform_vector3(glam::Vec3::new((col - cx) / fx, (row - cy) / fy, 1.0)).normalize();
                        let origin = glam::Vec3::from_slice(&o[idx]);
                        assert!((origin - c2w.w_axis.truncate()).length() < 1e-4, "ray {idx} starts at its camera");
                        let p = origin + dir * d[idx][0];
                        if k[idx][0] > 0.0 {
                            let q = w2c.transform_point3(p);
                            let (u, v) = (fx * q.x / q.z + cx, fy * q.y / q.z + cy);
                            assert!(
                                (u - col).abs() < 1e-2 && (v - row).abs() < 1e-2,
                                "point {idx} projects to ({u}, {v}), not ({col}, {row})"
                            );
                        }
                        surface.extend_from_slice(&p.to_array());
                        idx += 1;
                    }
                }
            }
        }
    }
    // The loss is zero on the surface and grows off it.
    let on = candle_core::Tensor::from_vec(surface, (idx, 3), &candle_core::Device::Cpu).unwrap();
    let loss = |xyz: &candle_core::Tensor| ttt_train::lrm::point_loss(xyz, &t).unwrap().to_scalar::<f32>().unwrap();
    assert!(loss(&on) < 1e-4, "{}", loss(&on));
    let far = ((&on - &t.origins).unwrap() * 2.0).unwrap().add(&t.origins).unwrap();
    assert!((loss(&far) - 2f32.ln()).abs() < 1e-3, "twice as far is ln 2 off: {}", loss(&far));
}

/// A head added to a trained checkpoint and trained alone (`train --resume
/// --train-only novel_view.`): the head learns, every other weight stays
/// bit-identical, and the run resumes with its choice of trainable weights.
#[test]
fn a_head_added_on_resume_trains_alone() {
    let dir = std::env::temp_dir().join(format!("ttt-train-head-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = tiny_config();
    let mut weights = random_state_dict(&config, 6, &candle_core::Device::Cpu).unwrap().tensors().clone();
    weights.retain(|k, _| !k.starts_with("novel_view."));
    let weights = ttt_model::StateDict::from_tensors("<no head>".into(), weights);
    let options = TrainOptions { total_steps: 20, peak_lr: 3e-3, warmup_steps: 2, ..TrainOptions::default() };
    let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
    let loss = LossWeights { l1: 0.0, l2: 1.0, ssim: 0.0, points: 0.0 };
    let data = TrainData::Procedural { seed: 9, set: ProceduralSet::Classic, points: true };
    let mut sample = |_step: usize| data.sample(0, 4, 2, ttt_scene::Resolution::new(24, 16), 8);
    let cancel = AtomicBool::new(false);
    // A checkpoint without the head, as the bundled model was.
    let mut base = Trainer::new(config.clone(), &weights, options).unwrap();
    base.train(2, &mut |_| Schedule::Full, &mut sample, &renderer, &loss, &mut |_| {}, &cancel).unwrap();
    base.save(&dir).unwrap();
    let before = base.model.state_dict();

    let fill = random_state_dict(&config, 0, &candle_core::Device::Cpu).unwrap();
    let mut t = Trainer::resume_with(&dir, Some(vec!["novel_view.".into()]), Some(&fill)).unwrap();
    assert_eq!(t.model.vars.keys().collect::<Vec<_>>(), ["novel_view.0.weight", "novel_view.1.weight"]);
    t.state.objective = Objective::NovelView;
    t.train(12, &mut |_| Schedule::Full, &mut sample, &renderer, &loss, &mut |_| {}, &cancel).unwrap();
    let after = t.model.state_dict();
    for (name, w) in before.tensors() {
        let a: Vec<f32> = w.flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = after.tensors()[name].flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(a, b, "{name} must stay fixed");
    }
    let head0: Vec<f32> = fill.tensors()["novel_view.1.weight"].flatten_all().unwrap().to_vec1().unwrap();
    let head1: Vec<f32> = after.tensors()["novel_view.1.weight"].flatten_all().unwrap().to_vec1().unwrap();
    assert_ne!(head0, head1, "the head trains");
    t.save(&dir).unwrap();
    let again = Trainer::resume(&dir).unwrap();
    assert_eq!(again.state.trainable, Some(vec!["novel_view.".to_string()]));
    assert_eq!(again.model.vars.len(), 2);
    // Training everything again later finds every weight's moments (the frozen ones carried over).
    let all = Trainer::resume_with(&dir, Some(Vec::new()), None).unwrap();
    assert_eq!(all.state.trainable, None);
    assert_eq!(all.model.vars.len(), before.tensors().len() + 2);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The triplane objective reaches the backbone and every triplane weight (not the virtual-view
/// decoder or the novel-view head, which it never reads), and a short run lowers its loss.
#[test]
fn the_triplane_objective_trains_the_backbone_and_the_triplane_decoder() {
    use ttt_model::triplane::{random_triplane, TriplaneShape};
    let config = tiny_config();
    let mut tensors = random_state_dict(&config, 1, &candle_core::Device::Cpu).unwrap().tensors().clone();
    let shape = TriplaneShape { resolution: 16, patch: 4, channels: 8, hidden: 16, extent: 1.0, shell: 0.5, detail: 8 };
    tensors.extend(random_triplane(config.d, shape, 1, &candle_core::Device::Cpu).unwrap());
    // The detail path's output layer starts at zero, which stops the gradient into its hidden
    // layer until it has moved: a trained one shows that the path's every weight learns.
    let down = candle_core::Tensor::rand(-0.1f32, 0.1, (4 * 4 * 8, 8), &candle_core::Device::Cpu).unwrap();
    tensors.insert("triplane.detail.2.weight".into(), down);
    let weights = ttt_model::StateDict::from_tensors("<test>".into(), tensors);
    let model = TrainableModel::from_state_dict(config.clone(), &weights).unwrap();
    let data = TrainData::Procedural { seed: 5, set: ProceduralSet::Classic, points: true };
    let sample = data.sample(0, 4, 2, ttt_scene::Resolution::new(24, 16), 8).unwrap();
    for schedule in [Schedule::Full, Schedule::Ar] {
        let dead = dead_weights(&model, &sample, schedule, Objective::Triplane);
        // (The box extent and the shell are frozen: constants of the layout.)
        let expected = ["decoder.0.weight", "decoder.1.weight", "novel_view.0.weight", "novel_view.1.weight"];
        assert_eq!(dead, expected, "{schedule:?}");
    }
    let options = TrainOptions { total_steps: 25, peak_lr: 3e-3, warmup_steps: 3, ..TrainOptions::default() };
    let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
    let loss = LossWeights { l1: 0.0, l2: 1.0, ssim: 0.0, points: 0.0 };
    let mut fixed = |_step: usize| data.sample(0, 4, 2, ttt_scene::Resolution::new(24, 16), 8);
    let mut t = Trainer::new(config, &weights, options).unwrap();
    t.state.objective = Objective::Triplane;
    t.train(25, &mut |_| Schedule::Full, &mut fixed, &renderer, &loss, &mut |_| {}, &AtomicBool::new(false)).unwrap();
    let h = &t.state.history;
    let (first, last): (f32, f32) = (h[..3].iter().map(|e| e.loss).sum(), h[22..].iter().map(|e| e.loss).sum());
    assert!(last < 0.8 * first, "triplane loss {first} -> {last}");
}
