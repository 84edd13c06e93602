//! Sequence parallelism under mpirun (a build with `--features mpi`; `scripts/test.sh` runs
//! it where Open MPI is installed): `forward` and `reconstruct --distributed` over 1, 2 and 3
//! ranks (3 oversubscribed on a 2-core machine) against one process, each tensor within 1e-5
//! relative error (||a - b|| / ||b||; summation order is the only difference), the fast weights checked bit-identical on every rank after every
//! update; and a rank that fails alone makes every rank exit with an error instead of hanging.

mod cli_support;

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use cli_support::{fixture, scratch, stderr, studio};

/// `mpirun -np N ttt-studio ARGS`, one rayon thread per rank, as root where need be.
fn mpirun(n: usize, args: &[&str]) -> Output {
    Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "-np", &n.to_string()])
        .args(["-x", "RAYON_NUM_THREADS=1", env!("CARGO_BIN_EXE_ttt-studio")])
        .args(args)
        .output()
        .expect("running mpirun (is Open MPI installed?)")
}

/// The relative error of `a` against `b`, ||a - b|| / ||b||, and the largest difference over
/// the largest magnitude of `b`.
fn relative(a: &[f32], b: &[f32]) -> (f32, f32) {
    assert_eq!(a.len(), b.len());
    let norm = |v: &mut dyn Iterator<Item = f64>| v.map(|x| x * x).sum::<f64>().sqrt();
    let diff = norm(&mut a.iter().zip(b).map(|(x, y)| (x - y) as f64));
    let max = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    let largest = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    ((diff / norm(&mut b.iter().map(|&x| x as f64)).max(1e-30)) as f32, largest / max)
}

/// The worst relative error (and largest-difference ratio) over the tensors of two
/// safetensors files.
fn worst_relative(a: &Path, b: &Path) -> (f32, f32) {
    let dev = candle_core::Device::Cpu;
    let (a, b) = (candle_core::safetensors::load(a, &dev).unwrap(), candle_core::safetensors::load(b, &dev).unwrap());
    assert_eq!(a.len(), b.len());
    let mut worst = (0f32, 0f32);
    for (name, x) in &a {
        let y = &b[name];
        assert_eq!(x.dims(), y.dims(), "{name}");
        let (x, y): (Vec<f32>, Vec<f32>) =
            (x.flatten_all().unwrap().to_vec1().unwrap(), y.flatten_all().unwrap().to_vec1().unwrap());
        let (r, m) = relative(&x, &y);
        worst = (worst.0.max(r), worst.1.max(m));
    }
    worst
}

