//! The StreamVGGT engine against the official code's tensors for a tiny
//! random-weight model (tests/fixtures/streamvggt-parity, README there). Bound
//! on every tensor: |ours - ref| <= 1e-4 + 1e-4 |ref| (the README's; the
//! official float32 run meets it against float64 with a 50x margin or more).

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use ttt_geometry::pose::cameras_tensor;
use ttt_geometry::StreamVggt;
use ttt_studio_tests::fixture;
use ttt_studio_tests::tttlrm_fixture::{load, worst_ratio};

struct Fixture {
    model: StreamVggt,
    images: Tensor,
    intermediates: HashMap<String, Tensor>,
    outputs: HashMap<String, Tensor>,
}

fn fixture_model() -> Fixture {
    let dir = fixture("streamvggt-parity");
    let model =
        StreamVggt::load(&dir.join("weights.safetensors"), &dir.join("config.json"), &Device::Cpu).expect("model");
    let images = load(&dir.join("inputs.safetensors")).remove("images").expect("images");
    Fixture {
        model,
        images,
        intermediates: load(&dir.join("intermediates.safetensors")),
        outputs: load(&dir.join("outputs.safetensors")),
    }
}

/// Asserts the bound for one tensor and returns its worst ratio.
fn check(what: &str, ours: &Tensor, reference: &Tensor) -> f32 {
    let r = worst_ratio(ours, reference);
    assert!(r <= 1.0, "{what}: worst |ours - ref| / (1e-4 + 1e-4 |ref|) = {r}");
    eprintln!("{what:>28}: {r:.2e}");
    r
}

fn cameras(pose: &Tensor, h: usize, w: usize) -> (Tensor, Tensor) {
    cameras_tensor(pose, h, w).unwrap()
}

#[test]
fn the_plain_forward_matches_the_official_code() {
    let f = fixture_model();
    let (r, o) = (&f.intermediates, &f.outputs);
    let agg = &f.model.aggregator;
    let (_, _, hh, ww) = f.images.dims4().unwrap();
    check("dino_pos_embed", &agg.dino.position_embedding(7, 11).unwrap(), &r["dino_pos_embed"]);
    check("dino_tokens_in", &agg.dino.tokens_in(&f.images).unwrap(), &r["dino_tokens_in"]);
    let patches = agg.dino.forward(&f.images).unwrap();
    check("patch_tokens", &patches, &r["patch_tokens"]);
    check("agg_tokens_in", &agg.tokens_in(&patches, true).unwrap(), &r["agg_tokens_in"]);
    let out = f.model.forward(&f.images).unwrap();
    let e = f.model.config.embed_dim;
    check("frame0_out", &out.layers[0].narrow(2, 0, e).unwrap(), &r["frame0_out"]);
    check("global0_out", &out.layers[0].narrow(2, e, e).unwrap(), &r["global0_out"]);
    let last = out.layers.last().unwrap();
    check("agg_out_last", last, &r["agg_out_last"]);
    check("camera_tokens_in", &last.narrow(1, 0, 1).unwrap(), &r["camera_tokens_in"]);
    let iters = Tensor::stack(&out.pose_iterations, 0).unwrap();
    check("plain_pose_enc_iters", &iters, &r["plain_pose_enc_iters"]);
    check("plain_pose_enc", out.pose_enc(), &o["plain_pose_enc"]);
    let (ext, intr) = cameras(out.pose_enc(), hh, ww);
    check("plain_extrinsics", &ext, &o["plain_extrinsics"]);
    check("plain_intrinsics", &intr, &o["plain_intrinsics"]);
    check("plain_depth", &out.depth, &o["plain_depth"]);
    check("plain_depth_conf", &out.depth_conf, &o["plain_depth_conf"]);
    check("plain_world_points", &out.world_points, &o["plain_world_points"]);
    check("plain_world_points_conf", &out.world_points_conf, &o["plain_world_points_conf"]);
}

#[test]
fn the_frame_by_frame_stream_matches_the_official_inference() {
    let f = fixture_model();
    let (r, o) = (&f.intermediates, &f.outputs);
    let (s, _, hh, ww) = f.images.dims4().unwrap();
    let mut stream = f.model.stream();
    let mut poses = Vec::new();
    let mut maps: [Vec<Tensor>; 4] = Default::default();
    for i in 0..s {
        let out = stream.step(&f.images.narrow(0, i, 1).unwrap()).unwrap();
        for (m, t) in maps.iter_mut().zip([&out.depth, &out.depth_conf, &out.world_points, &out.world_points_conf]) {
            m.push(t.clone());
        }
        let cam = out.layers.last().unwrap().narrow(1, 0, 1).unwrap();
        check(&format!("stream_camera_tokens_in[{i}]"), &cam, &r["stream_camera_tokens_in"].get(i).unwrap());
        let iters = Tensor::cat(&out.pose_iterations, 0).unwrap();
        check(&format!("stream_pose_enc_iters[{i}]"), &iters, &r["stream_pose_enc_iters"].get(i).unwrap());
        poses.push(out.pose_enc().clone());
        // Every global layer holds one slot per frame so far; the camera trunk one per pass.
        assert!(stream.cache.global.iter().all(|l| l.slots.len() == i + 1));
        assert!(stream.cache.camera.iter().all(|l| l.slots.len() == 4 * (i + 1)));
    }
    let pose = Tensor::cat(&poses, 0).unwrap();
    check("stream_pose_enc", &pose, &o["stream_pose_enc"]);
    for (m, name) in
        maps.iter().zip(["stream_depth", "stream_depth_conf", "stream_world_points", "stream_world_points_conf"])
    {
        check(name, &Tensor::cat(m, 0).unwrap(), &o[name]);
    }
    let (ext, intr) = cameras(&pose, hh, ww);
    check("stream_extrinsics", &ext, &o["stream_extrinsics"]);
    check("stream_intrinsics", &intr, &o["stream_intrinsics"]);
    // The caches: the official one stores raw keys; ours keeps them after QK-norm and RoPE.
    let agg = &f.model.aggregator;
    let rope = agg.rope(7, 11, &Device::Cpu).unwrap();
    let raw_k = &r["stream_kv_global0_k"]; // [1, H, frames, P, d]
    for (i, slot) in stream.cache.global[0].slots.iter().enumerate() {
        let k =
            agg.global_block(0).normed_keys(&raw_k.narrow(2, i, 1).unwrap().squeeze(2).unwrap(), Some(&rope)).unwrap();
        check(&format!("stream_kv_global0_k[{i}]"), &slot.k, &k);
        let v = r["stream_kv_global0_v"].narrow(2, i, 1).unwrap().squeeze(2).unwrap();
        check(&format!("stream_kv_global0_v[{i}]"), &slot.v, &v);
    }
    let cam_k: Vec<Tensor> = stream.cache.camera[0].slots.iter().map(|s| s.k.clone()).collect();
    let cam_v: Vec<Tensor> = stream.cache.camera[0].slots.iter().map(|s| s.v.clone()).collect();
    check("stream_kv_camera0_k", &Tensor::stack(&cam_k, 2).unwrap(), &r["stream_kv_camera0_k"]);
    check("stream_kv_camera0_v", &Tensor::stack(&cam_v, 2).unwrap(), &r["stream_kv_camera0_v"]);
}

