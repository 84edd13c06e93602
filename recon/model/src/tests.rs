use candle_core::{Device, Tensor};

use super::config::{ModelConfig, NsPrecision, Schedule};
use super::lact::{apply, LactState};
use super::layers::softplus;
use super::random_init::random_state_dict;
use super::rays::ViewCamera;
use super::tttlrm::{SceneViews, TttLrm};

/// A tiny config with two LaCT heads.
fn two_head_config() -> ModelConfig {
    ModelConfig { patch: 4, sh_degree: 1, miniupdate_views: 1, ..ModelConfig::new(32, 2, 8, 16, 2) }
}

fn camera(i: usize) -> ViewCamera {
    let a = 0.3 * i as f32;
    let (s, c) = a.sin_cos();
    // Rotation about y, looking at the origin from radius 3.
    ViewCamera {
        fxfycxcy: [10.0, 11.0, 4.2, 3.9],
        c2w: [[c, 0.0, -s, 3.0 * s], [0.0, 1.0, 0.0, 0.1], [s, 0.0, c, -3.0 * c], [0.0, 0.0, 0.0, 1.0]],
    }
}

fn model(cfg: ModelConfig) -> TttLrm {
    let sd = random_state_dict(&cfg, 5, &Device::Cpu).unwrap();
    TttLrm::from_state_dict(cfg, &sd, &Device::Cpu).unwrap()
}

#[test]
fn two_heads_run_and_split_learning_rates_per_head() {
    let m = model(two_head_config());
    let images = Tensor::rand(0f32, 1.0, (3, 3, 8, 8), &Device::Cpu).unwrap();
    let cams: Vec<ViewCamera> = (0..3).map(camera).collect();
    let scene = SceneViews { images: &images, cameras: &cams, virtual_cameras: &cams[..2], virtual_indices: &[0, 1] };
    for schedule in [Schedule::Full, Schedule::Ar] {
        let g = m.forward(&scene, schedule, &mut None).unwrap();
        assert_eq!(g.xyz.dims(), &[2 * 64, 3]);
        assert_eq!(g.features.dims(), &[128, 4, 3]);
        let all: Vec<f32> = g.xyz.flatten_all().unwrap().to_vec1().unwrap();
        assert!(all.iter().all(|v| v.is_finite()));
    }
    // Learning-rate layout: head h takes columns 3h, 3h+1, 3h+2.
    let lact = &m.blocks[0].lact;
    let x = Tensor::randn(0f32, 1.0, (10, 32), &Device::Cpu).unwrap();
    let inp = lact.inputs(&x).unwrap();
    let all = softplus(&(&inp.lr_fc_out + (0.01f64).exp_m1().ln()).unwrap()).unwrap();
    for h in 0..2 {
        for j in 0..3 {
            let ours: Vec<f32> = inp.lr[j].get(h).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            let want: Vec<f32> = all.narrow(1, 3 * h + j, 1).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(ours, want, "head {h}, lr{j}");
        }
    }
    // q channels of head h are h*hd..(h+1)*hd of the projection.
    let q1: Vec<f32> = inp.q.get(1).unwrap().get(0).unwrap().to_vec1().unwrap();
    let raw: Vec<f32> = super::layers::linear(&x, &lact.to_qkv)
        .unwrap()
        .silu()
        .unwrap()
        .get(0)
        .unwrap()
        .narrow(0, 16, 16)
        .unwrap()
        .to_vec1()
        .unwrap();
    let norm = raw.iter().map(|v| v * v).sum::<f32>().sqrt() + 1e-5;
    for (a, b) in q1.iter().zip(&raw) {
        assert!((a - b / norm).abs() < 1e-6);
    }
}

#[test]
fn heads_do_not_mix() {
    let m = model(two_head_config());
    let lact = &m.blocks[0].lact;
    let x = Tensor::randn(0f32, 1.0, (12, 32), &Device::Cpu).unwrap();
    let inp = lact.inputs(&x).unwrap();
    let run = |scale_head1: f64| {
        let mut state = LactState::new(lact.initial.clone(), None).unwrap();
        // Changing head 1's values must not change head 0's result.
        let v =
            Tensor::cat(&[inp.v.narrow(0, 0, 1).unwrap(), (inp.v.narrow(0, 1, 1).unwrap() * scale_head1).unwrap()], 0)
                .unwrap();
        let lr = [&inp.lr[0], &inp.lr[1], &inp.lr[2]];
        state.update(&inp.k, &v, lr, 5, NsPrecision::F32).unwrap();
        apply(&state.weights, &inp.q).unwrap()
    };
    let (a, b) = (run(1.0), run(-3.0));
    let head0 = (a.get(0).unwrap() - b.get(0).unwrap())
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let head1 = (a.get(1).unwrap() - b.get(1).unwrap())
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert_eq!(head0, 0.0);
    assert!(head1 > 1e-3);
}

