//! Sequence parallelism: what the measured MPI runs cost, and a model of where it scales.
//!
//! ```text
//! scripts/bench-sequence-parallel.sh        (runs mpirun -np 1/2/3, then this)
//! cargo bench -p ttt-distributed --bench scaling -- --runs DIR --out docs/bench-sequence-parallel.json
//! ```
//!
//! Measured (DIR holds `forward --distributed --report-json` files named `N-RUN.json`): per rank
//! count, the median wall time, the largest peak RSS of a rank and the bytes all-reduced per
//! LaCT update. Modelled, for the official architecture (d 768, 24 layers, LaCT 768 x 3072) at
//! 64 + 64 views of 536x960 (the paper's setting, 1.03 M tokens) on nodes like this machine and a
//! 10 Gbit/s network:
//!
//! ```text
//! time(N) = F_tokens / (N R) + F_ns / R_ns + L (2 (N-1)/N B / bw + 2 (N-1) alpha) + (N-1)/N G / bw
//! ```
//!
//! F_tokens: the forward's matmul FLOPs that scale with tokens (sharded), F_ns: Newton-Schulz's
//! (every rank runs it), R: this machine's achieved rate on the forward (measured here on the
//! small config, both cores), R_ns: its Newton-Schulz rate at the official size (measured here),
//! L: updates (one per layer, full schedule), B: bytes per update, alpha: 20 us per message
//! (an assumption, typical of TCP on 10 GbE), G: the Gaussians gathered on rank 0.
//! Approximate by construction: activations' memory traffic, load imbalance and overlap of
//! communication with compute are left out.

use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor};
use ttt_model::lact::newton_schulz_fused;
use ttt_model::random_init::random_state_dict;
use ttt_model::{ModelConfig, NsPrecision, SceneViews, Schedule, TttLrm, ViewCamera};

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn camera(i: usize, n: usize, h: usize, w: usize) -> ViewCamera {
    let (s, c) = (std::f32::consts::TAU * i as f32 / n as f32).sin_cos();
    ViewCamera {
        fxfycxcy: [0.9 * w as f32, 0.9 * w as f32, w as f32 / 2.0, h as f32 / 2.0],
        c2w: [[c, 0.0, -s, 3.0 * s], [0.0, 1.0, 0.0, 0.0], [s, 0.0, c, -3.0 * c], [0.0, 0.0, 0.0, 1.0]],
    }
}

/// The measured runs: rank count -> (median wall s, max peak RSS, bytes per all-reduce).
fn measured(dir: &Path) -> Vec<serde_json::Value> {
    let mut by_ranks: std::collections::BTreeMap<usize, Vec<serde_json::Value>> = Default::default();
    for entry in std::fs::read_dir(dir).expect("--runs DIR") {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json") {
            let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
            by_ranks.entry(doc["ranks"].as_u64().unwrap() as usize).or_default().push(doc);
        }
    }
    let base = by_ranks.get(&1).map(|runs| median(runs.iter().map(wall).collect()));
    by_ranks
        .iter()
        .map(|(&n, runs)| {
            let secs = median(runs.iter().map(wall).collect());
            let rss = runs
                .iter()
                .flat_map(|r| r["per_rank"].as_array().unwrap().iter().map(|p| p["peak_rss_bytes"].as_f64().unwrap()))
                .fold(0.0, f64::max);
            let bytes = runs[0]["allreduce_bytes_per_call"].as_u64().unwrap();
            let calls = runs[0]["per_rank"][0]["allreduce_calls"].as_u64().unwrap();
            println!(
                "measured: {n} rank(s): {:.3} s (median of {}), speed-up {:.2}x, peak RSS {:.0} MiB per rank, {calls} all-reduces of {bytes} bytes",
                secs,
                runs.len(),
                base.map_or(1.0, |b| b / secs),
                rss / 1048576.0
            );
            serde_json::json!({"ranks": n, "wall_s_median": secs, "runs": runs.len(), "speedup": base.map(|b| b / secs),
                "peak_rss_mib_max": rss / 1048576.0, "allreduce_bytes_per_update": bytes, "allreduce_calls": calls})
        })
        .collect()
}

/// The slowest rank's wall time of one run.
fn wall(doc: &serde_json::Value) -> f64 {
    doc["per_rank"].as_array().unwrap().iter().map(|p| p["wall_s"].as_f64().unwrap()).fold(0.0, f64::max)
}

/// The small config's achieved forward rate on this machine (FLOP/s).
fn forward_rate() -> f64 {
    let dev = Device::Cpu;
    let mut cfg = ModelConfig::new(256, 6, 64, 256, 2);
    cfg.image_size = Some((128, 128));
    let model = TttLrm::from_state_dict(cfg.clone(), &random_state_dict(&cfg, 1, &dev).unwrap(), &dev).unwrap();
    let (views, h, w) = (8, 128, 128);
    let images = Tensor::rand(0f32, 1.0, (views, 3, h, w), &dev).unwrap();
    let cams: Vec<ViewCamera> = (0..views).map(|i| camera(i, views, h, w)).collect();
    let idx: Vec<usize> = (0..views).collect();
    let scene = SceneViews { images: &images, cameras: &cams, virtual_cameras: &cams, virtual_indices: &idx };
    let _ = model.forward(&scene, Schedule::Full, &mut None).unwrap();
    let secs = median(
        (0..3)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(model.forward(&scene, Schedule::Full, &mut None).unwrap());
                t.elapsed().as_secs_f64()
            })
            .collect(),
    );
    cfg.forward_flops(views, views, (h / 8) * (w / 8)).0 / secs
}

