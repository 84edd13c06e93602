//! The pipeline sharded over ranks (threads of this process standing in for MPI ranks,
//! `ttt_model::collective::ThreadGroup`): one forward pass in both schedules and streams in
//! both modes and policies give the one-process scene within 1e-5 of each field's largest
//! value, with the fast weights bit-identical on every rank after every update. The MPI
//! binding itself is tested under mpirun (`app/tests/distributed.rs`, feature `mpi`).

use std::sync::Arc;

use ttt_datasets::open_dataset;
use ttt_datasets::prepare::{Normalization, PrepareOptions};
use ttt_model::collective::{Collective, ThreadGroup};
use ttt_model::{MergePolicy, ModelConfig, Schedule, StateDict, TttLrm};
use ttt_pipeline::distributed::reconstruct_sharded;
use ttt_pipeline::reconstruct::{reconstruct, ReconstructOptions};
use ttt_scene::gaussians::GaussianSet;
use ttt_scene::Resolution;
use ttt_studio_tests::fixture;

fn fixture_model(chunk: usize) -> Arc<TttLrm> {
    let dir = fixture("tttlrm-parity/full_sh0");
    let device = candle_core::Device::Cpu;
    let mut config = ModelConfig::from_file(&dir.join("config.json")).expect("fixture config");
    config.miniupdate_views = chunk;
    let weights = StateDict::load(&dir.join("weights.safetensors"), &device).expect("fixture weights");
    Arc::new(TttLrm::from_state_dict(config, &weights, &device).expect("fixture model"))
}

/// The worst difference over every field, relative to that field's largest magnitude.
fn worst_relative(a: &GaussianSet, b: &GaussianSet) -> f32 {
    assert_eq!(a.len(), b.len());
    let field = |x: Vec<f32>, y: Vec<f32>| {
        let max = y.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
        x.iter().zip(&y).fold(0f32, |m, (p, q)| m.max((p - q).abs())) / max
    };
    let flat3 = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    [
        field(flat3(&a.means), flat3(&b.means)),
        field(flat3(&a.log_scales), flat3(&b.log_scales)),
        field(a.rotations.iter().flatten().copied().collect(), b.rotations.iter().flatten().copied().collect()),
        field(a.opacity_logits.clone(), b.opacity_logits.clone()),
        field(flat3(&a.sh), flat3(&b.sh)),
    ]
    .into_iter()
    .fold(0f32, f32::max)
}

#[test]
fn sharded_reconstructions_match_one_process_over_one_two_and_three_ranks() {
    let ds = open_dataset(std::path::Path::new("../assets/scenes/procedural-objects")).expect("bundled scene");
    // Chunks of 2 views: over 3 ranks one rank holds nothing of each chunk.
    let model = fixture_model(2);
    let prepare = PrepareOptions {
        resolution: Resolution::new(48, 32),
        views: Some(7),
        virtual_views: Some(5),
        normalization: Normalization::MeanCamera,
        holdout: true,
        seed: 1,
    };
    let cases = [
        (Schedule::Full, None),
        (Schedule::Ar, None),
        (Schedule::Full, Some(MergePolicy::Regenerate)),
        (Schedule::Ar, Some(MergePolicy::Regenerate)),
        (Schedule::Full, Some(MergePolicy::PredictMerge)),
    ];
    for (schedule, merge) in cases {
        let opts = ReconstructOptions { prepare: prepare.clone(), schedule, merge, prune: true, composite: None };
        let single = reconstruct(&model, &ds, &opts, &|_| {}).expect("one process").scene;
        for size in 1..=3 {
            let results: Vec<_> = std::thread::scope(|s| {
                let handles: Vec<_> = ThreadGroup::new(size, true)
                    .into_iter()
                    .map(|rank| {
                        let (model, ds, opts) = (&model, &ds, &opts);
                        s.spawn(move || {
                            let rank = Arc::new(rank);
                            let comm: Arc<dyn Collective> = rank.clone();
                            let rec = reconstruct_sharded(model, ds, opts, &comm, &|_| {}).expect("sharded");
                            (rec.map(|r| r.scene), rank.verified())
                        })
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().expect("rank thread")).collect()
            });
            let case = format!("{schedule:?} {merge:?} over {size} rank(s)");
            assert!(results[1..].iter().all(|(s, _)| s.is_none()), "{case}: only rank 0 returns the scene");
            let verified = results[0].1;
            assert!(verified > 0 && results.iter().all(|(_, v)| *v == verified), "{case}: {verified} updates checked");
            let scene = results[0].0.as_ref().expect("rank 0's scene");
            let worst = worst_relative(scene, &single);
            eprintln!(
                "{case}: {} Gaussians, worst relative difference {worst:.2e}, {verified} updates verified",
                scene.len()
            );
            assert!(worst <= 1e-5, "{case}: worst relative difference {worst:e}");
        }
    }
}
