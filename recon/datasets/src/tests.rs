//! Reader tests on small synthetic datasets (the real capture is tested in tests/).

use std::path::{Path, PathBuf};

use super::*;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ttt-dataset-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn png(path: &Path, w: u32, h: u32) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::RgbImage::from_pixel(w, h, image::Rgb([10, 20, 30])).save(path).unwrap();
}

/// A Blender-style file: camera at (0, 0, 4) looking down -z (OpenGL), no w/h.
const BLENDER: &str = r#"{"camera_angle_x": 0.6911112070083618, "frames": [
  {"file_path": "./train/r_0", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]}]}"#;

#[test]
fn transforms_converts_opengl_axes_and_angle_focal() {
    let dir = scratch("blender");
    png(&dir.join("train/r_0.png"), 40, 20);
    std::fs::write(dir.join("transforms.json"), BLENDER).unwrap();
    let ds = open_dataset(&dir).unwrap();
    assert_eq!(ds.format, DatasetFormat::Transforms);
    let cam = ds.frames[0].camera;
    assert_eq!((cam.width, cam.height), (40, 20));
    assert!((cam.intrinsics.fx - 20.0 / (0.5f32 * 0.691_111_2).tan()).abs() < 1e-3);
    assert_eq!(cam.intrinsics.fx, cam.intrinsics.fy);
    // The OpenGL camera looks down world -z; in OpenCV its +z axis must too.
    assert!((cam.center() - glam::Vec3::new(0.0, 0.0, 4.0)).length() < 1e-6);
    let forward = cam.c2w().z_axis.truncate();
    assert!((forward - glam::Vec3::NEG_Z).length() < 1e-6, "{forward}");
    // Image y (down) is world -y for this camera.
    assert!((cam.c2w().y_axis.truncate() - glam::Vec3::NEG_Y).length() < 1e-6);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn transforms_per_frame_intrinsics_and_train_test_split() {
    let dir = scratch("split");
    png(&dir.join("a.png"), 8, 6);
    png(&dir.join("b.png"), 8, 6);
    let frame = |p: &str, fl: f64| {
        format!(
            r#"{{"file_path": "{p}", "fl_x": {fl}, "fl_y": {fl}, "w": 8, "h": 6, "k1": 0.1,
        "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,2],[0,0,0,1]]}}"#
        )
    };
    std::fs::write(dir.join("transforms_train.json"), format!(r#"{{"cx": 3.5, "frames": [{}]}}"#, frame("a.png", 7.0)))
        .unwrap();
    std::fs::write(dir.join("transforms_test.json"), format!(r#"{{"frames": [{}]}}"#, frame("b.png", 9.0))).unwrap();
    let ds = open_dataset(&dir).unwrap();
    assert_eq!(ds.frames.len(), 2);
    assert_eq!(ds.frames[0].split, Some(Split::Train));
    assert_eq!(ds.frames[1].split, Some(Split::Test));
    assert_eq!(ds.frames[0].camera.intrinsics.cx, 3.5);
    assert_eq!(ds.frames[1].camera.intrinsics.cx, 4.0);
    assert_eq!(ds.frames[1].camera.intrinsics.fx, 9.0);
    assert!(ds.frames[0].distortion.is_some());
    assert_eq!(ds.warnings().len(), 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn err(dir: &Path) -> String {
    open_dataset(dir).unwrap_err().to_string()
}

#[test]
fn bad_inputs_name_the_file_and_the_problem() {
    let dir = scratch("bad");
    // No format at all.
    assert!(err(&dir).contains("no recognisable dataset"), "{}", err(&dir));
    // Empty and malformed camera files.
    std::fs::write(dir.join("transforms.json"), "").unwrap();
    let e = err(&dir);
    assert!(e.contains("transforms.json") && e.contains("not valid JSON"), "{e}");
    std::fs::write(dir.join("transforms.json"), r#"{"frames": []}"#).unwrap();
    assert!(err(&dir).contains("no frames"));
    // Missing image.
    std::fs::write(dir.join("transforms.json"), BLENDER).unwrap();
    let e = err(&dir);
    assert!(e.contains("r_0") && e.contains("missing"), "{e}");
    // Size disagreeing with the camera.
    png(&dir.join("train/r_0.png"), 40, 20);
    std::fs::write(dir.join("transforms.json"), BLENDER.replace("\"frames\"", "\"w\": 41, \"h\": 20, \"frames\""))
        .unwrap();
    let e = err(&dir);
    assert!(e.contains("r_0.png") && e.contains("40x20") && e.contains("41x20"), "{e}");
    // Singular and non-finite poses.
    std::fs::write(dir.join("transforms.json"), BLENDER.replace("[0,0,1,4]", "[0,0,0,4]")).unwrap();
    let e = err(&dir);
    assert!(e.contains("frame 0") && e.contains("singular"), "{e}");
    std::fs::write(dir.join("transforms.json"), BLENDER.replace("[0,0,1,4]", "[0,0,1,null]")).unwrap();
    assert!(err(&dir).contains("non-finite"), "{}", err(&dir));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn opencv_cameras_folder_resolves_images_and_checks_sizes() {
    let dir = scratch("opencv");
    png(&dir.join("images/a.png"), 64, 32);
    let json = r#"{"frames":[{"file_path":"images/a.png","w":64,"h":32,"fx":50,"fy":51,"cx":32,"cy":16,
        "w2c":[[1,0,0,0.5],[0,1,0,-1],[0,0,1,3],[0,0,0,1]]}]}"#;
    std::fs::write(dir.join("opencv_cameras.json"), json).unwrap();
    let ds = open_dataset(&dir).unwrap();
    assert_eq!(ds.frames[0].image_path, dir.join("images/a.png"));
    std::fs::write(dir.join("opencv_cameras.json"), json.replace("\"h\":32", "\"h\":33")).unwrap();
    assert!(err(&dir).contains("64x32"));
    std::fs::write(dir.join("opencv_cameras.json"), "{\"frames\": 3}").unwrap();
    let e = err(&dir);
    assert!(e.contains("opencv_cameras.json") && e.contains("not a valid"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn colmap_text_errors_give_the_line() {
    let dir = scratch("colmap");
    let sparse = dir.join("sparse/0");
    std::fs::create_dir_all(&sparse).unwrap();
    std::fs::write(sparse.join("cameras.txt"), "# c\n1 PINHOLE 8 6 5 5 4\n").unwrap();
    std::fs::write(sparse.join("images.txt"), "1 1 0 0 0 0 0 1 1 a.png\n\n").unwrap();
    let e = err(&dir);
    assert!(e.contains("cameras.txt") && e.contains("line 2") && e.contains("PINHOLE needs 4"), "{e}");
    std::fs::write(sparse.join("cameras.txt"), "1 PINHOLE 8 6 5 5 4 3\n").unwrap();
    std::fs::write(sparse.join("images.txt"), "1 0 0 0 0 0 0 1 1 a.png\n\n").unwrap();
    let e = err(&dir);
    assert!(e.contains("images.txt") && e.contains("singular"), "{e}");
    std::fs::write(sparse.join("images.txt"), "1 1 0 0 0 0 0 1 1 a.png\n\n").unwrap();
    png(&dir.join("images/a.png"), 8, 6);
    let ds = open_dataset(&dir).unwrap();
    assert_eq!(ds.format, DatasetFormat::ColmapText);
    assert_eq!(ds.frames[0].camera.intrinsics.cy, 3.0);
    // A truncated binary file names the byte.
    std::fs::write(sparse.join("cameras.bin"), [1u8, 0, 0, 0, 0, 0, 0, 0, 1, 0]).unwrap();
    let e = err(&dir);
    assert!(e.contains("images.bin") && e.contains("missing"), "{e}");
    std::fs::write(sparse.join("images.bin"), [0u8; 8]).unwrap();
    let e = err(&dir);
    assert!(e.contains("cameras.bin") && (e.contains("truncated") || e.contains("too short")), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A transforms.json frame at `z` with its own size and focal.
fn posed(p: &str, z: f64) -> String {
    format!(
        r#"{{"file_path": "{p}", "fl_x": 7, "fl_y": 7, "w": 8, "h": 6,
        "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,{z}],[0,0,0,1]]}}"#
    )
}

#[test]
fn transforms_frames_without_images_are_skipped_with_a_note() {
    let dir = scratch("absent");
    png(&dir.join("images/0.png"), 8, 6);
    png(&dir.join("images/2.png"), 8, 6);
    let frames: Vec<String> = (0..4).map(|i| posed(&format!("images/{i}.png"), 2.0 + i as f64)).collect();
    std::fs::write(dir.join("transforms.json"), format!(r#"{{"frames": [{}]}}"#, frames.join(","))).unwrap();
    let ds = open_dataset(&dir).unwrap();
    assert_eq!(ds.frames.len(), 2);
    assert!(ds.frames[1].image_path.ends_with("images/2.png"));
    let w = ds.warnings();
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(w[0].contains("skipped 2 of 4 frames") && w[0].contains("1.png"), "{}", w[0]);
    // With no image at all, the first missing one is named.
    std::fs::remove_dir_all(dir.join("images")).unwrap();
    let e = err(&dir);
    assert!(e.contains("0.png") && e.contains("missing"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_declared_split_beside_transforms_json_is_used() {
    let dir = scratch("declared");
    for n in ["a", "b", "c"] {
        png(&dir.join(format!("{n}.png")), 8, 6);
    }
    let all = [posed("a.png", 2.0), posed("b.png", 3.0), posed("c.png", 4.0)].join(",");
    std::fs::write(dir.join("transforms.json"), format!(r#"{{"frames": [{all}]}}"#)).unwrap();
    std::fs::write(
        dir.join("transforms_train.json"),
        format!(r#"{{"frames": [{}, {}]}}"#, posed("a.png", 2.0), posed("c.png", 4.0)),
    )
    .unwrap();
    std::fs::write(dir.join("transforms_test.json"), format!(r#"{{"frames": [{}]}}"#, posed("b.png", 3.0))).unwrap();
    for given in [dir.clone(), dir.join("transforms.json")] {
        let ds = open_dataset(&given).unwrap();
        let splits: Vec<_> =
            ds.frames.iter().map(|f| (f.image_path.file_name().unwrap().to_owned(), f.split)).collect();
        assert_eq!(
            splits,
            [
                ("a.png".into(), Some(Split::Train)),
                ("c.png".into(), Some(Split::Train)),
                ("b.png".into(), Some(Split::Test))
            ]
        );
        assert!(ds.warnings().iter().any(|w| w.contains("declared")), "{:?}", ds.warnings());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_path_that_does_not_exist_is_reported_as_missing() {
    let e = err(Path::new("/no/such/dataset/here"));
    assert!(e.contains("/no/such/dataset/here") && e.contains("no such file or folder"), "{e}");
}

#[test]
fn colmap_distorted_cameras_are_undistorted_as_they_load() {
    let dir = scratch("colmap-distorted");
    std::fs::create_dir_all(dir.join("sparse/0")).unwrap();
    png(&dir.join("images/a.png"), 16, 12);
    std::fs::write(dir.join("sparse/0/cameras.txt"), "1 OPENCV 16 12 20 21 8 6 0.1 0.01 0.001 0.002\n").unwrap();
    std::fs::write(dir.join("sparse/0/images.txt"), "1 1 0 0 0 0 0 3 1 a.png\n\n").unwrap();
    std::fs::write(dir.join("sparse/0/points3D.txt"), "").unwrap();
    let ds = open_dataset(&dir).unwrap();
    let d = ds.frames[0].distortion.as_ref().expect("OPENCV carries distortion");
    assert_eq!((d.model, d.params.as_slice()), (LensModel::Opencv, [0.1, 0.01, 0.001, 0.002].as_slice()));
    assert!(ds.warnings()[0].contains("undistorted"), "{:?}", ds.warnings());
    let view = prepare::load_view(&ds.frames[0], 0, ttt_scene::Resolution::new(16, 12)).unwrap();
    // A uniform photo stays uniform where it covers the pinhole image; the centre pixel is covered.
    assert_eq!(view.rgb.get_pixel(8, 6).0.map(|v| (v * 255.0).round() as u8), [10, 20, 30]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_cancelled_preparation_stops_with_cancelled() {
    let dir = scratch("cancel");
    let frames: Vec<String> = (0..3)
        .map(|i| {
            png(&dir.join(format!("{i}.png")), 8, 6);
            posed(&format!("{i}.png"), 2.0 + i as f64)
        })
        .collect();
    std::fs::write(dir.join("transforms.json"), format!(r#"{{"frames": [{}]}}"#, frames.join(","))).unwrap();
    let ds = open_dataset(&dir).unwrap();
    let opts =
        prepare::PrepareOptions { resolution: ttt_scene::Resolution::new(8, 6), holdout: false, ..Default::default() };
    let cancel = std::sync::atomic::AtomicBool::new(true);
    let loaded = std::sync::atomic::AtomicUsize::new(0);
    let progress = |_: usize, _: usize| {
        loaded.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    };
    assert!(matches!(prepare::prepare_until(&ds, &opts, &progress, &cancel), Err(prepare::PrepareError::Cancelled)));
    assert_eq!(loaded.load(std::sync::atomic::Ordering::Relaxed), 0, "no image is loaded once cancelled");
    cancel.store(false, std::sync::atomic::Ordering::Relaxed);
    assert_eq!(prepare::prepare_until(&ds, &opts, &progress, &cancel).unwrap().inputs.len(), 3);
    std::fs::remove_dir_all(&dir).unwrap();
}
