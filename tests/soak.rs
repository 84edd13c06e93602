//! Long-session soak: the workbench's stream worker, without a window,
//! streams the bundled set over and over (a restart after every pass of its
//! 10 input views) with a refine and an export in every format in between;
//! the live heap after warm-up stays within 5% (counted by a wrapping global
//! allocator: exact, whatever the allocator keeps), resident memory within 60%
//! (glibc keeps a refine's peak in its per-thread arenas some passes and not
//! others: 163 -> 230 MB and 171 -> 238 MB were seen with the live heap flat at
//! 21-25 MB, so 25% failed on allocator noise; a leak of a frame's buffers still
//! exceeds 60% within a few hundred frames), and every export reads back.
//! 200 frames by default; `TTT_SOAK_FRAMES=10000` for the long run
//! (docs/robustness.md has its curve, written to `target/soak-memory.json`).
//!
//! A binary of its own: it measures the process.

use std::sync::atomic::AtomicBool;
use std::sync::mpsc::{channel, Receiver};
use std::sync::Arc;
use std::time::{Duration, Instant};

use stats_alloc::{StatsAlloc, INSTRUMENTED_SYSTEM};
use ttt_model::MergePolicy;
use ttt_pipeline::streaming::StreamSettings;
use ttt_process::models::ModelChoice;
use ttt_process::{RefineRequest, RefineStart, StreamClient, StreamCommand, StreamMsg};

/// Every allocation of this test binary goes through the counter.
#[global_allocator]
static HEAP: &StatsAlloc<std::alloc::System> = &INSTRUMENTED_SYSTEM;

/// Bytes allocated and not yet freed.
fn live_heap_bytes() -> f64 {
    let s = HEAP.stats();
    // Reallocations are already folded into both counts.
    s.bytes_allocated as f64 - s.bytes_deallocated as f64
}

/// Resident set size of this process, bytes (Linux: /proc/self/statm).
fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("/proc/self/statm");
    let pages: u64 = statm.split_whitespace().nth(1).and_then(|v| v.parse().ok()).expect("resident pages");
    pages * 4096
}

fn next(client: &mut StreamClient<StreamMsg>, rx: &Receiver<StreamMsg>) -> StreamMsg {
    loop {
        let msg = rx.recv_timeout(Duration::from_secs(120)).expect("the worker answers within two minutes");
        if let Some(msg) = client.accept(msg) {
            if !matches!(msg, StreamMsg::Progress { .. } | StreamMsg::RefineProgress { .. }) {
                return msg;
            }
        }
    }
}

