//! The tttLRM engine against the official code's tensors for tiny random-weight
//! models (../shared/fixtures/tttlrm-parity). Bound on every tensor, outputs and
//! intermediates: |ours - ref| <= 1e-4 + 1e-4*|ref| against the float32
//! Newton-Schulz files, with weights from .safetensors and from .pt.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use ttt_model::lact::{newton_schulz, newton_schulz_fused};
use ttt_model::{FastWeightPrecision, ModelConfig, NsPrecision, SceneViews, StateDict, TttLrm};
use ttt_studio_tests::tttlrm_fixture::{dir as fixture, inputs, load, worst_ratio, Inputs};

fn model(dir: &Path, weights: &str, precision: NsPrecision) -> TttLrm {
    let mut cfg = ModelConfig::from_file(&dir.join("config.json")).expect("config");
    cfg.ns_precision = precision;
    let sd = StateDict::load(&dir.join(weights), &Device::Cpu).expect("weights");
    TttLrm::from_state_dict(cfg, &sd, &Device::Cpu).expect("model")
}

fn run(m: &TttLrm, inp: &Inputs) -> (HashMap<String, Tensor>, HashMap<String, Tensor>) {
    let mut trace = HashMap::new();
    let scene = SceneViews {
        images: &inp.images,
        cameras: &inp.cameras,
        virtual_cameras: &inp.virtual_cameras,
        virtual_indices: &inp.virtual_indices,
    };
    let out = {
        let mut rec = |name: &str, t: &Tensor| {
            trace.insert(name.to_string(), t.clone());
        };
        m.forward(&scene, m.config.schedule, &mut Some(&mut rec)).expect("forward")
    };
    let outputs = HashMap::from([
        ("xyz".to_string(), out.xyz),
        ("features".to_string(), out.features),
        ("scaling".to_string(), out.scaling),
        ("rotation".to_string(), out.rotation),
        ("opacity".to_string(), out.opacity),
    ]);
    (trace, outputs)
}

fn check_fixture(name: &str) {
    let dir = fixture(name);
    let inp = inputs(&dir);
    let ref_int = load(&dir.join("intermediates_ns_fp32.safetensors"));
    let ref_out = load(&dir.join("outputs_ns_fp32.safetensors"));
    for weights in ["weights.safetensors", "weights.pt"] {
        let m = model(&dir, weights, NsPrecision::F32);
        let posed = m.posed(&inp.images, &inp.cameras, &(0..inp.cameras.len()).collect::<Vec<_>>()).unwrap();
        let r = worst_ratio(&posed, &inp.posed_input);
        assert!(r <= 1.0, "{name}: posed_input ratio {r}");
        let (trace, outputs) = run(&m, &inp);
        let mut worst = (0.0f32, String::new());
        let mut checked = 0;
        for (key, reference) in ref_int.iter().filter(|(k, _)| !k.starts_with("ns_probe")).chain(&ref_out) {
            let ours = trace
                .get(key)
                .or_else(|| outputs.get(key))
                .unwrap_or_else(|| panic!("{name}: no tensor {key} recorded"));
            let r = worst_ratio(ours, reference);
            assert!(r <= 1.0, "{name} ({weights}): {key} is off by {r} x the bound");
            if r > worst.0 {
                worst = (r, key.clone());
            }
            checked += 1;
        }
        println!("{name} ({weights}): {checked} tensors within bound, worst {:.3} of it ({})", worst.0, worst.1);
        assert!(checked >= 20);
    }
}

#[test]
fn full_sh0_matches_the_official_code() {
    check_fixture("full_sh0");
}

#[test]
fn ar_sh0_matches_the_official_code() {
    check_fixture("ar_sh0");
}