#[test]
fn forward_over_one_two_and_three_ranks_matches_one_process() {
    let dir = scratch("distributed-forward");
    // full_sh0 and ar_sh0: 3 input and 2 virtual views, which 2 and 3 ranks split unevenly.
    for name in ["full_sh0", "ar_sh0"] {
        let f = fixture(&format!("tttlrm-parity/{name}"));
        let (w, c, i) = (f.join("weights.safetensors"), f.join("config.json"), f.join("inputs.safetensors"));
        let common =
            ["--checkpoint", w.to_str().unwrap(), "--config", c.to_str().unwrap(), "--inputs", i.to_str().unwrap()];
        let one = dir.join(format!("{name}-one.safetensors"));
        let o = studio(&[&["forward"][..], &common, &["--out", one.to_str().unwrap()]].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        for n in 1..=3 {
            let out = dir.join(format!("{name}-{n}.safetensors"));
            let report = dir.join(format!("{name}-{n}.json"));
            let args = [
                &["forward"][..],
                &common,
                &["--out", out.to_str().unwrap(), "--distributed", "--verify-fast-weights"],
                &["--report-json", report.to_str().unwrap()],
            ]
            .concat();
            let o = mpirun(n, &args);
            assert!(o.status.success(), "{name} over {n} ranks: {}", stderr(&o));
            let e = stderr(&o);
            assert_eq!(e.matches("wrote ").count(), 1, "only rank 0 writes: {e}");
            assert!(e.contains("fast weights identical on every rank"), "{e}");
            let (worst, largest) = worst_relative(&out, &one);
            eprintln!("{name} over {n} ranks: relative error {worst:.2e} (largest difference {largest:.2e} of the largest value)");
            assert!(worst <= 1e-5, "{name} over {n} ranks: relative error {worst:e}");
            let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
            let per_rank = r["per_rank"].as_array().unwrap();
            assert_eq!(per_rank.len(), n);
            // Every rank joins every update: the same calls and bytes everywhere.
            assert!(per_rank.iter().all(|p| p["allreduce_calls"] == per_rank[0]["allreduce_calls"]));
            assert!(per_rank.iter().all(|p| p["verified_updates"].as_u64().unwrap() > 0));
        }
    }
}

#[test]
fn a_streamed_reconstruction_over_ranks_matches_one_process() {
    let dir = scratch("distributed-reconstruct");
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes/procedural-objects");
    let one = dir.join("one.ply");
    // Chunks of 2 views: over 3 ranks one rank has nothing in each chunk and still joins.
    let common = ["reconstruct", "--input", scene.to_str().unwrap(), "--merge", "regenerate", "--chunk", "2"];
    let o = studio(&[&common[..], &["--out", one.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let reference = ttt_formats::scene_file::read_scene(&one).unwrap();
    for n in [2, 3] {
        let out = dir.join(format!("{n}.ply"));
        let o = mpirun(
            n,
            &[&common[..], &["--out", out.to_str().unwrap(), "--distributed", "--verify-fast-weights"]].concat(),
        );
        assert!(o.status.success(), "over {n} ranks: {}", stderr(&o));
        let got = ttt_formats::scene_file::read_scene(&out).unwrap();
        assert_eq!(got.len(), reference.len());
        let fields = |g: &ttt_scene::gaussians::GaussianSet| -> [Vec<f32>; 5] {
            [
                g.means.iter().flatten().copied().collect(),
                g.log_scales.iter().flatten().copied().collect(),
                g.rotations.iter().flatten().copied().collect(),
                g.opacity_logits.clone(),
                g.sh.iter().flatten().copied().collect(),
            ]
        };
        let (worst, worst_max) = fields(&got)
            .iter()
            .zip(&fields(&reference))
            .map(|(a, b)| relative(a, b))
            .fold((0f32, 0f32), |(n, m), (x, y)| (n.max(x), m.max(y)));
        eprintln!("stream over {n} ranks: relative error {worst:.2e} (largest difference {worst_max:.2e} of the largest value)");
        assert!(worst <= 1e-5, "over {n} ranks: relative error {worst:e}");
    }
}

#[test]
fn a_rank_that_fails_alone_ends_every_rank_with_an_error() {
    let dir = scratch("distributed-failure");
    let f = fixture("tttlrm-parity/full_sh0");
    let (w, c, i) = (f.join("weights.safetensors"), f.join("config.json"), f.join("inputs.safetensors"));
    let missing = dir.join("not-on-this-node.safetensors");
    let out = dir.join("out.safetensors");
    let rank = |inputs: &Path| {
        vec![
            env!("CARGO_BIN_EXE_ttt-studio").to_string(),
            "forward".into(),
            "--checkpoint".into(),
            w.display().to_string(),
            "--config".into(),
            c.display().to_string(),
            "--inputs".into(),
            inputs.display().to_string(),
            "--out".into(),
            out.display().to_string(),
            "--distributed".into(),
        ]
    };
    // MPMD: rank 0 has its inputs, rank 1 reads a file its node lacks.
    let start = Instant::now();
    let o = Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "-np", "1"])
        .args(rank(&i))
        .arg(":")
        .args(["-np", "1"])
        .args(rank(&missing))
        .output()
        .expect("running mpirun");
    let e = stderr(&o);
    assert!(!o.status.success(), "{e}");
    assert!(start.elapsed() < Duration::from_secs(60), "the run hung for {:?}", start.elapsed());
    assert!(e.contains("not-on-this-node.safetensors") && e.contains("rank 1 of 2"), "the failing rank's error: {e}");
    assert!(e.contains("rank 0 of 2: another rank failed"), "the other rank's: {e}");
    assert!(!e.contains("panicked"), "{e}");
    assert!(!out.exists(), "nothing written");
}
