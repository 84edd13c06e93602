//! `ttt-studio stream-bench`: per-frame latency, state size, GEMM work and
//! resident memory of a long stream: tttLRM's fast weights (with its virtual
//! views and Gaussians under a budget), or StreamVGGT under each cache policy
//! (full, IncVGGT's top-k, a window).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use ttt_geometry::{CacheBudget, StreamVggt};
use ttt_model::stream::StreamMode;
use ttt_model::{MergePolicy, StreamBudget, StreamSession, ViewCamera};

use super::stream_fidelity::drift;

/// The memory a stream keeps.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchMemory {
    /// tttLRM: fixed-size fast weights, its virtual views and Gaussians under --max-virtual / --max-gaussians.
    FastWeights,
    /// StreamVGGT: every frame's keys and values.
    Full,
    /// IncVGGT: the k most relevant frames and the newest.
    Topk,
    /// The newest k + 1 frames.
    Window,
}

/// Stream N frames through one memory strategy and record each step's cost.
#[derive(clap::Args, Debug)]
pub struct StreamBenchArgs {
    /// Frames to stream.
    #[arg(long, default_value_t = 1000)]
    pub frames: usize,
    /// The memory: fast-weights (tttLRM), full (StreamVGGT), topk (IncVGGT), window.
    #[arg(long, value_enum)]
    pub memory: BenchMemory,
    /// Frames kept besides the newest, for topk and window.
    #[arg(long, default_value_t = 5)]
    pub k: usize,
    /// fast-weights: virtual views kept (k-means over their poses); 0 keeps every one.
    #[arg(long, default_value_t = 8)]
    pub max_virtual: usize,
    /// fast-weights: Gaussians kept (the most opaque); default: what the kept virtual views decode.
    #[arg(long)]
    pub max_gaussians: Option<usize>,
    /// Model weights (default: the small random-weight parity model in tests/fixtures).
    #[arg(long, default_value = "tests/fixtures/streamvggt-parity/weights.safetensors")]
    pub checkpoint: PathBuf,
    #[arg(long, default_value = "tests/fixtures/streamvggt-parity/config.json")]
    pub config: PathBuf,
    /// Frame size, HxW: multiples of 14 for StreamVGGT (default 98x154); fast-weights runs the
    /// bundled tttLRM at its own 64x96.
    #[arg(long)]
    pub size: Option<String>,
    /// topk: one selection shared by every global layer (relevance summed over layers)
    /// instead of one per layer.
    #[arg(long)]
    pub shared: bool,
    /// StreamVGGT: stream these images (sorted by name, resized to the --size width and
    /// centre-cropped to its height; cycled when --frames is larger) instead of synthetic frames.
    #[arg(long)]
    pub frames_dir: Option<PathBuf>,
    /// topk/window: run the full cache beside it on the same frames and record how far depth,
    /// points and cameras drift from the full cache's (`depth_drift`, `points_drift`,
    /// `rotation_drift_deg`, `translation_drift`).
    #[arg(long)]
    pub against_full: bool,
    /// Where to write the per-frame records.
    #[arg(long)]
    pub json: PathBuf,
}

