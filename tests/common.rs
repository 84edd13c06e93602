//! Shared helpers for the integration and snapshot tests.

use std::path::PathBuf;

#[path = "paths.rs"]
mod paths;
pub use paths::{fixture, shared_data};

/// A path under the repository root.
pub fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// A fresh scratch folder for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ttt-studio-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("creating a scratch folder");
    dir
}

/// The gsplat reference fixture `tiny_case`: Gaussians, camera and the expected RGBA.
pub mod gsplat_fixture {
    use glam::Mat4;
    use safetensors::SafeTensors;
    use ttt_scene::{Camera, GaussianSet, Intrinsics};

    /// The fixture's scene, camera (see its README) and expected image [H][W][RGBA].
    pub struct Case {
        pub scene: GaussianSet,
        pub camera: Camera,
        pub expected: Vec<[f32; 4]>,
    }

    fn floats(st: &SafeTensors, name: &str) -> Vec<f32> {
        let t = st.tensor(name).unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"));
        t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
    }

    /// Loads `tiny_case.safetensors`.
    pub fn tiny_case() -> Case {
        let bytes = std::fs::read(super::fixture("gsplat-reference/tiny_case.safetensors"))
            .expect("reading the gsplat fixture");
        let st = SafeTensors::deserialize(&bytes).expect("parsing the gsplat fixture");
        let means = floats(&st, "means");
        let scales = floats(&st, "scales");
        let quats = floats(&st, "quats");
        let coeffs = floats(&st, "coeffs");
        let opac = floats(&st, "opacities");
        let n = opac.len();
        let mut scene = GaussianSet::empty(3);
        for i in 0..n {
            let sh: Vec<[f32; 3]> = (0..16).map(|k| [0, 1, 2].map(|c| coeffs[(i * 16 + k) * 3 + c])).collect();
            scene.push(
                [means[3 * i], means[3 * i + 1], means[3 * i + 2]],
                [scales[3 * i], scales[3 * i + 1], scales[3 * i + 2]],
                [quats[4 * i], quats[4 * i + 1], quats[4 * i + 2], quats[4 * i + 3]],
                opac[i],
                &sh,
            );
        }
        let w2c = Mat4::from_cols_array_2d(&[
            [1.0, 0.0, 0.0, -0.123],
            [0.0, 1.0, 0.0, -0.456],
            [0.0, 0.0, 1.0, 8.0],
            [0.0, 0.0, 0.0, 1.0],
        ])
        .transpose();
        let camera = Camera::new(123, 82, Intrinsics { fx: 61.5, fy: 61.5, cx: 61.5, cy: 41.0 }, w2c);
        let img = floats(&st, "out_img");
        assert_eq!(img.len(), 82 * 123 * 4);
        let expected = img.chunks_exact(4).map(|p| [p[0], p[1], p[2], p[3]]).collect();
        Case { scene, camera, expected }
    }
}

/// The tttLRM parity fixtures (`tests/fixtures/tttlrm-parity/NAME`).
pub mod tttlrm_fixture {
    use std::collections::HashMap;
    use std::path::{Path, PathBuf};

    use candle_core::{DType, Device, Tensor};
    use ttt_model::ViewCamera;

    /// The folder of fixture `name`.
    pub fn dir(name: &str) -> PathBuf {
        super::fixture(&format!("tttlrm-parity/{name}"))
    }

    /// All tensors of a safetensors file.
    pub fn load(path: &Path) -> HashMap<String, Tensor> {
        candle_core::safetensors::load(path, &Device::Cpu).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    /// Cameras of scene 0 from `[b, v, 4]` intrinsics and `[b, v, 4, 4]` poses.
    pub fn cameras(k: &Tensor, c2w: &Tensor) -> Vec<ViewCamera> {
        let k: Vec<Vec<f32>> = k.get(0).unwrap().to_vec2().unwrap();
        let m: Vec<Vec<Vec<f32>>> = c2w.get(0).unwrap().to_vec3().unwrap();
        k.iter()
            .zip(&m)
            .map(|(k, m)| ViewCamera {
                fxfycxcy: [k[0], k[1], k[2], k[3]],
                c2w: [0, 1, 2, 3].map(|r| [m[r][0], m[r][1], m[r][2], m[r][3]]),
            })
            .collect()
    }

    /// The fixture's inputs as the model takes them (scene 0).
    pub struct Inputs {
        pub images: Tensor,
        pub cameras: Vec<ViewCamera>,
        pub virtual_cameras: Vec<ViewCamera>,
        pub virtual_indices: Vec<usize>,
        pub posed_input: Tensor,
    }

    /// Reads `inputs.safetensors` of a fixture folder.
    pub fn inputs(dir: &Path) -> Inputs {
        let t = load(&dir.join("inputs.safetensors"));
        let idx: Vec<i64> = t["virtual_input_indices"].get(0).unwrap().to_vec1().unwrap();
        Inputs {
            images: t["image"].get(0).unwrap(),
            cameras: cameras(&t["fxfycxcy"], &t["c2w"]),
            virtual_cameras: cameras(&t["virtual_fxfycxcy"], &t["virtual_c2w"]),
            virtual_indices: idx.into_iter().map(|i| i as usize).collect(),
            posed_input: t["posed_input"].get(0).unwrap(),
        }
    }

    /// Worst ratio of |ours - ref| to the bound 1e-4 + 1e-4*|ref| (<= 1 passes).
    pub fn worst_ratio(ours: &Tensor, reference: &Tensor) -> f32 {
        assert_eq!(
            ours.elem_count(),
            reference.elem_count(),
            "element counts differ: {:?} vs {:?}",
            ours.dims(),
            reference.dims()
        );
        let a: Vec<f32> = ours.flatten_all().unwrap().to_dtype(DType::F32).unwrap().to_vec1().unwrap();
        let b: Vec<f32> = reference.flatten_all().unwrap().to_dtype(DType::F32).unwrap().to_vec1().unwrap();
        a.iter().zip(&b).map(|(x, r)| (x - r).abs() / (1e-4 + 1e-4 * r.abs())).fold(0.0, f32::max)
    }
}