/// The full cache is the plain causal forward: every dense map agrees (the
/// poses differ by design: the streaming camera trunk also sees earlier passes).
#[test]
fn the_full_cache_stream_equals_the_plain_forward() {
    let f = fixture_model();
    let plain = f.model.forward(&f.images).unwrap();
    let mut stream = f.model.stream();
    let frames: Vec<_> = (0..4).map(|i| stream.step(&f.images.narrow(0, i, 1).unwrap()).unwrap()).collect();
    let depth = Tensor::cat(&frames.iter().map(|o| o.depth.clone()).collect::<Vec<_>>(), 0).unwrap();
    let points = Tensor::cat(&frames.iter().map(|o| o.world_points.clone()).collect::<Vec<_>>(), 0).unwrap();
    check("depth: stream vs plain", &depth, &plain.depth);
    check("points: stream vs plain", &points, &plain.world_points);
    let last = Tensor::cat(&frames.iter().map(|o| o.layers[3].clone()).collect::<Vec<_>>(), 0).unwrap();
    check("layer 3: stream vs plain", &last, &plain.layers[3]);
}

/// IncVGGT's bound: k + 1 frames per global layer and 20 + 1 camera tokens per
/// trunk block, whatever the stream's length; the window keeps the newest.
#[test]
fn a_bounded_cache_holds_k_plus_one_slots_on_a_long_stream() {
    use ttt_geometry::{CacheBudget, CachePolicy};
    let f = fixture_model();
    let k = 2;
    for (budget, name) in [(CacheBudget::incvggt(k), "top-k"), (CacheBudget::window(k), "window")] {
        let mut stream = f.model.stream_with(budget);
        for i in 0..12 {
            let out = stream.step(&f.images.narrow(0, i % 4, 1).unwrap()).unwrap();
            assert!(out.depth.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().all(|v| v.is_finite()));
            let held = (i + 1).min(k + 1);
            assert!(stream.cache.global.iter().all(|l| l.slots.len() == held), "{name}: frame {i}");
            let camera = match budget.camera {
                CachePolicy::TopK { k } | CachePolicy::Window { k } => (4 * (i + 1)).min(k + 1),
                CachePolicy::Full => 4 * (i + 1),
            };
            assert!(stream.cache.camera.iter().all(|l| l.slots.len() == camera), "{name}: camera at frame {i}");
            // The newest frame is always kept.
            assert!(stream.cache.global.iter().all(|l| l.slots.last().unwrap().frame == i));
        }
        if name == "window" {
            let frames: Vec<usize> = stream.cache.global[0].slots.iter().map(|s| s.frame).collect();
            assert_eq!(frames, [9, 10, 11]);
        }
    }
}

/// The published checkpoints are `torch.save` zips of a plain state dict (README: StreamVGGT's
/// checkpoints.pth, VGGT-1B's model.pt). The same tiny weights in that layout
/// (tests/data/streamvggt_plain.pt, written by tests/data/make_official_layout_pt.py --plain)
/// load without running pickled code and reproduce the fixture in both modes.
#[test]
fn the_plain_torch_checkpoint_reproduces_the_fixture() {
    let dir = fixture("streamvggt-parity");
    let pt = ttt_studio_tests::repo("tests/data/streamvggt_plain.pt");
    let model = StreamVggt::load(&pt, &dir.join("config.json"), &Device::Cpu).expect("the .pt loads");
    let f = fixture_model();
    let o = &f.outputs;
    let out = model.forward(&f.images).unwrap();
    check("pt plain_pose_enc", out.pose_enc(), &o["plain_pose_enc"]);
    check("pt plain_depth", &out.depth, &o["plain_depth"]);
    check("pt plain_world_points", &out.world_points, &o["plain_world_points"]);
    // Streaming too: the same weights, so the same numbers as the safetensors model, bit for bit.
    let s = f.images.dim(0).unwrap();
    let (mut a, mut b) = (model.stream(), f.model.stream());
    for i in 0..s {
        let frame = f.images.narrow(0, i, 1).unwrap();
        let (x, y) = (a.step(&frame).unwrap(), b.step(&frame).unwrap());
        let d = (x.depth - y.depth).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap();
        assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0, "frame {i}");
    }
}