impl StreamBenchArgs {
    /// Runs the stream and writes the JSON.
    pub fn run(self) -> Result<()> {
        if self.memory == BenchMemory::FastWeights {
            return self.fast_weights();
        }
        if self.shared && self.memory != BenchMemory::Topk {
            bail!("--shared chooses how top-k selects: it needs --memory topk");
        }
        if self.against_full && !matches!(self.memory, BenchMemory::Topk | BenchMemory::Window) {
            bail!("--against-full compares a bounded cache with the full one: it needs --memory topk or window");
        }
        let (h, w) = parse_size(self.size.as_deref().unwrap_or("98x154"))?;
        let budget = match self.memory {
            BenchMemory::Full | BenchMemory::FastWeights => CacheBudget::FULL,
            BenchMemory::Topk => CacheBudget { shared: self.shared, ..CacheBudget::incvggt(self.k) },
            BenchMemory::Window => CacheBudget::window(self.k),
        };
        let device = Device::Cpu;
        let model = StreamVggt::load(&self.checkpoint, &self.config, &device).with_context(|| {
            format!("loading {} (run from the checkout, or give --checkpoint and --config)", self.checkpoint.display())
        })?;
        let frames = match &self.frames_dir {
            Some(dir) => folder_frames(dir, h, w, &device)?,
            // A few distinct frames, cycled: smooth noise, so attention has something to prefer.
            None => (0..8u64).map(|seed| smooth_frame(seed, h, w, &device)).collect::<candle_core::Result<_>>()?,
        };
        let mut stream = model.stream_with(budget);
        let mut full = self.against_full.then(|| model.stream_with(CacheBudget::FULL));
        let mut records = Vec::with_capacity(self.frames);
        let bar = indicatif::ProgressBar::new(self.frames as u64);
        let grid = (h / model.config.patch_size, w / model.config.patch_size);
        for i in 0..self.frames {
            let flops = ttt_geometry::flops::step_flops(&model.config, grid, &stream.cache);
            let start = Instant::now();
            let out = stream.step(&frames[i % frames.len()])?;
            let latency = start.elapsed().as_secs_f64() * 1e3;
            let mut record = serde_json::json!({
                "frame": i,
                "latency_ms": latency,
                "state_bytes": stream.cache.bytes(),
                "cached_frames": stream.cache.frames(),
                "gflop": flops / 1e9,
                "rss_bytes": rss_bytes(),
            });
            if let Some(full) = &mut full {
                let d = drift(&out, &full.step(&frames[i % frames.len()])?, h, w)?;
                record["depth_drift"] = d.depth.into();
                record["points_drift"] = d.points.into();
                record["rotation_drift_deg"] = d.rotation_deg.into();
                record["translation_drift"] = d.translation.into();
            }
            records.push(record);
            bar.inc(1);
        }
        bar.finish_and_clear();
        let doc = serde_json::json!({
            "model": "StreamVGGT",
            "memory": format!("{:?}", self.memory).to_lowercase(),
            "k": self.k,
            "shared_selection": self.shared,
            "size": [h, w],
            "checkpoint": self.checkpoint.display().to_string(),
            "frames_dir": self.frames_dir.as_ref().map(|d| d.display().to_string()),
            "frames": records,
        });
        self.write(&doc, &records)
    }

    /// tttLRM (the bundled model) one view a chunk, each also a virtual view, Regenerate, on a
    /// slow orbit (a full turn over the stream), under the budget.
    fn fast_weights(&self) -> Result<()> {
        if self.size.is_some() {
            bail!("--size is for StreamVGGT; fast-weights runs the bundled model at its own 64x96");
        }
        let model = ttt_process::models::load(&ttt_process::models::ModelChoice::Bundled, |_| {})?;
        let ttt_scene::Resolution { width: w, height: h } = model.config.resolution();
        let (w, h) = (w as usize, h as usize);
        let max_virtual = (self.max_virtual > 0).then_some(self.max_virtual);
        let max_gaussians = self.max_gaussians.or(max_virtual.map(|v| v * h * w));
        let budget = StreamBudget { max_virtual_views: max_virtual, max_gaussians };
        let mut session = StreamSession::new(model.clone(), h, w, MergePolicy::Regenerate, StreamMode::Causal)?;
        session.set_budget(budget);
        let device = Device::Cpu;
        let frames: Vec<Tensor> =
            (0..8u64).map(|seed| smooth_frame(seed, h, w, &device)).collect::<candle_core::Result<_>>()?;
        let mut records = Vec::with_capacity(self.frames);
        let bar = indicatif::ProgressBar::new(self.frames as u64);
        for i in 0..self.frames {
            let a = std::f32::consts::TAU * i as f32 / self.frames.max(1) as f32;
            let (s, c) = a.sin_cos();
            let cam = ViewCamera {
                fxfycxcy: [0.9 * w as f32, 0.9 * w as f32, w as f32 / 2.0, h as f32 / 2.0],
                c2w: [[c, 0.0, -s, 2.0 * s], [0.0, 1.0, 0.0, 0.0], [s, 0.0, c, -2.0 * c], [0.0, 0.0, 0.0, 1.0]],
            };
            let flops_before = ttt_kernels::flops::gemm_flops();
            let start = Instant::now();
            session.push(&frames[i % frames.len()], &[cam], &[(cam, 0)])?;
            let latency = start.elapsed().as_secs_f64() * 1e3;
            records.push(serde_json::json!({
                "frame": i,
                "latency_ms": latency,
                "state_bytes": session.memory_bytes(),
                "fast_weight_bytes": session.state_bytes(),
                "virtual_views": session.virtual_views(),
                "gaussians": session.gaussians().map_or(0, |g| g.len()),
                "gflop": (ttt_kernels::flops::gemm_flops() - flops_before) as f64 / 1e9,
                "rss_bytes": rss_bytes(),
            }));
            bar.inc(1);
        }
        bar.finish_and_clear();
        let doc = serde_json::json!({
            "model": "tttLRM (bundled tttlrm-small)",
            "memory": "fast-weights",
            "max_virtual_views": max_virtual,
            "max_gaussians": max_gaussians,
            "policy": "regenerate",
            "size": [h, w],
            "frames": records,
        });
        self.write(&doc, &records)
    }

