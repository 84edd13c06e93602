//! The `ttt-studio` command line, run as a user would: exit codes and messages.

use std::path::{Path, PathBuf};

#[path = "cli_support.rs"]
mod cli_support;
use cli_support::{assert_clean_failure, fixture, scratch, stderr, studio};

/// A camera file with one frame looking at the origin from -z.
fn write_cameras(path: &Path, w: u32, h: u32) {
    let json = format!(
        r#"{{"frames":[{{"file_path":"a.png","w":{w},"h":{h},"fx":{f},"fy":{f},"cx":{cx},"cy":{cy},
        "w2c":[[1,0,0,0],[0,1,0,0.3],[0,0,1,7],[0,0,0,1]]}}]}}"#,
        f = 0.8 * w as f32,
        cx = w as f32 / 2.0,
        cy = h as f32 / 2.0
    );
    std::fs::write(path, json).unwrap();
}

fn demo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/demo.ply")
}

#[test]
fn render_writes_a_png_of_the_frame_size_on_both_backends() {
    let dir = scratch("render");
    let cams = dir.join("cams.json");
    write_cameras(&cams, 96, 64);
    let mut images = Vec::new();
    for backend in ["cpu", "gpu"] {
        let out = dir.join(format!("{backend}.png"));
        let o = studio(&[
            "render",
            "--scene",
            demo().to_str().unwrap(),
            "--cameras",
            cams.to_str().unwrap(),
            "--background",
            "1,1,1",
            "--backend",
            backend,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let img = image::open(&out).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (96, 64));
        images.push(img);
    }
    // The scene is visible (not all background) and both backends agree to within 8-bit rounding.
    assert!(images[0].pixels().filter(|p| p.0 != [255, 255, 255]).count() > 1000);
    let max = images[0].as_raw().iter().zip(images[1].as_raw()).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
    assert!(max <= 2, "cpu and gpu PNGs differ by {max}/255");
    // Every scene format renders: the same scene as .glb, and within their
    // quantisation as .splat (8-bit colour), .spz and .compressed.ply.
    for ext in ["glb", "splat", "spz", "compressed.ply"] {
        let scene = dir.join(format!("demo.{ext}"));
        assert!(studio(&["convert", demo().to_str().unwrap(), scene.to_str().unwrap()]).status.success());
        let out = dir.join(format!("{ext}.png"));
        let o = studio(&[
            "render",
            "--scene",
            scene.to_str().unwrap(),
            "--cameras",
            cams.to_str().unwrap(),
            "--background",
            "1,1,1",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{ext}: {}", stderr(&o));
        let img = image::open(&out).unwrap().to_rgb8();
        let max = images[0].as_raw().iter().zip(img.as_raw()).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
        let bound = if ext == "glb" { 2 } else { 40 };
        assert!(max <= bound, "the {ext} render differs from the PLY's by {max}/255");
        // And back to an INRIA PLY (a .ply input is read by its header: compressed or not).
        let back = dir.join(format!("{ext}.ply"));
        let o = studio(&["convert", scene.to_str().unwrap(), back.to_str().unwrap()]);
        assert!(o.status.success() && stderr(&o).contains("30000 Gaussians"), "{}", stderr(&o));
    }
    // --width alone keeps the aspect ratio.
    let out = dir.join("wide.png");
    let o = studio(&[
        "render",
        "--scene",
        demo().to_str().unwrap(),
        "--cameras",
        cams.to_str().unwrap(),
        "--width",
        "48",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(image::open(&out).unwrap().to_rgb8().dimensions(), (48, 32));
}

#[test]
fn convert_round_trips_exactly() {
    let dir = scratch("convert");
    let a = dir.join("a.ply");
    let b = dir.join("b.ply");
    assert!(studio(&["convert", demo().to_str().unwrap(), a.to_str().unwrap()]).status.success());
    assert!(studio(&["convert", a.to_str().unwrap(), b.to_str().unwrap()]).status.success());
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(demo()).unwrap());
}

/// A write that fails part-way (the file-size limit stands in for a full
/// disk: it binds root too, where a read-only folder does not) leaves the
/// previous file whole and no temporary file behind, in every format.
#[test]
fn a_write_that_fails_midway_keeps_the_previous_file() {
    let dir = scratch("midway");
    for name in ["out.ply", "out.compressed.ply", "out.glb", "out.splat", "out.spz"] {
        let out = dir.join(name);
        std::fs::write(&out, b"the previous export").unwrap();
        // 16 blocks of 512 bytes: far less than the demo scene in any format.
        let script = format!(
            "trap '' XFSZ; ulimit -f 16; exec '{}' convert '{}' '{}'",
            env!("CARGO_BIN_EXE_ttt-studio"),
            demo().display(),
            out.display()
        );
        let o = std::process::Command::new("sh").args(["-c", &script]).output().unwrap();
        assert_clean_failure(&o, &[name]);
        assert_eq!(std::fs::read(&out).unwrap(), b"the previous export", "{name} was damaged");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left.len(), 1, "{name}: a temporary file was left behind: {left:?}");
        std::fs::remove_file(&out).unwrap();
    }
}

#[test]
fn bad_input_fails_cleanly() {
    let dir = scratch("bad");
    let cams = dir.join("cams.json");
    write_cameras(&cams, 32, 32);
    let out = dir.join("o.png");
    let (c, o) = (cams.to_str().unwrap(), out.to_str().unwrap());
    let missing = dir.join("missing.ply");
    assert_clean_failure(
        &studio(&["render", "--scene", missing.to_str().unwrap(), "--cameras", c, "--out", o]),
        &["missing.ply"],
    );
    let not_ply = dir.join("not.ply");
    std::fs::write(&not_ply, "hello").unwrap();
    assert_clean_failure(&studio(&["convert", not_ply.to_str().unwrap(), o]), &["not.ply", "not a PLY"]);
    let broken = dir.join("broken.spz");
    std::fs::write(&broken, b"NGSP but not really").unwrap();
    assert_clean_failure(&studio(&["convert", broken.to_str().unwrap(), o]), &["broken.spz"]);
    let empty = dir.join("empty.ply");
    std::fs::write(&empty, "").unwrap();
    assert_clean_failure(&studio(&["convert", empty.to_str().unwrap(), o]), &["empty.ply", "empty"]);
    let d = demo();
    let demo = d.to_str().unwrap();
    assert_clean_failure(
        &studio(&["render", "--scene", demo, "--cameras", c, "--frame", "5", "--out", o]),
        &["cams.json", "no frame 5"],
    );
    let bad_json = dir.join("bad.json");
    std::fs::write(&bad_json, "{\"frames\": [{\"w\": 3}]}").unwrap();
    assert_clean_failure(
        &studio(&["render", "--scene", demo, "--cameras", bad_json.to_str().unwrap(), "--out", o]),
        &["bad.json", "missing field"],
    );
    assert_clean_failure(
        &studio(&["render", "--scene", demo, "--cameras", c, "--background", "2,0,0", "--out", o]),
        &["outside 0..1"],
    );
    assert_clean_failure(
        &studio(&["render", "--scene", demo, "--cameras", c, "--backend", "tpu", "--out", o]),
        &["tpu"],
    );
    let no_dir = dir.join("no/such/dir/o.png");
    assert_clean_failure(
        &studio(&["render", "--scene", demo, "--cameras", c, "--out", no_dir.to_str().unwrap()]),
        &["o.png"],
    );
    assert!(!out.exists(), "no output may be left behind by a failed run");
}

fn parity_fixture(name: &str) -> PathBuf {
    fixture(&format!("tttlrm-parity/{name}"))
}

#[test]
fn forward_reproduces_the_fixtures() {
    let dir = scratch("forward");
    for (name, weights) in [("full_sh0", "weights.pt"), ("ar_sh0", "weights.safetensors")] {
        let f = parity_fixture(name);
        let out = dir.join(format!("{name}.safetensors"));
        let o = studio(&[
            "forward",
            "--checkpoint",
            f.join(weights).to_str().unwrap(),
            "--config",
            f.join("config.json").to_str().unwrap(),
            "--inputs",
            f.join("inputs.safetensors").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let ours = candle_core::safetensors::load(&out, &candle_core::Device::Cpu).unwrap();
        let reference =
            candle_core::safetensors::load(f.join("outputs_ns_fp32.safetensors"), &candle_core::Device::Cpu).unwrap();
        assert_eq!(ours.len(), 5);
        for (key, r) in &reference {
            let a: Vec<f32> = ours[key].flatten_all().unwrap().to_vec1().unwrap();
            let b: Vec<f32> = r.flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(ours[key].dims(), r.dims(), "{key}");
            let worst = a.iter().zip(&b).map(|(x, r)| (x - r).abs() / (1e-4 + 1e-4 * r.abs())).fold(0.0, f32::max);
            assert!(worst <= 1.0, "{name} {key}: {worst} x the bound");
        }
    }
}

/// `ttt-studio geometry` with the StreamVGGT fixture's model and `args`.
fn geometry(args: &[&str]) -> std::process::Output {
    let f = fixture("streamvggt-parity");
    let (weights, config) = (f.join("weights.safetensors"), f.join("config.json"));
    let mut all = vec!["geometry", "--checkpoint", weights.to_str().unwrap(), "--config", config.to_str().unwrap()];
    all.extend(args);
    studio(&all)
}

/// `geometry` reproduces the StreamVGGT fixture from the command line, both modes.
#[test]
fn geometry_reproduces_the_streamvggt_fixture() {
    let dir = scratch("geometry");
    let f = fixture("streamvggt-parity");
    let reference = candle_core::safetensors::load(f.join("outputs.safetensors"), &candle_core::Device::Cpu).unwrap();
    for (mode, prefix) in [(None, "plain"), (Some("--streaming"), "stream")] {
        let out = dir.join(format!("{prefix}.safetensors"));
        let inputs = f.join("inputs.safetensors");
        let mut args = vec!["--inputs", inputs.to_str().unwrap(), "--out", out.to_str().unwrap()];
        args.extend(mode);
        let o = geometry(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let ours = candle_core::safetensors::load(&out, &candle_core::Device::Cpu).unwrap();
        assert_eq!(ours.len(), 7);
        for (key, t) in &ours {
            let r = &reference[&format!("{prefix}_{key}")];
            assert_eq!(t.dims(), r.dims(), "{key}");
            let a: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
            let b: Vec<f32> = r.flatten_all().unwrap().to_vec1().unwrap();
            let worst = a.iter().zip(&b).map(|(x, r)| (x - r).abs() / (1e-4 + 1e-4 * r.abs())).fold(0.0, f32::max);
            assert!(worst <= 1.0, "{prefix} {key}: {worst} x the bound");
        }
    }
    // IncVGGT's top-k (k = 1 of 4 frames) runs and changes the later frames only.
    let out = dir.join("topk.safetensors");
    let inputs = f.join("inputs.safetensors");
    let o = geometry(&[
        "--inputs",
        inputs.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--streaming",
        "--memory",
        "topk",
        "--k",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let ours = candle_core::safetensors::load(&out, &candle_core::Device::Cpu).unwrap();
    let frame = |t: &candle_core::Tensor, i: usize| -> Vec<f32> {
        t.get(0).unwrap().get(i).unwrap().flatten_all().unwrap().to_vec1().unwrap()
    };
    let worst = |key: &str, i: usize| {
        let (a, b) = (frame(&ours[key], i), frame(&reference[&format!("stream_{key}")], i));
        a.iter().zip(&b).map(|(x, r)| (x - r).abs() / (1e-4 + 1e-4 * r.abs())).fold(0.0, f32::max)
    };
    // Frames 0 to 2 see at most 2 cached frames either way; frame 3 sees 2 of the 3.
    for key in ["pose_enc", "depth", "world_points"] {
        assert!((0..3).all(|i| worst(key, i) <= 1.0), "{key}");
    }
    assert!(worst("pose_enc", 3) > 1.0, "frame 3 attends to fewer frames: its pose changes");
    assert_clean_failure(
        &geometry(&["--inputs", inputs.to_str().unwrap(), "--out", out.to_str().unwrap(), "--memory", "topk"]),
        &["--streaming"],
    );
    // Images whose size is not a multiple of the patch size are refused by name.
    let bad = dir.join("bad.safetensors");
    let images =
        candle_core::Tensor::zeros((1, 3, 100, 100), candle_core::DType::F32, &candle_core::Device::Cpu).unwrap();
    candle_core::safetensors::save(&std::collections::HashMap::from([("images".to_string(), images)]), &bad).unwrap();
    let out = dir.join("o.safetensors");
    let o = geometry(&["--inputs", bad.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_clean_failure(&o, &["100x100", "multiples of the patch size 14"]);
    assert!(!out.exists());
}

/// `geometry --input DIR`: cameras for an unposed folder, as a dataset the readers open
/// (with the fixture's random weights: this checks the plumbing, not the poses).
#[test]
fn geometry_estimates_cameras_for_an_unposed_folder() {
    let dir = scratch("geometry-folder");
    let images = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes/procedural-objects/images");
    let out = dir.join("posed");
    let o = geometry(&[
        "--input",
        images.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--streaming",
        "--memory",
        "topk",
        "--k",
        "3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let dataset = ttt_datasets::open_dataset(&out.join("opencv_cameras.json")).expect("the written cameras open");
    assert_eq!(dataset.frames.len(), 12);
    for frame in &dataset.frames {
        assert!(frame.image_path.is_file(), "{}", frame.image_path.display());
        let own = image::image_dimensions(&frame.image_path).unwrap();
        assert_eq!((frame.camera.width, frame.camera.height), own, "the images' own size");
        let k = frame.camera.intrinsics;
        // The principal point maps back to the image's centre (the crop is centred, the model's is too).
        assert!((k.cx - own.0 as f32 / 2.0).abs() < 1.0 && (k.cy - own.1 as f32 / 2.0).abs() < 1.0, "{k:?}");
    }
    let depth = std::fs::read(out.join("depth/000.npy")).unwrap();
    assert!(depth.starts_with(b"\x93NUMPY") && depth.len() > 70 * 112 * 4);
    let cloud = std::fs::read(out.join("points.ply")).unwrap();
    assert!(cloud.starts_with(b"ply\n") && String::from_utf8_lossy(&cloud[..300]).contains("property uchar red"));
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = geometry(&["--input", empty.to_str().unwrap(), "--out", dir.join("o").to_str().unwrap()]);
    assert_clean_failure(&o, &["empty", "no .png or .jpg images"]);
}

/// `reconstruct` on a folder without cameras estimates them with the geometry model first
/// (the fixture's random weights: this checks the plumbing, not the cameras' quality).
#[test]
fn reconstruct_estimates_the_cameras_of_an_unposed_folder() {
    let dir = scratch("reconstruct-unposed");
    let images = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes/procedural-objects/images");
    let out = dir.join("scene.ply");
    let o = studio(&["reconstruct", "--input", images.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_clean_failure(&o, &["--geometry-checkpoint"]);
    let f = fixture("streamvggt-parity");
    let o = studio(&[
        "reconstruct",
        "--input",
        images.to_str().unwrap(),
        "--geometry-checkpoint",
        f.join("weights.safetensors").to_str().unwrap(),
        "--geometry-config",
        f.join("config.json").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let cams: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("scene.cameras/opencv_cameras.json")).unwrap()).unwrap();
    assert_eq!(cams["frames"].as_array().unwrap().len(), 12);
    assert!(!ttt_formats::scene_file::read_scene(&out).unwrap().is_empty());
}

/// `stream-bench`: the records a plot needs; the full cache grows, top-k and the window stay flat.
#[test]
fn stream_bench_records_every_frame() {
    let dir = scratch("stream-bench");
    let f = fixture("streamvggt-parity");
    let run = |memory: &str| -> Vec<serde_json::Value> {
        let out = dir.join(format!("{memory}.json"));
        let o = studio(&[
            "stream-bench",
            "--frames",
            "10",
            "--memory",
            memory,
            "--k",
            "2",
            "--checkpoint",
            f.join("weights.safetensors").to_str().unwrap(),
            "--config",
            f.join("config.json").to_str().unwrap(),
            "--size",
            "42x56",
            "--json",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        doc["frames"].as_array().unwrap().clone()
    };
    let state = |records: &[serde_json::Value], i: usize| records[i]["state_bytes"].as_u64().unwrap();
    let full = run("full");
    assert_eq!(full.len(), 10);
    for r in &full {
        for key in ["frame", "latency_ms", "state_bytes", "gflop", "rss_bytes"] {
            assert!(r.get(key).is_some_and(|v| v.is_number()), "{key} in {r}");
        }
    }
    // Every frame adds the same: one slot per global layer, four camera passes.
    let step = state(&full, 1) - state(&full, 0);
    assert!(step > 0 && (1..10).all(|i| state(&full, i) - state(&full, i - 1) == step), "linear growth");
    for memory in ["topk", "window"] {
        let r = run(memory);
        assert_eq!(state(&r, 9), state(&r, 7), "{memory}: flat once k + 1 frames (and the camera tokens) are held");
        assert!(state(&r, 9) < state(&full, 9));
        let gflop = |i: usize| r[i]["gflop"].as_f64().unwrap();
        assert!((gflop(9) - gflop(7)).abs() < 1e-9, "{memory}: the work per frame stays flat");
    }
}

/// `stream-bench --against-full`: a bounded cache's answers equal the full cache's until it
/// first drops a frame, then drift; `--shared` and a folder of images are accepted.
#[test]
fn stream_bench_measures_the_drift_from_the_full_cache() {
    let dir = scratch("stream-bench-drift");
    let f = fixture("streamvggt-parity");
    let images = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes/procedural-objects/images");
    let run = |extra: &[&str]| -> std::process::Output {
        let out = dir.join("drift.json");
        let mut args = vec![
            "stream-bench",
            "--frames",
            "6",
            "--k",
            "1",
            "--checkpoint",
            f.join("weights.safetensors").to_str().unwrap(),
            "--config",
            f.join("config.json").to_str().unwrap(),
            "--size",
            "42x56",
            "--frames-dir",
            images.to_str().unwrap(),
            "--json",
            out.to_str().unwrap(),
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        studio(&args)
    };
    let o = run(&["--memory", "full", "--against-full"]);
    assert_clean_failure(&o, &["--against-full", "topk or window"]);
    let o = run(&["--memory", "window", "--shared"]);
    assert_clean_failure(&o, &["--shared", "--memory topk"]);
    for memory in [&["--memory", "topk", "--shared"][..], &["--memory", "topk"], &["--memory", "window"]] {
        let o = run(&[memory, &["--against-full"]].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stderr(&o).contains("drift from the full cache"), "{}", stderr(&o));
        let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("drift.json")).unwrap()).unwrap();
        let frames = doc["frames"].as_array().unwrap();
        let drift = |i: usize, key: &str| frames[i][key].as_f64().unwrap();
        // k = 1: frames 0 and 1 see everything the full cache holds; frame 2 attends to two of three.
        for key in ["depth_drift", "points_drift", "rotation_drift_deg", "translation_drift"] {
            assert_eq!(drift(0, key), 0.0, "{memory:?} {key}");
            assert_eq!(drift(1, key), 0.0, "{memory:?} {key}");
        }
        assert!((2..6).any(|i| drift(i, "points_drift") > 0.0), "{memory:?}: pruning changes the answer");
    }
}

/// tttLRM's stream under a budget: its state (fast weights, kept virtual views, Gaussians)
/// stops growing once the budget is full; stream-plot draws the runs together.
#[test]
fn stream_bench_bounds_the_fast_weight_stream_and_plots_the_runs() {
    let dir = scratch("stream-bench-fw");
    let out = dir.join("fw.json");
    let o = studio(&[
        "stream-bench",
        "--frames",
        "12",
        "--memory",
        "fast-weights",
        "--max-virtual",
        "4",
        "--json",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let r = doc["frames"].as_array().unwrap();
    assert_eq!(r.len(), 12);
    let num = |i: usize, k: &str| r[i][k].as_f64().unwrap();
    assert_eq!(num(11, "virtual_views"), 4.0);
    assert!(num(2, "state_bytes") < num(3, "state_bytes"), "grows while the budget fills");
    assert_eq!(num(11, "state_bytes"), num(5, "state_bytes"), "flat once it is full");
    assert!(num(11, "gflop") > 0.0 && (num(11, "gflop") - num(6, "gflop")).abs() < 1e-9);
    assert_eq!(num(0, "fast_weight_bytes"), num(11, "fast_weight_bytes"));
    let png = dir.join("plot.png");
    let o = studio(&["stream-plot", "--json", out.to_str().unwrap(), "--out", png.to_str().unwrap(), "--width", "900"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (900, 360));
    let o =
        studio(&["stream-plot", "--json", dir.join("missing.json").to_str().unwrap(), "--out", png.to_str().unwrap()]);
    assert_clean_failure(&o, &["missing.json"]);
}

#[test]
fn forward_rejects_bad_inputs() {
    let dir = scratch("forward-bad");
    let f = parity_fixture("full_sh0");
    let (w, c) = (f.join("weights.safetensors"), f.join("config.json"));
    let out = dir.join("o.safetensors");
    let run = |inputs: &Path, weights: &Path, config: &Path| {
        studio(&[
            "forward",
            "--checkpoint",
            weights.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
            "--inputs",
            inputs.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    // An inputs file without virtual views' indices.
    let mut t = candle_core::safetensors::load(f.join("inputs.safetensors"), &candle_core::Device::Cpu).unwrap();
    t.remove("virtual_input_indices");
    let partial = dir.join("partial.safetensors");
    candle_core::safetensors::save(&t, &partial).unwrap();
    assert_clean_failure(&run(&partial, &w, &c), &["partial.safetensors", "virtual_input_indices"]);
    // Weights of another model: the tensor, the expected and the found shape.
    let other = parity_fixture("ar_sh0").join("weights.safetensors");
    assert_clean_failure(
        &run(&f.join("inputs.safetensors"), &other, &c),
        &["blocks.0.module_list.1.f.w0", "expected [1, 64, 128]", "[1, 64, 256]"],
    );
    // Not a checkpoint, not a config.
    assert_clean_failure(&run(&f.join("inputs.safetensors"), &c, &c), &["config.json"]);
    let bad_cfg = dir.join("bad.yaml");
    std::fs::write(&bad_cfg, "model: [1, 2").unwrap();
    assert_clean_failure(&run(&f.join("inputs.safetensors"), &w, &bad_cfg), &["bad.yaml", "YAML"]);
    assert!(!out.exists());
}

/// Without the `mpi` feature `--distributed` says how to get a build that has it.
#[cfg(not(feature = "mpi"))]
#[test]
fn distributed_needs_a_build_with_mpi() {
    let f = fixture("tttlrm-parity/full_sh0");
    let o = studio(&[
        "forward",
        "--checkpoint",
        f.join("weights.safetensors").to_str().unwrap(),
        "--config",
        f.join("config.json").to_str().unwrap(),
        "--inputs",
        f.join("inputs.safetensors").to_str().unwrap(),
        "--out",
        scratch("no-mpi").join("o.safetensors").to_str().unwrap(),
        "--distributed",
    ]);
    assert_clean_failure(&o, &["--distributed", "--features mpi"]);
}
