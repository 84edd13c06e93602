//! `ttt-studio stream-bench`: per-frame latency, state size, GEMM work and
//! resident memory of a long stream through StreamVGGT under each cache
//! policy (full, IncVGGT's top-k, a window).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use ttt_geometry::{CacheBudget, StreamVggt};

/// Stream N frames through StreamVGGT and record each step's cost.
#[derive(clap::Args, Debug)]
pub struct StreamBenchArgs {
    /// Frames to stream.
    #[arg(long, default_value_t = 1000)]
    pub frames: usize,
    /// The cache policy: full (StreamVGGT), topk (IncVGGT), window.
    #[arg(long, value_enum)]
    pub memory: super::geometry::MemoryArg,
    /// Frames kept besides the newest, for topk and window.
    #[arg(long, default_value_t = 5)]
    pub k: usize,
    /// Model weights (default: the small random-weight parity model in tests/fixtures).
    #[arg(long, default_value = "tests/fixtures/streamvggt-parity/weights.safetensors")]
    pub checkpoint: PathBuf,
    #[arg(long, default_value = "tests/fixtures/streamvggt-parity/config.json")]
    pub config: PathBuf,
    /// Frame size, HxW (multiples of 14).
    #[arg(long, default_value = "98x154")]
    pub size: String,
    /// Where to write the per-frame records.
    #[arg(long)]
    pub json: PathBuf,
}

impl StreamBenchArgs {
    /// Runs the stream and writes the JSON.
    pub fn run(self) -> Result<()> {
        let (h, w) = parse_size(&self.size)?;
        let budget = match self.memory {
            super::geometry::MemoryArg::Full => CacheBudget::FULL,
            super::geometry::MemoryArg::Topk => CacheBudget::incvggt(self.k),
            super::geometry::MemoryArg::Window => CacheBudget::window(self.k),
        };
        let device = Device::Cpu;
        let model = StreamVggt::load(&self.checkpoint, &self.config, &device).with_context(|| {
            format!("loading {} (run from the checkout, or give --checkpoint and --config)", self.checkpoint.display())
        })?;
        // A few distinct frames, cycled: smooth noise, so attention has something to prefer.
        let frames: Vec<Tensor> = (0..8u64)
            .map(|seed| {
                let data: Vec<f32> = (0..3 * h * w)
                    .map(|i| {
                        let (c, y, x) = (i / (h * w), (i / w) % h, i % w);
                        let v =
                            ((x as f32 * 0.07 + seed as f32).sin() * (y as f32 * 0.05 + c as f32).cos() + 1.0) * 0.5;
                        v.clamp(0.0, 1.0)
                    })
                    .collect();
                Tensor::from_vec(data, (1, 3, h, w), &device)
            })
            .collect::<candle_core::Result<_>>()?;
        let mut stream = model.stream_with(budget);
        let mut records = Vec::with_capacity(self.frames);
        let bar = indicatif::ProgressBar::new(self.frames as u64);
        let grid = (h / model.config.patch_size, w / model.config.patch_size);
        for i in 0..self.frames {
            let flops = ttt_geometry::flops::step_flops(&model.config, grid, &stream.cache);
            let start = Instant::now();
            stream.step(&frames[i % frames.len()])?;
            let latency = start.elapsed().as_secs_f64() * 1e3;
            records.push(serde_json::json!({
                "frame": i,
                "latency_ms": latency,
                "state_bytes": stream.cache.bytes(),
                "cached_frames": stream.cache.frames(),
                "gflop": flops / 1e9,
                "rss_bytes": rss_bytes(),
            }));
            bar.inc(1);
        }
        bar.finish_and_clear();
        let doc = serde_json::json!({
            "model": "StreamVGGT",
            "memory": format!("{:?}", self.memory).to_lowercase(),
            "k": self.k,
            "size": [h, w],
            "checkpoint": self.checkpoint.display().to_string(),
            "frames": records,
        });
        let text = serde_json::to_string_pretty(&doc)?;
        ttt_scene::atomic_write::write_atomic(&self.json, |f| std::io::Write::write_all(f, text.as_bytes()))
            .with_context(|| format!("{}: cannot write", self.json.display()))?;
        let last = records.last().cloned().unwrap_or_default();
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