    fn write(&self, doc: &serde_json::Value, records: &[serde_json::Value]) -> Result<()> {
        let text = serde_json::to_string_pretty(doc)?;
        ttt_scene::atomic_write::write_atomic(&self.json, |f| std::io::Write::write_all(f, text.as_bytes()))
            .with_context(|| format!("{}: cannot write", self.json.display()))?;
        let last = records.last().cloned().unwrap_or_default();
        if last.get("depth_drift").is_some() {
            let mean =
                |key: &str| records.iter().filter_map(|r| r[key].as_f64()).sum::<f64>() / records.len().max(1) as f64;
            eprintln!(
                "drift from the full cache, mean over frames: depth {:.3e}, points {:.3e}, rotation {:.3e} deg, translation {:.3e}",
                mean("depth_drift"),
                mean("points_drift"),
                mean("rotation_drift_deg"),
                mean("translation_drift")
            );
        }
        eprintln!(
            "wrote {} ({} frames; last frame {:.1} ms, {} state bytes)",
            self.json.display(),
            self.frames,
            last["latency_ms"].as_f64().unwrap_or(0.0),
            last["state_bytes"]
        );
        Ok(())
    }
}

/// One synthetic frame `[1, 3, h, w]`: smooth stripes that differ by seed.
fn smooth_frame(seed: u64, h: usize, w: usize, device: &Device) -> candle_core::Result<Tensor> {
    let data: Vec<f32> = (0..3 * h * w)
        .map(|i| {
            let (c, y, x) = (i / (h * w), (i / w) % h, i % w);
            let v = ((x as f32 * 0.07 + seed as f32).sin() * (y as f32 * 0.05 + c as f32).cos() + 1.0) * 0.5;
            v.clamp(0.0, 1.0)
        })
        .collect();
    Tensor::from_vec(data, (1, 3, h, w), device)
}

/// The images of `dir` as frames `[1, 3, h, w]`: resized to width `w`, centre-cropped to `h`.
fn folder_frames(dir: &std::path::Path, h: usize, w: usize, device: &Device) -> Result<Vec<Tensor>> {
    let paths = ttt_pipeline::poses::list_images(dir)?;
    paths
        .iter()
        .map(|p| {
            let f = ttt_pipeline::poses::prepare_frame(p, w as u32, 14, device)?;
            let (_, fh, _) = f.image.dims3()?;
            if fh < h {
                bail!("{}: at width {w} it is {fh} rows high, under the {h} of --size", p.display());
            }
            Ok(f.image.narrow(1, (fh - h) / 2, h)?.unsqueeze(0)?)
        })
        .collect()
}

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let Some((h, w)) = s.split_once('x') else { bail!("--size {s}: expected HxW, e.g. 98x154") };
    let (h, w): (usize, usize) =
        (h.parse().with_context(|| format!("--size {s}"))?, w.parse().with_context(|| format!("--size {s}"))?);
    if h == 0 || w == 0 || h % 14 != 0 || w % 14 != 0 {
        bail!("--size {s}: both sides must be positive multiples of 14");
    }
    Ok((h, w))
}

/// Resident set size of this process (Linux), 0 elsewhere.
fn rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1).and_then(|v| v.parse::<u64>().ok()))
        .map_or(0, |pages| pages * 4096)
}