/// Newton-Schulz on one official-size gradient (768 x 3072, 5 steps, f32): seconds.
fn newton_schulz_seconds(cfg: &ModelConfig) -> f64 {
    let g = Tensor::randn(0f32, 1.0, (1, cfg.lact_head_dim, cfg.lact_hidden()), &Device::Cpu).unwrap();
    let _ = newton_schulz_fused(&g, cfg.muon_steps, NsPrecision::F32).unwrap();
    median(
        (0..3)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(newton_schulz_fused(&g, cfg.muon_steps, NsPrecision::F32).unwrap());
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn main() {
    ttt_model::threads::fix_thread_counts();
    let runs = arg("--runs").map(|d| measured(Path::new(&d))).unwrap_or_default();
    let official = ModelConfig::new(768, 24, 64, 768, 4);
    let (views, virt, n) = (64usize, 64usize, (536 / 8) * (960 / 8));
    let tokens = ((views + virt) * n) as f64;
    let (f_total, f_ns) = official.forward_flops(views, virt, n);
    let rate = forward_rate();
    // Three gradients a head per update, one update per layer.
    let ns_s = newton_schulz_seconds(&official) * 3.0 * (official.lact_heads() * official.n_layer) as f64;
    let (bw, alpha) = (10e9 / 8.0, 20e-6);
    let b = official.update_gradient_bytes() as f64;
    let gather = (virt * n * official.patch * official.patch * official.gaussian_channels() * 4) as f64;
    println!(
        "model inputs: forward rate {:.1} GFLOP/s (small config, this machine), Newton-Schulz {:.2} s a pass (official size, every rank), {:.1} MB per update, {:.2} GB of Gaussians gathered",
        rate / 1e9,
        ns_s,
        b / 1e6,
        gather / 1e9
    );
    let time = |ranks: usize| {
        let nf = ranks as f64;
        let compute = (f_total - f_ns) / (nf * rate);
        let comm = official.n_layer as f64 * (2.0 * (nf - 1.0) / nf * b / bw + 2.0 * (nf - 1.0) * alpha);
        let gathered = (nf - 1.0) / nf * gather / bw;
        (compute, comm, gathered, compute + ns_s + comm + gathered)
    };
    let t1 = time(1).3;
    let mut model = Vec::new();
    println!("| ranks | sharded compute (s) | Newton-Schulz, every rank (s) | all-reduce (s) | gather (s) | total (s) | tokens/s | speed-up | efficiency |");
    println!("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    for ranks in [1usize, 8, 32, 128] {
        let (compute, comm, gathered, total) = time(ranks);
        let speedup = t1 / total;
        println!(
            "| {ranks} | {compute:.0} | {ns_s:.1} | {comm:.2} | {gathered:.2} | {total:.0} | {:.0} | {speedup:.1}x | {:.0}% |",
            tokens / total,
            100.0 * speedup / ranks as f64
        );
        model.push(serde_json::json!({"ranks": ranks, "sharded_compute_s": compute, "newton_schulz_s": ns_s,
            "allreduce_s": comm, "gather_s": gathered, "total_s": total, "tokens_per_s": tokens / total, "speedup": speedup}));
    }
    // Where the per-rank share of the compute falls to what the ranks cannot split.
    let crossover = |fixed: &dyn Fn(usize) -> f64| (1..100_000).find(|&r| time(r).0 <= fixed(r));
    let comm_limit = crossover(&|r| time(r).1 + time(r).2);
    let ns_limit = crossover(&|_| ns_s);
    println!(
        "the sharded compute falls below the communication at {} ranks and below Newton-Schulz (replicated) at {} ranks",
        comm_limit.map_or("-".into(), |r| r.to_string()),
        ns_limit.map_or("-".into(), |r| r.to_string())
    );
    let doc = serde_json::json!({
        "measured": runs,
        "model": {
            "config": "official: d 768, 24 layers, LaCT head 768, hidden 3072; 64 + 64 views of 536x960",
            "tokens": tokens, "flop_total": f_total, "flop_newton_schulz": f_ns,
            "forward_rate_flops": rate, "newton_schulz_s": ns_s, "bytes_per_update": b,
            "bandwidth_bytes_per_s": bw, "latency_s": alpha, "gather_bytes": gather,
            "rows": model, "communication_exceeds_compute_at": comm_limit, "newton_schulz_exceeds_compute_at": ns_limit,
        },
    });
    if let Some(out) = arg("--out") {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        std::fs::write(root.join(&out), serde_json::to_string_pretty(&doc).unwrap()).unwrap();
        println!("wrote {out}");
    }
}