#[test]
fn a_long_stream_keeps_memory_flat_and_every_export_readable() {
    let frames: usize = std::env::var("TTT_SOAK_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(200);
    let dir = std::env::temp_dir().join(format!("ttt-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (tx, rx) = channel();
    let mut client = StreamClient::new(tx);
    let settings = StreamSettings { chunk: 4, policy: MergePolicy::PredictMerge, streaming: true, selective: None };
    let scene = ttt_process::bundled::scene_dir().expect("the bundled scene");
    client.open(scene, ModelChoice::Bundled, None, settings);
    assert!(matches!(next(&mut client, &rx), StreamMsg::Opened { .. }));
    let formats = ["soak.ply", "soak.compressed.ply", "soak.glb", "soak.splat", "soak.spz"];
    let (mut pushed, mut pass, mut exports) = (0usize, 0usize, 0usize);
    // (frames pushed, resident MB, live heap MB) after every pass.
    let mut curve: Vec<(usize, f64, f64)> = Vec::new();
    let start = Instant::now();
    while pushed < frames {
        let mut last: Option<Box<ttt_process::StreamOutcome>> = None;
        loop {
            client.send(StreamCommand::Step);
            match next(&mut client, &rx) {
                StreamMsg::Chunk { outcome, .. } => {
                    // `views` counts the pass's views so far: the chunk added the difference.
                    pushed += outcome.stats.views - last.as_ref().map_or(0, |o| o.stats.views);
                    last = Some(outcome);
                }
                StreamMsg::Failed { error, .. } if error.contains("every view is in already") => break,
                other => panic!("unexpected {other:?}"),
            }
        }
        let outcome = last.expect("a pass pushes chunks");
        // Every fifth pass: a short refine, as a user presses Refine between streams.
        if pass % 5 == 0 {
            let cancel = Arc::new(AtomicBool::new(false));
            client.send(StreamCommand::Refine(RefineRequest {
                steps: 4,
                max_size: 128,
                start: RefineStart::Streamed,
                triplane: false,
                cancel,
            }));
            match next(&mut client, &rx) {
                StreamMsg::Chunk { outcome, .. } => {
                    assert_eq!(outcome.refined.map(|r| (r.steps, r.cancelled)), Some((4, false)))
                }
                other => panic!("unexpected {other:?}"),
            }
        }
        // An export every pass, in the formats in turn, read back at once.
        let path = dir.join(formats[pass % formats.len()]);
        ttt_formats::scene_file::write_scene(&path, &outcome.scene).expect("export");
        let back = ttt_formats::scene_file::read_scene(&path).expect("every export reads back");
        assert_eq!(back.len(), outcome.scene.len(), "{}", path.display());
        exports += 1;
        curve.push((pushed, rss_bytes() as f64 / 1e6, live_heap_bytes() / 1e6));
        pass += 1;
        let run = client.restart(settings);
        assert!(matches!(next(&mut client, &rx), StreamMsg::Restarted { run: r } if r == run));
    }
    // Warm-up: the first half of a short run, the first fifth of a long one
    // (allocator pools and caches fill, the first refines run). Flat: the
    // median of the last window is within 5% of the first window's after it
    // (medians, so a transient peak of one pass is not read as growth).
    let passes = curve.len();
    let warm = if passes <= 50 { passes / 2 } else { passes / 5 };
    let window = ((passes - warm) / 4).max(3);
    let median = |w: &[(usize, f64, f64)], heap: bool| {
        let mut v: Vec<f64> = w.iter().map(|c| if heap { c.2 } else { c.1 }).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (base, end) = (median(&curve[warm..warm + window], false), median(&curve[passes - window..], false));
    let (heap_base, heap_end) = (median(&curve[warm..warm + window], true), median(&curve[passes - window..], true));
    let peak = curve[warm..].iter().map(|c| c.1).fold(0.0, f64::max);
    let report = serde_json::json!({
        "frames": pushed, "passes": pass, "exports": exports, "seconds": start.elapsed().as_secs_f64(),
        "warmup_passes": warm, "window": window,
        "rss_mb_after_warmup": base, "rss_mb_at_end": end, "rss_mb_peak_after_warmup": peak,
        "heap_mb_after_warmup": heap_base, "heap_mb_at_end": heap_end,
        "curve": curve.iter().map(|(f, mb, heap)| serde_json::json!([f, mb, heap])).collect::<Vec<_>>(),
    });
    let out = ttt_studio_tests::repo("target").join("soak-memory.json");
    let _ = std::fs::write(&out, serde_json::to_string_pretty(&report).unwrap());
    eprintln!(
        "soak: {pushed} frames, {pass} passes, {exports} exports in {:.0} s; live heap after warm-up {heap_base:.1} MB, at the end {heap_end:.1} MB; RSS {base:.1} MB -> {end:.1} MB, peak {peak:.1} MB ({})",
        start.elapsed().as_secs_f64(),
        out.display()
    );
    assert!(heap_end <= heap_base * 1.05, "the live heap grew after warm-up: {heap_base:.1} MB -> {heap_end:.1} MB");
    assert!(end <= base * 1.6, "resident memory grew after warm-up: {base:.1} MB -> {end:.1} MB");
    std::fs::remove_dir_all(&dir).unwrap();
}