#[test]
fn newton_schulz_matches_the_probe_in_both_precisions() {
    // The op-by-op candle reference and the fused kernels (AMX tiles for bf16 where the CPU
    // has them, else the float32 GEMM of bf16-rounded inputs) against the official probe.
    type Ns = fn(&Tensor, usize, NsPrecision) -> candle_core::Result<Tensor>;
    for (path, ns) in [("candle", newton_schulz as Ns), ("fused", newton_schulz_fused as Ns)] {
        for name in ["full_sh0", "ar_sh0"] {
            let dir = fixture(name);
            let fp32 = load(&dir.join("intermediates_ns_fp32.safetensors"));
            let ours = ns(&fp32["ns_probe.G"], 5, NsPrecision::F32).unwrap();
            let r = worst_ratio(&ours, &fp32["ns_probe.out"]);
            assert!(r <= 1.0, "{name} ({path}): float32 NS off by {r}");
            let bf16 = load(&dir.join("intermediates.safetensors"));
            let ours = ns(&bf16["ns_probe.G"], 5, NsPrecision::Bf16).unwrap();
            let diff = (ours - &bf16["ns_probe.out"])
                .unwrap()
                .abs()
                .unwrap()
                .flatten_all()
                .unwrap()
                .max(0)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            println!(
                "{name} ({path}, AMX {}): bf16 NS vs official probe: max abs {diff:e}, float32 NS ratio {r:.3}",
                ttt_kernels::amx::available()
            );
            // Bit-exact on the public fixtures; two bf16 ulps (|x| < 1) allowed for accumulation order.
            assert!(diff <= 1.0 / 128.0, "{name} ({path}): bf16 NS differs by {diff}");
        }
    }
}

#[test]
fn bf16_modes_are_within_the_loose_bounds_of_the_official_outputs() {
    // Newton-Schulz in bf16 (the official code's own mode), and that with the fast-weight
    // products in bf16 as well (ours).
    for name in ["full_sh0", "ar_sh0"] {
        let dir = fixture(name);
        let official = load(&dir.join("outputs.safetensors"));
        let mut xyz = Vec::new();
        for products in [FastWeightPrecision::F32, FastWeightPrecision::Bf16] {
            let mut m = model(&dir, "weights.safetensors", NsPrecision::Bf16);
            m.config.fast_weight_precision = products;
            let (_, outputs) = run(&m, &inputs(&dir));
            for (key, reference) in &official {
                let ours = outputs[key].flatten_all().unwrap();
                let r = reference.flatten_all().unwrap();
                let stat = |t: &Tensor, max: bool| {
                    let a = t.abs().unwrap();
                    (if max { a.max(0) } else { a.mean(0) }).unwrap().to_scalar::<f32>().unwrap()
                };
                let diff = (&ours - &r).unwrap();
                let (dmax, dmean, rmax, rmean) =
                    (stat(&diff, true), stat(&diff, false), stat(&r, true), stat(&r, false));
                println!(
                    "{name} bf16 ({products:?} products) {key}: max err {:.3} of max, mean err {:.3} of mean",
                    dmax / rmax,
                    dmean / rmean
                );
                assert!(dmax <= 0.15 * rmax && dmean <= 0.1 * rmean, "{name}: bf16 {key} outside the loose bounds");
            }
            xyz.push(outputs["xyz"].flatten_all().unwrap().to_vec1::<f32>().unwrap());
        }
        assert_ne!(xyz[0], xyz[1], "{name}: the fast-weight precision changed nothing");
    }
}

#[test]
fn official_checkpoint_layout_loads_unchanged() {
    // {"model": state_dict, "step": ...} with training-only keys, as the release's
    // checkpoints are (made by tests/data/make_official_layout_pt.py from full_sh0).
    let path = ttt_studio_tests::repo("tests/data/official_layout.pt");
    let sd = StateDict::load(&path, &Device::Cpu).expect("official layout");
    assert_eq!(sd.ignored_training_tensors(), 2);
    assert!(sd.names().all(|n| !n.starts_with("depth_anything") && !n.starts_with("perceptual")));
    let dir = fixture("full_sh0");
    let cfg = ModelConfig::from_file(&dir.join("config.json")).unwrap();
    let m = TttLrm::from_state_dict(cfg, &sd, &Device::Cpu).unwrap();
    let (_, outputs) = run(&m, &inputs(&dir));
    for (key, reference) in load(&dir.join("outputs_ns_fp32.safetensors")) {
        let r = worst_ratio(&outputs[&key], &reference);
        assert!(r <= 1.0, "{key}: {r}");
    }
}
