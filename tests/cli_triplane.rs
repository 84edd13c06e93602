//! `--decoder triplane` from the command line: the field written and read back, its surface
//! as .glb and .ply (reopened), held-out scores, and the errors a user meets.

mod cli_support;

use std::path::PathBuf;

use cli_support::{assert_clean_failure, fixture, scratch, stderr, studio};

fn scene() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes/procedural-objects").display().to_string()
}

#[test]
fn a_triplane_reconstruction_writes_the_field_and_its_surface() {
    let dir = scratch("triplane");
    let field_path = dir.join("scene.triplane");
    let o =
        studio(&["reconstruct", "--input", &scene(), "--decoder", "triplane", "--out", field_path.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let placed = ttt_formats::field_file::read_field(&field_path).expect("the field reads back");
    // The bundled model's shape: 96^2 cells, the box on the middle 64^2 and a shell of 0.5 around it.
    assert_eq!((placed.field.resolution, placed.field.channels, placed.field.shell), (96, 32, 0.5));
    // A threshold the field certainly crosses: half its densest point on the grid.
    let grid = ttt_volume::mesh::density_grid(&placed.field, 48);
    let threshold = grid.values.iter().copied().fold(0f32, f32::max) * 0.5;
    let mut meshes = Vec::new();
    for ext in ["glb", "ply"] {
        let out = dir.join(format!("surface.{ext}"));
        let o = studio(&[
            "reconstruct",
            "--input",
            &scene(),
            "--decoder",
            "triplane",
            "--mesh-resolution",
            "48",
            "--mesh-threshold",
            &threshold.to_string(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let mesh = ttt_formats::mesh_file::read_mesh(&out).expect("the mesh reopens");
        assert!(mesh.triangle_count() > 0);
        assert!(mesh.normals.iter().all(|n| n.iter().all(|v| v.is_finite())));
        meshes.push(mesh);
    }
    assert_eq!(meshes[0].positions.len(), meshes[1].positions.len());
    assert_eq!(meshes[0].indices, meshes[1].indices);
    let o = studio(&[
        "reconstruct",
        "--input",
        &scene(),
        "--decoder",
        "triplane",
        "--out",
        dir.join("x.splat").to_str().unwrap(),
    ]);
    assert_clean_failure(&o, &["x.splat", ".triplane"]);
    let f = fixture("tttlrm-parity/full_sh0");
    let o = studio(&[
        "reconstruct",
        "--input",
        &scene(),
        "--decoder",
        "triplane",
        "--checkpoint",
        f.join("weights.safetensors").to_str().unwrap(),
        "--out",
        dir.join("y.triplane").to_str().unwrap(),
    ]);
    assert_clean_failure(&o, &["no triplane decoder"]);
}

#[test]
fn eval_scores_the_triplane_decoder_on_held_out_views() {
    let dir = scratch("triplane-eval");
    let json = dir.join("m.json");
    let o = studio(&["eval", "--input", &scene(), "--decoder", "triplane", "--json", json.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(m["decoder"]["triplane"]["resolution"], 96);
    assert_eq!(m["decoder"]["triplane"]["shell"], 0.5);
    assert!(m["gaussians"].is_null());
    let psnr = m["mean"]["psnr"].as_f64().unwrap();
    assert!(psnr.is_finite() && psnr > 5.0, "{psnr}");
    assert_eq!(m["views"].as_array().unwrap().len(), 2);
}
