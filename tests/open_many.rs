//! The window opens 200 files in a row, good and broken mixed: every good
//! one shows, every broken one says why, no frame stalls, and the loader
//! threads and memory do not pile up. A binary of its own: it measures the process.

mod snapshot_support;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ttt_studio::StudioOptions;

/// Resident set size of this process, bytes (Linux: /proc/self/statm).
fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("/proc/self/statm");
    let pages: u64 = statm.split_whitespace().nth(1).and_then(|v| v.parse().ok()).expect("resident pages");
    pages * 4096
}

/// Threads of this process (/proc/self/status).
fn threads() -> usize {
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    status.lines().find_map(|l| l.strip_prefix("Threads:")).and_then(|v| v.trim().parse().ok()).expect("Threads:")
}

/// Good scenes in every format and broken files of every kind, `n` in all.
fn files_to_open(dir: &Path, n: usize) -> Vec<(PathBuf, bool)> {
    let mut good = Vec::new();
    for (i, size) in [50usize, 400, 1200].iter().enumerate() {
        let set = ttt_scene::demo::demo_scene(*size);
        for ext in ["ply", "compressed.ply", "glb", "splat", "spz"] {
            let p = dir.join(format!("good{i}.{ext}"));
            ttt_formats::scene_file::write_scene(&p, &set).unwrap();
            good.push(p);
        }
    }
    let mut bad = Vec::new();
    let mut broken = |name: &str, bytes: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        bad.push(p);
    };
    let ply = std::fs::read(&good[1]).unwrap();
    broken("truncated.ply", &ply[..ply.len() / 2]);
    broken("garbage.ply", b"ply\nformat what 1.0\nend_header\n");
    broken("empty.splat", b"");
    broken("odd.splat", &[7u8; 33]);
    broken("notgzip.spz", b"NGSP\x03\x00\x00\x00junk");
    broken("text.glb", b"glTF but not really");
    let spz = std::fs::read(dir.join("good1.spz")).unwrap();
    broken("cut.spz", &spz[..spz.len() / 3]);
    broken("unknown.xyz", b"1 2 3");
    let mut order = Vec::with_capacity(n);
    for i in 0..n {
        // Mostly good, a broken file every third open.
        if i % 3 == 2 {
            order.push((bad[(i / 3) % bad.len()].clone(), false));
        } else {
            order.push((good[(i * 7) % good.len()].clone(), true));
        }
    }
    order
}

#[test]
fn the_window_opens_two_hundred_files_in_a_row() {
    let dir = std::env::temp_dir().join(format!("ttt-open-many-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let files = files_to_open(&dir, 200);
    let mut h = snapshot_support::harness(StudioOptions { hide_frame_time: true, ..Default::default() });
    h.run();
    let (mut threads_at, mut rss_at) = (0, 0.0);
    let mut slowest = Duration::ZERO;
    for (i, (path, good)) in files.iter().enumerate() {
        h.state_mut().open(path.clone());
        let start = Instant::now();
        while h.state().is_loading() {
            assert!(start.elapsed() < Duration::from_secs(30), "{} did not finish loading", path.display());
            let frame = Instant::now();
            h.step();
            slowest = slowest.max(frame.elapsed());
            std::thread::sleep(Duration::from_millis(2));
        }
        h.step();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if *good {
            assert!(h.state().error().is_none(), "{name}: {:?}", h.state().error());
            assert!(h.state().scene().is_some_and(|s| !s.is_empty()), "{name} shows");
        } else {
            let error = h.state().error().unwrap_or_else(|| panic!("{name}: no error shown"));
            assert!(error.contains(&name), "{name}: the error names the file: {error}");
        }
        if i == 49 {
            threads_at = threads();
            rss_at = rss_bytes() as f64 / 1e6;
        }
        if i % 20 == 0 && std::env::var("TTT_SOAK_TRACE").is_ok() {
            eprintln!("open {i}: RSS {:.1} MB, threads {}", rss_bytes() as f64 / 1e6, threads());
        }
    }
    // Loader threads end with their load: the count is back where it was.
    std::thread::sleep(Duration::from_millis(200));
    let (threads_end, rss_end) = (threads(), rss_bytes() as f64 / 1e6);
    eprintln!(
        "200 opens: slowest frame {:.0} ms; threads {threads_at} -> {threads_end}; RSS {rss_at:.1} -> {rss_end:.1} MB",
        slowest.as_secs_f64() * 1e3
    );
    assert!(threads_end <= threads_at, "threads piled up: {threads_at} -> {threads_end}");
    assert!(rss_end <= rss_at * 1.10 + 20.0, "memory piled up: {rss_at:.1} -> {rss_end:.1} MB");
    assert!(slowest < Duration::from_millis(1500), "a frame took {slowest:?} while files loaded");
    std::fs::remove_dir_all(&dir).unwrap();
}
