use super::*;
use crate::config::{ModelConfig, Schedule};
use crate::random_init::random_state_dict;

fn camera(i: usize) -> ViewCamera {
    let (s, c) = (0.5 * i as f32).sin_cos();
    ViewCamera {
        fxfycxcy: [30.0, 30.0, 16.0, 16.0],
        c2w: [[c, 0.0, -s, 2.0 * s], [0.0, 1.0, 0.0, 0.1], [s, 0.0, c, -2.0 * c], [0.0, 0.0, 0.0, 1.0]],
    }
}

/// 32x32 views of patch 8 (16 tokens) and planes of 16 cells in patches of 4 (16 tokens):
/// equal windows, so the triplane tokens can also be appended to the sequence in one pass.
fn model() -> TttLrm {
    let cfg = ModelConfig { miniupdate_views: 1, ..ModelConfig::new(32, 2, 8, 16, 2) };
    let mut sd = random_state_dict(&cfg, 3, &Device::Cpu).unwrap().tensors().clone();
    let shape = TriplaneShape { resolution: 16, patch: 4, channels: 4, hidden: 8, extent: 1.0, shell: 0.0, detail: 0 };
    sd.extend(random_triplane(32, shape, 3, &Device::Cpu).unwrap());
    let sd = StateDict::from_tensors("<test>".into(), sd);
    TttLrm::from_state_dict(cfg, &sd, &Device::Cpu).unwrap()
}

#[test]
fn the_layout_is_read_from_the_shapes_and_a_model_without_it_says_so() {
    let m = model();
    let head = m.triplane.as_ref().unwrap();
    assert_eq!(
        head.shape,
        TriplaneShape { resolution: 16, patch: 4, channels: 4, hidden: 8, extent: 1.0, shell: 0.0, detail: 0 }
    );
    assert_eq!(head.tokens.dims(), [3 * 16, 32]);
    let cfg = ModelConfig::new(32, 2, 8, 16, 2);
    let plain =
        TttLrm::from_state_dict(cfg.clone(), &random_state_dict(&cfg, 3, &Device::Cpu).unwrap(), &Device::Cpu).unwrap();
    assert!(plain.triplane.is_none());
    let e = plain.read_triplane(&plain.initial_states().unwrap()).unwrap_err().to_string();
    assert!(e.contains("no triplane decoder"), "{e}");
}

#[test]
fn triplane_tokens_are_apply_only_and_equal_appending_them_to_the_sequence() {
    let m = model();
    let images = Tensor::rand(0f32, 1.0, (3, 3, 32, 32), &Device::Cpu).unwrap();
    let cams: Vec<ViewCamera> = (0..3).map(camera).collect();
    for schedule in [Schedule::Full, Schedule::Ar] {
        // The inputs alone: the final fast weights.
        let x = m.embed(&m.posed(&images, &cams, &[0, 1, 2]).unwrap(), &mut None).unwrap();
        let ops = crate::tttlrm::schedule_ops(schedule, 48, 48, 16, 1);
        let mut states = m.initial_states().unwrap();
        m.run_blocks(x.clone(), 3, &mut states, &ops, &mut None).unwrap();
        let before: Vec<Vec<f32>> =
            states.iter().map(|s| s.weights.w0.flatten_all().unwrap().to_vec1().unwrap()).collect();
        let packed = m.read_triplane(&states).unwrap();
        let after: Vec<Vec<f32>> =
            states.iter().map(|s| s.weights.w0.flatten_all().unwrap().to_vec1().unwrap()).collect();
        assert_eq!(before, after, "reading the triplane leaves the fast weights bit-identical");
        assert_eq!(
            packed.to_vec1::<f32>().unwrap(),
            m.forward_triplane(&images, &cams, schedule).unwrap().to_vec1::<f32>().unwrap()
        );
        // One pass with the triplane tokens appended (apply-only, three more windows).
        let head = m.triplane.as_ref().unwrap();
        let t = layer_norm(&head.token_inputs().unwrap(), &m.input_ln, LN_EPS).unwrap();
        let all = Tensor::cat(&[&x, &t], 0).unwrap();
        let ops = crate::tttlrm::schedule_ops(schedule, 48, 96, 16, 1);
        let mut fresh = m.initial_states().unwrap();
        let out = m.run_blocks(all, 6, &mut fresh, &ops, &mut None).unwrap();
        let joint = head.decode(&out.narrow(0, 48, 48).unwrap()).unwrap();
        let (a, b): (Vec<f32>, Vec<f32>) = (packed.to_vec1().unwrap(), joint.to_vec1().unwrap());
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(worst < 1e-5, "{schedule:?}: separate and appended passes differ by {worst}");
    }
}