#[test]
fn selective_update_pulls_towards_the_anchor() {
    let mut cfg = two_head_config();
    let m = model(cfg.clone());
    let lact = &m.blocks[0].lact;
    let x = Tensor::randn(0f32, 1.0, (12, 32), &Device::Cpu).unwrap();
    let inp = lact.inputs(&x).unwrap();
    let lr = [&inp.lr[0], &inp.lr[1], &inp.lr[2]];
    let drift = |elastic| {
        let mut s = LactState::new(lact.initial.clone(), elastic).unwrap();
        for _ in 0..3 {
            s.update(&inp.k, &inp.v, lr, 5, NsPrecision::F32).unwrap();
        }
        (&s.weights.w1 - &lact.initial.w1).unwrap().sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap()
    };
    cfg.elastic = Some(super::config::Elastic { lambda: 0.5, fisher_alpha: 0.5, anchor_beta: 0.8 });
    let free = drift(None);
    let pulled = drift(cfg.elastic);
    assert!(pulled < free, "elastic pull keeps the weights closer to the anchor ({pulled} vs {free})");
    let mut s = LactState::new(lact.initial.clone(), cfg.elastic).unwrap();
    let b0 = s.bytes();
    s.update(&inp.k, &inp.v, lr, 5, NsPrecision::F32).unwrap();
    assert_eq!(s.bytes(), b0);
}

#[test]
fn selective_update_toggles_between_updates() {
    let m = model(two_head_config());
    let lact = &m.blocks[0].lact;
    let x = Tensor::randn(0f32, 1.0, (12, 32), &Device::Cpu).unwrap();
    let inp = lact.inputs(&x).unwrap();
    let lr = [&inp.lr[0], &inp.lr[1], &inp.lr[2]];
    let e = super::config::Elastic { lambda: 0.5, fisher_alpha: 0.5, anchor_beta: 0.8 };
    let w1 = |s: &LactState| s.weights.w1.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    // Turned on after one free update, it gives what a state that started with
    // the anchor at those weights gives.
    let mut toggled = LactState::new(lact.initial.clone(), None).unwrap();
    toggled.update(&inp.k, &inp.v, lr, 5, NsPrecision::F32).unwrap();
    let plain_bytes = toggled.bytes();
    let mut fresh = LactState::new(toggled.weights.clone(), Some(e)).unwrap();
    fresh.init_norms = toggled.init_norms.clone();
    toggled.set_elastic(Some(e)).unwrap();
    assert!(toggled.bytes() > plain_bytes, "the Fisher estimate and anchor are part of the state");
    toggled.update(&inp.k, &inp.v, lr, 5, NsPrecision::F32).unwrap();
    fresh.update(&inp.k, &inp.v, lr, 5, NsPrecision::F32).unwrap();
    assert_eq!(w1(&toggled), w1(&fresh));
    // Turned off, the next update is the plain one.
    let mut free = toggled.clone();
    free.set_elastic(None).unwrap();
    assert_eq!(free.bytes(), plain_bytes);
    let mut reference = LactState::new(free.weights.clone(), None).unwrap();
    reference.init_norms = free.init_norms.clone();
    free.update(&inp.k, &inp.v, lr, 5, NsPrecision::F32).unwrap();
    reference.update(&inp.k, &inp.v, lr, 5, NsPrecision::F32).unwrap();
    assert_eq!(w1(&free), w1(&reference));
}

