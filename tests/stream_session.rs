//! Streaming sessions against the official schedules (fixtures of
//! ../shared/fixtures/tttlrm-parity), and the merge policies.

use std::collections::HashMap;
use std::sync::Arc;

use candle_core::{Device, Tensor};
use ttt_model::stream::StreamMode;
use ttt_model::{GaussianTensors, MergePolicy, ModelConfig, StateDict, StreamSession, TttLrm, ViewCamera};
use ttt_studio_tests::tttlrm_fixture::{cameras, dir as fixture, load, worst_ratio};

struct Fixture {
    model: Arc<TttLrm>,
    images: Tensor,
    cams: Vec<ViewCamera>,
    virtual_views: Vec<(ViewCamera, usize)>,
    outputs: HashMap<String, Tensor>,
    intermediates: HashMap<String, Tensor>,
    hw: (usize, usize),
}

fn fixture_data(name: &str) -> Fixture {
    let dir = fixture(name);
    let cfg = ModelConfig::from_file(&dir.join("config.json")).unwrap();
    let sd = StateDict::load(&dir.join("weights.safetensors"), &Device::Cpu).unwrap();
    let model = Arc::new(TttLrm::from_state_dict(cfg, &sd, &Device::Cpu).unwrap());
    let t = load(&dir.join("inputs.safetensors"));
    let images = t["image"].get(0).unwrap();
    let (_, _, h, w) = images.dims4().unwrap();
    let idx: Vec<i64> = t["virtual_input_indices"].get(0).unwrap().to_vec1().unwrap();
    let vcams = cameras(&t["virtual_fxfycxcy"], &t["virtual_c2w"]);
    Fixture {
        model,
        cams: cameras(&t["fxfycxcy"], &t["c2w"]),
        virtual_views: vcams.into_iter().zip(idx.into_iter().map(|i| i as usize)).collect(),
        images,
        outputs: load(&dir.join("outputs_ns_fp32.safetensors")),
        intermediates: load(&dir.join("intermediates_ns_fp32.safetensors")),
        hw: (h, w),
    }
}

fn assert_outputs(g: &GaussianTensors, reference: &HashMap<String, Tensor>, what: &str) {
    for (key, ours) in [
        ("xyz", &g.xyz),
        ("features", &g.features),
        ("scaling", &g.scaling),
        ("rotation", &g.rotation),
        ("opacity", &g.opacity),
    ] {
        let r = worst_ratio(ours, &reference[key]);
        assert!(r <= 1.0, "{what}: {key} off by {r} x the bound");
    }
}

#[test]
fn one_chunk_of_all_views_equals_the_full_schedule() {
    let f = fixture_data("full_sh0");
    let mut s =
        StreamSession::new(f.model.clone(), f.hw.0, f.hw.1, MergePolicy::Regenerate, StreamMode::Causal).unwrap();
    let report = s.push(&f.images, &f.cams, &f.virtual_views).unwrap();
    assert_eq!(report.gaussians, 2 * f.hw.0 * f.hw.1);
    assert_outputs(s.gaussians().unwrap(), &f.outputs, "one chunk");
}

#[test]
fn chunks_then_one_decode_equal_the_ar_schedule() {
    let f = fixture_data("ar_sh0");
    let chunk = f.model.config.miniupdate_views;
    assert_eq!(chunk, 1);
    let mut replay =
        StreamSession::new(f.model.clone(), f.hw.0, f.hw.1, MergePolicy::Regenerate, StreamMode::Replay).unwrap();
    let mut causal =
        StreamSession::new(f.model.clone(), f.hw.0, f.hw.1, MergePolicy::Regenerate, StreamMode::Causal).unwrap();
    let mut bytes = Vec::new();
    for v in 0..f.cams.len() {
        let img = f.images.narrow(0, v, 1).unwrap();
        replay.push(&img, &f.cams[v..v + 1], &[]).unwrap();
        let r = causal.push(&img, &f.cams[v..v + 1], &[]).unwrap();
        bytes.push(r.state_bytes);
    }
    // Replay: exactly the official ar schedule.
    let g = replay.decode_views(&f.images, &f.virtual_views).unwrap();
    assert_outputs(&g, &f.outputs, "replay");
    // Causal: fixed-size state, and block 0's fast weights equal ar's (its inputs
    // do not depend on any fast weights); later blocks differ by design.
    assert!(bytes.iter().all(|b| *b == bytes[0]) && bytes[0] > 0, "{bytes:?}");
    assert_eq!(causal.token_cache_bytes(), 0);
    let w = causal.fast_weights(0).unwrap();
    for (name, t) in [("w0", &w.w0), ("w1", &w.w1), ("w2", &w.w2)] {
        let r = worst_ratio(t, &f.intermediates[&format!("block.0.lact_{name}_final")]);
        assert!(r <= 1.0, "causal block-0 {name} off by {r}");
    }
    println!("state {} bytes; replay cache {} bytes for {} views", bytes[0], replay.token_cache_bytes(), f.cams.len());
}

#[test]
fn merge_policies() {
    let f = fixture_data("full_sh0");
    let hw = f.hw.0 * f.hw.1;
    let run = |policy| {
        let mut s = StreamSession::new(f.model.clone(), f.hw.0, f.hw.1, policy, StreamMode::Causal).unwrap();
        let first = s.push(&f.images.narrow(0, 0, 2).unwrap(), &f.cams[..2], &[(f.cams[0], 0)]).unwrap();
        assert_eq!(first.gaussians, hw);
        let after_first = s.gaussians().unwrap().xyz.clone();
        let second = s.push(&f.images.narrow(0, 2, 1).unwrap(), &f.cams[2..3], &[(f.cams[2], 0)]).unwrap();
        assert_eq!(second.gaussians, 2 * hw);
        assert_eq!((first.chunk, second.chunk, second.views_pushed), (1, 2, 3));
        let head = s.gaussians().unwrap().xyz.narrow(0, 0, hw).unwrap();
        (head - after_first).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    };
    assert_eq!(run(MergePolicy::PredictMerge), 0.0, "Predict&Merge keeps the earlier Gaussians");
    assert!(run(MergePolicy::Regenerate) > 1e-4, "regenerate re-decodes the earlier views from the new state");
}