/// A stream's triplane: causal over one chunk is the full schedule's; replay over chunks of
/// one view is the ar schedule's.
#[test]
fn a_streams_triplane_is_the_schedules() {
    use crate::stream::{MergePolicy, StreamMode, StreamSession};
    let m = std::sync::Arc::new(model());
    let images = Tensor::rand(0f32, 1.0, (3, 3, 32, 32), &Device::Cpu).unwrap();
    let cams: Vec<ViewCamera> = (0..3).map(camera).collect();
    let close = |a: &Tensor, b: &Tensor| {
        let (a, b): (Vec<f32>, Vec<f32>) = (a.to_vec1().unwrap(), b.to_vec1().unwrap());
        a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max)
    };
    let mut causal = StreamSession::new(m.clone(), 32, 32, MergePolicy::Regenerate, StreamMode::Causal).unwrap();
    causal.push(&images, &cams, &[]).unwrap();
    let full = m.forward_triplane(&images, &cams, Schedule::Full).unwrap();
    assert!(close(&causal.triplane().unwrap(), &full) < 1e-5);
    let mut replay = StreamSession::new(m.clone(), 32, 32, MergePolicy::Regenerate, StreamMode::Replay).unwrap();
    for i in 0..3 {
        replay.push(&images.narrow(0, i, 1).unwrap(), &cams[i..i + 1], &[]).unwrap();
    }
    let ar = m.forward_triplane(&images, &cams, Schedule::Ar).unwrap();
    assert!(close(&replay.triplane().unwrap(), &ar) < 1e-5);
}

#[test]
fn the_decoder_lays_each_token_out_as_its_patch_of_the_plane() {
    let m = model();
    let head = m.triplane.as_ref().unwrap();
    let TriplaneShape { resolution: r, patch: p, channels: c, .. } = head.shape;
    let g = r / p;
    // Token (plane 1, row 2, col 3) made to stand out: only its patch of plane 1 changes.
    let out = Tensor::zeros((3 * g * g, 32), candle_core::DType::F32, &Device::Cpu).unwrap();
    let base = head.field(&head.decode(&out).unwrap()).unwrap();
    let mut rows = vec![vec![0f32; 32]; 3 * g * g];
    rows[g * g + 2 * g + 3] = (0..32).map(|i| i as f32 - 16.0).collect();
    let out = Tensor::new(rows, &Device::Cpu).unwrap();
    let f = head.field(&head.decode(&out).unwrap()).unwrap();
    for plane in 0..3 {
        for ch in 0..c {
            for y in 0..r {
                for x in 0..r {
                    let i = ((plane * r + y) * r + x) * c + ch;
                    let inside = plane == 1 && (2 * p..3 * p).contains(&y) && (3 * p..4 * p).contains(&x);
                    assert_eq!(f.planes[i] != base.planes[i], inside, "plane {plane} ch {ch} ({y}, {x})");
                }
            }
        }
    }
}

/// The test model's config, its triplane's shape (no shell, no detail path) and its weights.
fn small_weights() -> (ModelConfig, TriplaneShape, HashMap<String, Tensor>) {
    let cfg = model().config.clone();
    let mut sd = random_state_dict(&cfg, 3, &Device::Cpu).unwrap().tensors().clone();
    let shape = TriplaneShape { resolution: 16, patch: 4, channels: 4, hidden: 8, extent: 1.0, shell: 0.0, detail: 0 };
    sd.extend(random_triplane(32, shape, 3, &Device::Cpu).unwrap());
    (cfg, shape, sd)
}

