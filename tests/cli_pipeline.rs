//! `reconstruct`, `eval`, `cameras` and `convert` from the command line, on the
//! real capture (read in place) and on small synthetic folders for bad input.

use std::path::{Path, PathBuf};

#[path = "cli_support.rs"]
mod cli_support;
use cli_support::{assert_clean_failure, fixture, scratch, shared_data, stderr, studio};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn checkpoint() -> PathBuf {
    fixture("tttlrm-parity/full_sh0/weights.safetensors")
}

#[test]
fn reconstruct_then_eval_on_the_figurine() {
    let dir = scratch("recon");
    let Some(input) = shared_data("colmap-figurine") else { return };
    let scene = dir.join("scene.ply");
    let o = studio(&[
        "reconstruct",
        "--input",
        s(&input),
        "--checkpoint",
        s(&checkpoint()),
        "--views",
        "12",
        "--out",
        s(&scene),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("23 frames"), "{}", stderr(&o));
    let set = ttt_formats::ply::read_ply(&scene).unwrap();
    assert_eq!(set.len(), 12 * 32 * 48);

    // eval with the checkpoint reconstructs the same way and scores the 3 held-out views.
    let metrics = dir.join("metrics.json");
    let renders = dir.join("renders");
    let o = studio(&[
        "eval",
        "--input",
        s(&input),
        "--checkpoint",
        s(&checkpoint()),
        "--views",
        "12",
        "--json",
        s(&metrics),
        "--renders",
        s(&renders),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&metrics).unwrap()).unwrap();
    let views = m["views"].as_array().unwrap();
    let names: Vec<&str> = views.iter().map(|v| v["image"].as_str().unwrap()).collect();
    assert_eq!(names, ["DSC_5283.jpg", "DSC_5291.jpg", "DSC_5299.jpg"]);
    assert_eq!(m["gaussians"], 12 * 32 * 48);
    assert_eq!(m["input_views"].as_array().unwrap().len(), 12);
    let mean = m["mean"]["psnr"].as_f64().unwrap();
    let by_hand = views.iter().map(|v| v["psnr"].as_f64().unwrap()).sum::<f64>() / 3.0;
    assert!((mean - by_hand).abs() < 1e-9 && mean.is_finite());
    assert!(views.iter().all(|v| (-1.0..=1.0).contains(&v["ssim"].as_f64().unwrap())));
    assert!(m["timings"]["model_s"].as_f64().unwrap() > 0.0);
    assert!(renders.join("DSC_5291_render.png").is_file() && renders.join("DSC_5291_truth.png").is_file());

    // eval --scene scores the written scene on the same views: the same numbers.
    let again = dir.join("again.json");
    let o = studio(&["eval", "--input", s(&input), "--scene", s(&scene), "--resolution", "32x48", "--json", s(&again)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let a: serde_json::Value = serde_json::from_slice(&std::fs::read(&again).unwrap()).unwrap();
    assert!((a["mean"]["psnr"].as_f64().unwrap() - mean).abs() < 1e-3, "{} vs {mean}", a["mean"]["psnr"]);
}

#[test]
fn streaming_options_and_formats() {
    let dir = scratch("stream");
    let Some(input) = shared_data("colmap-figurine") else { return };
    for (merge, out) in [("regenerate", "r.glb"), ("predict-merge", "p.splat")] {
        let out = dir.join(out);
        let o = studio(&[
            "reconstruct",
            "--input",
            s(&input),
            "--checkpoint",
            s(&checkpoint()),
            "--views",
            "8",
            "--chunk",
            "4",
            "--merge",
            merge,
            "--schedule",
            "ar",
            "--virtual-views",
            "4",
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "{merge}: {}", stderr(&o));
        let set = ttt_formats::scene_file::read_scene(&out).unwrap();
        assert_eq!(set.len(), 4 * 32 * 48, "{merge}");
    }
}

#[test]
fn cameras_converts_colmap_to_opencv_cameras_json() {
    let Some(input) = shared_data("colmap-figurine") else { return };
    let dir = scratch("cameras");
    let out = dir.join("opencv_cameras.json");
    let o = studio(&["cameras", "--input", s(&input), "--out", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let back = ttt_datasets::open_dataset(&out).unwrap();
    let colmap = ttt_datasets::open_dataset(&input).unwrap();
    assert_eq!(back.frames.len(), 23);
    for (a, b) in back.frames.iter().zip(&colmap.frames) {
        assert_eq!(std::fs::canonicalize(&a.image_path).unwrap(), std::fs::canonicalize(&b.image_path).unwrap());
        assert_eq!(a.camera, b.camera);
    }
}

#[test]
fn convert_between_all_scene_formats() {
    let dir = scratch("formats");
    let demo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/demo.ply");
    let (glb, splat, ply, ply2) = (dir.join("a.glb"), dir.join("a.splat"), dir.join("b.ply"), dir.join("c.ply"));
    for (a, b) in [(&demo, &glb), (&glb, &ply), (&ply, &splat), (&splat, &ply2)] {
        let o = studio(&["convert", s(a), s(b)]);
        assert!(o.status.success(), "{} -> {}: {}", a.display(), b.display(), stderr(&o));
    }
    let original = ttt_formats::ply::read_ply(&demo).unwrap();
    let via_glb = ttt_formats::ply::read_ply(&ply).unwrap();
    assert_eq!(via_glb.sh_degree, original.sh_degree);
    assert_eq!(via_glb.means, original.means);
    let via_splat = ttt_formats::ply::read_ply(&ply2).unwrap();
    assert_eq!(via_splat.sh_degree, 0);
    assert_eq!(via_splat.len(), original.len());
    assert_clean_failure(&studio(&["convert", s(&demo), s(&dir.join("a.obj"))]), &["a.obj", "unknown scene format"]);
    std::fs::write(dir.join("bad.splat"), [0u8; 31]).unwrap();
    assert_clean_failure(&studio(&["convert", s(&dir.join("bad.splat")), s(&ply)]), &["bad.splat", "32-byte"]);
}

fn png(path: &Path, w: u32, h: u32) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::RgbImage::from_pixel(w, h, image::Rgb([200, 100, 50])).save(path).unwrap();
}

/// A 9-frame opencv_cameras.json folder of 48x32 images around the origin.
fn synthetic(dir: &Path) -> serde_json::Value {
    let frames: Vec<serde_json::Value> = (0..9)
        .map(|i| {
            let a = i as f32 * 0.4;
            let cam = ttt_scene::Camera::look_at(48, 32, 0.8, glam::Vec3::new(3.0 * a.cos(), 0.5, 3.0 * a.sin()), glam::Vec3::ZERO, glam::Vec3::NEG_Y);
            png(&dir.join(format!("images/{i}.png")), 48, 32);
            let k = cam.intrinsics;
            serde_json::json!({"file_path": format!("images/{i}.png"), "w": 48, "h": 32, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                "w2c": cam.w2c.transpose().to_cols_array_2d()})
        })
        .collect();
    serde_json::json!({ "frames": frames })
}

#[test]
fn bad_datasets_fail_cleanly_naming_the_file() {
    let dir = scratch("bad-datasets");
    let out = dir.join("scene.ply");
    let run = |input: &Path| {
        studio(&["reconstruct", "--input", s(input), "--checkpoint", s(&checkpoint()), "--out", s(&out)])
    };
    let good = synthetic(&dir);
    let cams = dir.join("opencv_cameras.json");
    let write = |v: &serde_json::Value| std::fs::write(&cams, serde_json::to_string(v).unwrap()).unwrap();
    write(&good);
    let o = run(&dir);
    assert!(o.status.success(), "the good synthetic folder must work: {}", stderr(&o));
    std::fs::remove_file(&out).unwrap();

    // A folder with no recognisable format.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert_clean_failure(&run(&empty), &["empty", "no recognisable dataset"]);
    // Missing image.
    let mut v = good.clone();
    v["frames"][3]["file_path"] = "images/gone.png".into();
    write(&v);
    assert_clean_failure(&run(&dir), &["gone.png", "missing"]);
    // Image size disagreeing with its camera.
    let mut v = good.clone();
    v["frames"][2]["w"] = 50.into();
    write(&v);
    assert_clean_failure(&run(&dir), &["2.png", "48x32", "50x32"]);
    // Singular and non-finite poses.
    let mut v = good.clone();
    v["frames"][4]["w2c"][2] = serde_json::json!([0.0, 0.0, 0.0, 3.0]);
    write(&v);
    assert_clean_failure(&run(&dir), &["opencv_cameras.json", "frame 4", "determinant"]);
    // 1e39 overflows float32: the pose is not finite.
    let mut v = good.clone();
    v["frames"][1]["w2c"][0][3] = serde_json::json!(1e39);
    write(&v);
    assert_clean_failure(&run(&dir), &["opencv_cameras.json", "frame 1", "non-finite"]);
    // Empty and malformed camera files.
    std::fs::write(&cams, "").unwrap();
    assert_clean_failure(&run(&dir), &["opencv_cameras.json", "not a valid"]);
    std::fs::write(&cams, "{\"frames\": [{\"w\": 3}]}").unwrap();
    assert_clean_failure(&run(&dir), &["opencv_cameras.json", "missing field"]);
    // A transforms.json with a non-finite pose (JSON null).
    let t = dir.join("t");
    png(&t.join("a.png"), 8, 8);
    std::fs::write(t.join("transforms.json"), r#"{"fl_x": 8, "frames": [{"file_path": "a.png", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,null],[0,0,0,1]]}]}"#).unwrap();
    assert_clean_failure(&run(&t), &["transforms.json", "frame 0", "non-finite"]);
    // Options the pipeline cannot use.
    write(&good);
    assert_clean_failure(
        &studio(&[
            "reconstruct",
            "--input",
            s(&dir),
            "--checkpoint",
            s(&checkpoint()),
            "--resolution",
            "30x48",
            "--out",
            s(&out),
        ]),
        &["30", "patch size 8"],
    );
    assert!(!out.exists(), "a failed run must not leave a scene behind");
    // Without --checkpoint the bundled model runs.
    let o = studio(&["reconstruct", "--input", s(&dir), "--out", s(&out)]);
    assert!(o.status.success() && stderr(&o).contains("bundled"), "{}", stderr(&o));
}

#[test]
fn refine_from_colmap_points_and_after_reconstruct() {
    let dir = scratch("refine");
    let Some(input) = shared_data("colmap-figurine") else { return };
    let (out, json) = (dir.join("refined.ply"), dir.join("refine.json"));
    let o = studio(&[
        "refine",
        "--input",
        s(&input),
        "--from-points",
        "--steps",
        "40",
        "--resolution",
        "64x96",
        "--json",
        s(&json),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let (before, after) = (m["mean"]["psnr_before"].as_f64().unwrap(), m["mean"]["psnr_after"].as_f64().unwrap());
    // The filled start is at 12.5 dB already; 40 steps add about 2 (when written).
    assert!(after > before + 1.0 && after > 13.5, "{before} -> {after}");
    assert_eq!(m["steps"], 40);
    // From points: fill points beside COLMAP's 1,443, and SH degree 1 unless asked.
    assert!(stderr(&o).contains("1443 sparse points and "), "{}", stderr(&o));
    assert!(m["gaussians"]["before"].as_u64().unwrap() > 1443 + 500, "{}", m["gaussians"]);
    assert_eq!(m["sh_degree"], 1);
    // At 96 px the fill is the volume draws alone (the sweep's patch is too coarse there).
    assert_eq!(m["fill"]["sweep_share"].as_f64(), Some(0.0), "{}", m["fill"]);
    assert_eq!(m["fill"]["points"].as_u64(), Some(m["gaussians"]["before"].as_u64().unwrap() - 1443));
    // The opacity regulariser and the per-view exposures are on by default.
    assert_eq!(m["opacity_reg"].as_f64(), Some(ttt_train::refine::OPACITY_REG));
    assert_eq!((m["seed"].as_u64(), m["exposure_lr"].as_f64()), (Some(0), Some(ttt_train::refine::EXPOSURE_LR)));
    let exposures = m["exposures"].as_array().unwrap();
    assert_eq!(exposures.len() as u64, m["input_views"].as_u64().unwrap(), "one exposure per input view");
    assert!(exposures.iter().any(|e| e["gain"] != serde_json::json!([0.0, 0.0, 0.0])), "40 steps move them");
    assert_eq!(ttt_formats::ply::read_ply(&out).unwrap().len(), m["gaussians"]["after"].as_u64().unwrap() as usize);
    // Fill points from the depth sweep alone; a share outside [0, 1] is refused by name.
    let (swept, swept_ply) = (dir.join("swept.json"), dir.join("swept.ply"));
    let args = [
        "refine",
        "--input",
        s(&input),
        "--from-points",
        "--fill-points",
        "2000",
        "--steps",
        "0",
        "--out",
        s(&swept_ply),
    ];
    let o = studio(
        &[&args[..], &["--resolution", "64x96", "--fill-sweep", "1", "--exposure-lr", "0", "--json", s(&swept)]]
            .concat(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&swept).unwrap()).unwrap();
    // --exposure-lr 0 turns the exposures off.
    assert_eq!(m["exposures"].as_array().map(Vec::len), Some(0), "{}", m["exposures"]);
    assert!(m["gaussians"]["before"].as_u64().unwrap() > 1443 + 200, "{}", m["gaussians"]);
    assert_eq!(m["fill"]["sweep_share"].as_f64(), Some(1.0));
    // At 256 to 511 px the sweep takes half by default, at 512 none.
    for (size, share) in [(256, ttt_train::fill::SWEEP_SHARE), (512, 0.0)] {
        let o = studio(&[&args[..], &["--max-size", &size.to_string(), "--json", s(&swept)]].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&swept).unwrap()).unwrap();
        assert_eq!(m["resolution"]["width"], size);
        assert_eq!(m["fill"]["sweep_share"].as_f64(), Some(f64::from(share)), "{size} px: {}", m["fill"]);
    }
    let o = studio(&[&args[..], &["--fill-sweep", "1.5"]].concat());
    assert!(!o.status.success() && stderr(&o).contains("--fill-sweep"), "{}", stderr(&o));
    let o = studio(&[&args[..], &["--opacity-reg=-1"]].concat());
    assert!(!o.status.success() && stderr(&o).contains("--opacity-reg"), "{}", stderr(&o));
    let o = studio(&[&args[..], &["--exposure-lr", "nan"]].concat());
    assert!(!o.status.success() && stderr(&o).contains("--exposure-lr"), "{}", stderr(&o));
    // Refining the refined scene again starts where it ended.
    let again = dir.join("again.ply");
    let o = studio(&[
        "refine",
        "--input",
        s(&input),
        "--scene",
        s(&out),
        "--steps",
        "2",
        "--resolution",
        "64x96",
        "--out",
        s(&again),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // --refine after the model.
    let rec = dir.join("rec.ply");
    let o = studio(&[
        "reconstruct",
        "--input",
        s(&input),
        "--checkpoint",
        s(&checkpoint()),
        "--views",
        "4",
        "--refine",
        "3",
        "--out",
        s(&rec),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("refined 3 steps"), "{}", stderr(&o));
    // A dataset without sparse points cannot start from them.
    let syn = dir.join("syn");
    let cams = synthetic(&syn);
    std::fs::write(syn.join("opencv_cameras.json"), serde_json::to_string(&cams).unwrap()).unwrap();
    assert_clean_failure(
        &studio(&["refine", "--input", s(&syn), "--from-points", "--out", s(&dir.join("x.ply"))]),
        &["no sparse points"],
    );
    assert_clean_failure(&studio(&["refine", "--input", s(&syn), "--out", s(&dir.join("x.ply"))]), &["--scene"]);
}

#[test]
fn train_resume_and_model_card_from_the_command_line() {
    let dir = scratch("train");
    let mut cfg = ttt_model::ModelConfig::new(32, 1, 16, 32, 1);
    cfg.image_size = Some((16, 24));
    let cfg_path = dir.join("tiny.json");
    std::fs::write(&cfg_path, serde_json::to_string(&cfg.to_json()).unwrap()).unwrap();
    let ckpt = dir.join("ckpt");
    let o = studio(&[
        "train",
        "--out",
        s(&ckpt),
        "--config",
        s(&cfg_path),
        "--steps",
        "2",
        "--save-every",
        "1",
        "--input-views",
        "4",
        "--target-views",
        "2",
        "--procedural",
        "captures",
        "--point-loss",
        "0.01",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["model.safetensors", "config.json", "optimizer.safetensors", "train_state.json", "MODEL_CARD.md"] {
        assert!(ckpt.join(f).is_file(), "{f} missing");
    }
    // A second run without --resume refuses to overwrite; with it, continues and adds a row.
    assert_clean_failure(&studio(&["train", "--out", s(&ckpt), "--steps", "1"]), &["--resume"]);
    // The resume keeps the run's data recipe (scenes, views, point loss) without being told it.
    let o = studio(&["train", "--out", s(&ckpt), "--resume", "--steps", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let card = std::fs::read_to_string(ckpt.join("MODEL_CARD.md")).unwrap();
    assert!(card.contains("| 0 | 2 |") && card.contains("| 2 | 3 |"), "{card}");
    assert_eq!(card.matches("4 in, 2 targets, procedural captures, point loss 0.01").count(), 2, "{card}");
    // The card names its own folder, and how to continue it.
    assert!(card.starts_with("# tttLRM (ckpt)"), "{card}");
    assert!(card.contains(&format!("--out {} --resume --steps N", ckpt.display())), "{card}");
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ckpt.join("train_state.json")).unwrap()).unwrap();
    assert_eq!(state["step"], 3);
    assert_eq!(state["data"]["procedural"], "captures");
    assert_eq!(state["data"]["input_views"], 4);
    // An option given on a resume replaces that part of the recipe only.
    let o = studio(&["train", "--out", s(&ckpt), "--resume", "--steps", "1", "--procedural", "classic"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ckpt.join("train_state.json")).unwrap()).unwrap();
    assert_eq!(state["step"], 4);
    assert_eq!(state["data"]["procedural"], "classic");
    assert!((state["data"]["point_loss"].as_f64().unwrap() - 0.01).abs() < 1e-6, "{state}");
    assert_eq!(state["data"]["target_views"], 2);
    // A checkpoint from before recipes were kept: the notice names the parts that fall back
    // to the defaults, and only those.
    let mut old = state.clone();
    old.as_object_mut().unwrap().remove("data");
    std::fs::write(ckpt.join("train_state.json"), serde_json::to_vec(&old).unwrap()).unwrap();
    let o = studio(&[
        "train",
        "--out",
        s(&ckpt),
        "--resume",
        "--steps",
        "1",
        "--input-views",
        "4",
        "--target-views",
        "2",
        "--point-loss",
        "0.02",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("resume on the defaults: --procedural classic --schedule mixed\n"), "{err}");
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ckpt.join("train_state.json")).unwrap()).unwrap();
    assert_eq!(state["step"], 5);
    assert_eq!(state["data"]["procedural"], "classic");
    assert!((state["data"]["point_loss"].as_f64().unwrap() - 0.02).abs() < 1e-6, "{state}");
    // The trained checkpoint reconstructs a procedural dataset written by the CLI.
    let scene = dir.join("scene");
    let o = studio(&["procedural", "--out", s(&scene), "--views", "6", "--resolution", "32x48"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.join("r.ply");
    let o = studio(&[
        "reconstruct",
        "--input",
        s(&scene),
        "--checkpoint",
        s(&ckpt.join("model.safetensors")),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Three scenes: two of objects, one room; beside itself, the table splits them.
    let o = studio(&["model-card", "--dir", s(&ckpt), "--scenes", "3", "--refine", "2", "--beside", s(&ckpt)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let card = std::fs::read_to_string(ckpt.join("MODEL_CARD.md")).unwrap();
    assert!(card.contains("## Metrics at step 5") && card.contains("Predict&Merge"), "{card}");
    assert!(card.contains("| feed-forward, objects (2) | feed-forward, rooms (1) |"), "{card}");
}