#[test]
fn yaml_and_json_configs_agree() {
    // The layout of the release's YAML files (OmegaConf references, extra keys
    // the model does not read); the official files themselves are not shipped here.
    let yaml = r#"
model:
  class_name: model.model.tttLRM
  image_size: 536
  image_size_x: 960
  patch_size: 8
  image_tokenizer:
    image_size: ${model.image_size}
    patch_size: 8
    in_channels: 12
  ttt_scan: ar
  transformer: {d: 768, n_layer: 24, d_head: 64}
  block_config:
    - {type: model.blocks.block.SelfAttention, length_dim: l, params: {head_dim: 64, causal: false, use_qk_norm: true}}
    - {type: model.blocks.lact_ttt.FastWeightGluMLPMultihead, length_dim: vl, params: {head_dim: 768, inter_multi: 2, lr_parameterization: mamba, use_o_norm: true, muon_update_steps: 5}}
    - {type: model.blocks.block.MLP, length_dim: vl, params: {inter_multi: 4}}
  gaussians: {sh_degree: 0, prune_ratio: 0.4, random_ratio: 0.1, range_setting: {type: linear_depth, near: 0, far: 500}}
  z_near: 0.2
  near_plane: ${model.z_near}
training:
  num_input_views: 32
"#;
    let v: serde_yaml::Value = serde_yaml::from_str(yaml).unwrap();
    let cfg = ModelConfig::from_value(&serde_json::to_value(v).unwrap()).unwrap();
    assert_eq!((cfg.d, cfg.n_layer, cfg.attn_heads(), cfg.lact_heads(), cfg.lact_hidden()), (768, 24, 12, 1, 1536));
    assert_eq!(cfg.schedule, Schedule::Ar);
    assert_eq!(cfg.miniupdate_views, 4, "code default");
    assert_eq!((cfg.max_dist, cfg.max_scaling, cfg.base_lr), (500.0, -1.2, 0.01), "code defaults");
    assert_eq!((cfg.prune_keep, cfg.prune_random), (0.4, 0.1));
    assert_eq!(cfg.image_size, Some((536, 960)));
    assert_eq!(cfg.near_plane, 0.2, "resolved the z_near reference");
    assert!(cfg.elastic.is_none());
    let bad = yaml.replace("d: 768,", "d: 770,");
    let v: serde_yaml::Value = serde_yaml::from_str(&bad).unwrap();
    let e = ModelConfig::from_value(&serde_json::to_value(v).unwrap()).unwrap_err();
    assert!(e.contains("multiple"), "{e}");
    let dangling = yaml.replace("${model.z_near}", "${model.nowhere}");
    let v: serde_yaml::Value = serde_yaml::from_str(&dangling).unwrap();
    let e = ModelConfig::from_value(&serde_json::to_value(v).unwrap()).unwrap_err();
    assert!(e.contains("points to nothing"), "{e}");
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn novel_views_are_apply_only_and_match_the_stream() {
    let mut cfg = two_head_config();
    cfg.miniupdate_views = 3;
    let m = std::sync::Arc::new(model(cfg));
    let images = Tensor::rand(0f32, 1.0, (3, 3, 8, 8), &Device::Cpu).unwrap();
    let cams: Vec<ViewCamera> = (0..3).map(camera).collect();
    let novel = [camera(5), camera(7)];
    let scene = SceneViews { images: &images, cameras: &cams, virtual_cameras: &cams[..2], virtual_indices: &[0, 1] };
    for schedule in [Schedule::Full, Schedule::Ar] {
        let plain = m.forward(&scene, schedule, &mut None).unwrap();
        let out = m.forward_views(&scene, &novel, schedule, &mut None).unwrap();
        // Apply-only: the novel views change nothing the virtual views decode.
        let g = out.gaussians.unwrap();
        assert!(max_diff(&g.xyz, &plain.xyz) < 1e-6, "{schedule:?}");
        assert!(max_diff(&g.features, &plain.features) < 1e-6, "{schedule:?}");
        let nv = out.novel_views.unwrap();
        assert_eq!(nv.dims(), &[2, 8, 8, 3]);
        let v: Vec<f32> = nv.flatten_all().unwrap().to_vec1().unwrap();
        assert!(v.iter().all(|x| (0.0..=1.0).contains(x)));
        // Pretraining passes without virtual views decode no Gaussians and the same images.
        let bare = SceneViews { images: &images, cameras: &cams, virtual_cameras: &[], virtual_indices: &[] };
        let only = m.forward_views(&bare, &novel, schedule, &mut None).unwrap();
        assert!(only.gaussians.is_none());
        assert!(max_diff(&only.novel_views.unwrap(), &nv) < 1e-6, "{schedule:?}");
    }
    // One chunk of every view through a stream is the full schedule.
    let mut s = super::stream::StreamSession::new(
        m.clone(),
        8,
        8,
        super::stream::MergePolicy::Regenerate,
        super::stream::StreamMode::Causal,
    )
    .unwrap();
    s.push(&images, &cams, &[]).unwrap();
    let streamed = s.render_novel_views(&novel).unwrap();
    let full = m.forward_views(&scene, &novel, Schedule::Full, &mut None).unwrap().novel_views.unwrap();
    assert!(max_diff(&streamed, &full) < 1e-5);
}

#[test]
fn a_model_without_the_head_says_so() {
    let cfg = two_head_config();
    let mut sd = random_state_dict(&cfg, 5, &Device::Cpu).unwrap().tensors().clone();
    sd.retain(|k, _| !k.starts_with("novel_view."));
    let sd = super::weights::StateDict::from_tensors("<no head>".into(), sd);
    let m = TttLrm::from_state_dict(cfg, &sd, &Device::Cpu).unwrap();
    assert!(m.novel_view.is_none());
    let images = Tensor::rand(0f32, 1.0, (1, 3, 8, 8), &Device::Cpu).unwrap();
    let cams = [camera(0)];
    let scene = SceneViews { images: &images, cameras: &cams, virtual_cameras: &cams, virtual_indices: &[0] };
    let err = m.forward_views(&scene, &[camera(1)], Schedule::Full, &mut None).err().unwrap().to_string();
    assert!(err.contains("no novel-view head"), "{err}");
}

#[test]
fn a_budget_bounds_the_streams_virtual_views_gaussians_and_memory() {
    use super::stream::{MergePolicy, StreamBudget, StreamMode, StreamSession};
    let m = std::sync::Arc::new(model(two_head_config()));
    // 8x8 images, patch 4: 4 tokens a view, 64 Gaussians a view.
    let budget = StreamBudget { max_virtual_views: Some(3), max_gaussians: Some(150) };
    for policy in [MergePolicy::Regenerate, MergePolicy::PredictMerge] {
        let mut bounded = StreamSession::new(m.clone(), 8, 8, policy, StreamMode::Causal).unwrap();
        bounded.set_budget(budget);
        let mut open = StreamSession::new(m.clone(), 8, 8, policy, StreamMode::Causal).unwrap();
        let mut memory = Vec::new();
        for i in 0..8 {
            let img = Tensor::rand(0f32, 1.0, (1, 3, 8, 8), &Device::Cpu).unwrap();
            let cam = [camera(i)];
            bounded.push(&img, &cam, &[(cam[0], 0)]).unwrap();
            open.push(&img, &cam, &[(cam[0], 0)]).unwrap();
            assert_eq!(bounded.virtual_views(), (i + 1).min(3), "{policy:?}");
            assert!(bounded.gaussians().unwrap().len() <= 150, "{policy:?}");
            memory.push(bounded.memory_bytes());
        }
        assert_eq!(open.virtual_views(), 8);
        assert!(open.memory_bytes() > bounded.memory_bytes());
        // From the third chunk on the kept state has one size.
        assert!(memory[2..].windows(2).all(|w| w[0] == w[1]), "{policy:?}: {memory:?}");
    }
}

#[test]
fn most_opaque_keeps_the_top_of_a_decoded_set_in_order() {
    let dev = Device::Cpu;
    let n = 10;
    let opacity = Tensor::from_vec(vec![0.1f32, 0.9, 0.3, 0.8, 0.2, 0.7, 0.0, 0.6, 0.5, 0.4], (n, 1), &dev).unwrap();
    let xyz = Tensor::arange(0f32, (3 * n) as f32, &dev).unwrap().reshape((n, 3)).unwrap();
    let set = super::GaussianTensors {
        xyz,
        features: Tensor::zeros((n, 1, 3), candle_core::DType::F32, &dev).unwrap(),
        scaling: Tensor::zeros((n, 3), candle_core::DType::F32, &dev).unwrap(),
        rotation: Tensor::zeros((n, 4), candle_core::DType::F32, &dev).unwrap(),
        opacity,
        packed: None,
    };
    let top = super::prune::most_opaque(&set, 4).unwrap();
    assert_eq!(top.len(), 4);
    let kept: Vec<f32> = top.opacity.flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(kept, vec![0.9, 0.8, 0.7, 0.6]);
    let first_x: Vec<f32> = top.xyz.narrow(1, 0, 1).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(first_x, vec![3.0, 9.0, 15.0, 21.0]);
}