/// Growing the shell keeps each old token at its cells (now the box's), copies the edge
/// outward, records the shell, and the grown model loads with the shell it was given.
#[test]
fn a_grown_shell_keeps_the_old_tokens_in_the_box() {
    let (cfg, shape, mut sd) = small_weights();
    let old = sd[TOKENS_KEY].to_vec2::<f32>().unwrap();
    grow_shell(&mut sd, 2).unwrap();
    let grown = sd[TOKENS_KEY].to_vec2::<f32>().unwrap();
    assert_eq!(grown.len(), 3 * 8 * 8);
    for plane in 0..3 {
        for y in 0..8usize {
            for x in 0..8usize {
                let (oy, ox) = (y.saturating_sub(2).min(3), x.saturating_sub(2).min(3));
                assert_eq!(grown[(plane * 8 + y) * 8 + x], old[(plane * 4 + oy) * 4 + ox]);
            }
        }
    }
    let e = grow_shell(&mut sd, 1).unwrap_err().to_string();
    assert!(e.contains("already has one"), "{e}");
    let sd = StateDict::from_tensors("<test>".into(), sd);
    let grown = TttLrm::from_state_dict(cfg, &sd, &Device::Cpu).unwrap();
    let head = grown.triplane.as_ref().unwrap();
    assert_eq!(head.shape, TriplaneShape { resolution: 32, shell: 1.0, ..shape });
    let field = head.field(&grown.read_triplane(&grown.initial_states().unwrap()).unwrap()).unwrap();
    assert_eq!((field.resolution, field.shell), (32, 1.0));
}

/// A grown detail path starts at zero: the planes decode bit-identically; trained (its
/// output layer nonzero) it changes them; it loads with its width, refuses a second
/// growth, and a path of the wrong shape is refused naming the tensor.
#[test]
fn a_grown_detail_path_starts_where_the_model_was() {
    let (cfg, shape, mut sd) = small_weights();
    let load = |sd: &HashMap<String, Tensor>| {
        TttLrm::from_state_dict(cfg.clone(), &StateDict::from_tensors("<test>".into(), sd.clone()), &Device::Cpu)
    };
    let images = Tensor::rand(0f32, 1.0, (2, 3, 32, 32), &Device::Cpu).unwrap();
    let cams: Vec<ViewCamera> = (0..2).map(camera).collect();
    let field = |m: &TttLrm| m.forward_triplane(&images, &cams, Schedule::Full).unwrap().to_vec1::<f32>().unwrap();
    let before = field(&load(&sd).unwrap());
    grow_detail(&mut sd, 24, 9).unwrap();
    let grown = load(&sd).unwrap();
    assert_eq!(grown.triplane.as_ref().unwrap().shape, TriplaneShape { detail: 24, ..shape });
    assert_eq!(field(&grown), before, "a zero output layer adds nothing");
    let e = grow_detail(&mut sd, 24, 9).unwrap_err().to_string();
    assert!(e.contains("already has one"), "{e}");
    let mut trained = sd.clone();
    trained.insert(DETAIL_DOWN_KEY.into(), Tensor::rand(-0.1f32, 0.1, (64, 24), &Device::Cpu).unwrap());
    let after = field(&load(&trained).unwrap());
    let planes = 3 * 16 * 16 * 4;
    assert_ne!(after[..planes], before[..planes], "a trained path changes the planes");
    assert_eq!(after[planes..], before[planes..], "and not the field MLP");
    trained.insert(DETAIL_DOWN_KEY.into(), Tensor::zeros((64, 23), candle_core::DType::F32, &Device::Cpu).unwrap());
    let e = load(&trained).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains(DETAIL_DOWN_KEY), "{e}");
    let mut plain = random_state_dict(&cfg, 3, &Device::Cpu).unwrap().tensors().clone();
    let e = grow_detail(&mut plain, 8, 1).unwrap_err().to_string();
    assert!(e.contains("no triplane decoder"), "{e}");
}
