//! The forward pass sharded over a group of ranks (sequence parallelism, the
//! `collective` module says how): each rank embeds its own input and virtual
//! views, runs the blocks on its tokens with every LaCT update summed over the
//! group, decodes its virtual views, and rank 0 gathers the Gaussians.

use std::sync::Arc;

use candle_core::{Result, Tensor};

use crate::collective::{gather_gaussians, per_view, Collective, ViewShard};
use crate::config::Schedule;
use crate::gaussian_head::GaussianTensors;
use crate::rays::ViewCamera;
use crate::tttlrm::{schedule_ops, SceneViews, TttLrm};

impl TttLrm {
    /// [`TttLrm::forward`] with the views sharded over `comm`'s ranks: every rank passes the
    /// whole scene and computes its share; rank 0 gets the Gaussians (in the one-process
    /// order), the other ranks `None`.
    pub fn forward_sharded(
        &self,
        scene: &SceneViews<'_>,
        schedule: Schedule,
        comm: &Arc<dyn Collective>,
    ) -> Result<Option<GaussianTensors>> {
        let (v, _, h, w) = scene.images.dims4()?;
        let u = scene.virtual_cameras.len();
        let p = self.config.patch;
        if h % p != 0 || w % p != 0 {
            candle_core::bail!("image size {h}x{w} is not a multiple of the patch size {p}");
        }
        let n = (h / p) * (w / p);
        let shard = ViewShard::even(v, u, comm.size(), comm.rank());
        let _span = tracing::info_span!(
            "tttlrm_forward_sharded",
            rank = comm.rank(),
            inputs = shard.inputs.len(),
            virtual_views = shard.virtuals.len()
        )
        .entered();
        let cameras: Vec<ViewCamera> = scene.cameras[shard.inputs.clone()]
            .iter()
            .chain(&scene.virtual_cameras[shard.virtuals.clone()])
            .copied()
            .collect();
        let image_of: Vec<usize> =
            shard.inputs.clone().chain(scene.virtual_indices[shard.virtuals.clone()].iter().copied()).collect();
        let x = if cameras.is_empty() {
            Tensor::zeros((0, self.config.d), candle_core::DType::F32, &self.device)?
        } else {
            self.embed(&self.posed(scene.images, &cameras, &image_of)?, &mut None)?
        };
        let ops = shard.local_ops(&schedule_ops(schedule, v * n, (v + u) * n, n, self.config.miniupdate_views), n, v);
        let mut states: Vec<_> =
            self.initial_states()?.into_iter().map(|s| s.sharded(comm.clone())).collect::<Vec<_>>();
        let x = self.run_blocks(x, cameras.len(), &mut states, &ops, &mut None)?;
        let local = if shard.virtuals.is_empty() {
            Vec::new()
        } else {
            let query = x.narrow(0, shard.inputs.len() * n, shard.virtuals.len() * n)?;
            let g = self.decode(&query, &scene.virtual_cameras[shard.virtuals.clone()], h, w, &mut None)?;
            per_view(&g, h * w, &shard.virtuals.clone().collect::<Vec<_>>())?
        };
        gather_gaussians(comm.as_ref(), &local, &self.device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::collective::ThreadGroup;
    use crate::config::ModelConfig;
    use crate::random_init::random_state_dict;
    use candle_core::Device;

    fn camera(i: usize) -> ViewCamera {
        let (s, c) = (0.3 * i as f32).sin_cos();
        ViewCamera {
            fxfycxcy: [10.0, 11.0, 4.2, 3.9],
            c2w: [[c, 0.0, -s, 3.0 * s], [0.0, 1.0, 0.0, 0.1], [s, 0.0, c, -3.0 * c], [0.0, 0.0, 0.0, 1.0]],
        }
    }

    fn worst_relative(a: &GaussianTensors, b: &GaussianTensors) -> f32 {
        let pairs = [(&a.xyz, &b.xyz), (&a.features, &b.features), (&a.scaling, &b.scaling)];
        let pairs = pairs.into_iter().chain([(&a.rotation, &b.rotation), (&a.opacity, &b.opacity)]);
        pairs
            .map(|(x, y)| {
                assert_eq!(x.dims(), y.dims());
                let (x, y): (Vec<f32>, Vec<f32>) =
                    (x.flatten_all().unwrap().to_vec1().unwrap(), y.flatten_all().unwrap().to_vec1().unwrap());
                let max = y.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
                x.iter().zip(&y).fold(0f32, |m, (p, q)| m.max((p - q).abs())) / max
            })
            .fold(0f32, f32::max)
    }

    /// 5 input views and 3 virtual views over 1, 2 and 3 ranks (uneven shards; with 3 ranks
    /// one holds no virtual view), both schedules: the one-process Gaussians within 1e-5 of
    /// the largest value, and the fast weights bit-identical on every rank after every update.
    #[test]
    fn a_sharded_forward_matches_one_process_and_keeps_the_fast_weights_identical() {
        let cfg = ModelConfig { patch: 4, sh_degree: 1, miniupdate_views: 2, ..ModelConfig::new(32, 2, 8, 16, 2) };
        let sd = random_state_dict(&cfg, 5, &Device::Cpu).unwrap();
        let model = Arc::new(TttLrm::from_state_dict(cfg, &sd, &Device::Cpu).unwrap());
        let images = Tensor::rand(0f32, 1.0, (5, 3, 8, 12), &Device::Cpu).unwrap();
        let cams: Vec<ViewCamera> = (0..5).map(camera).collect();
        let vcams = [camera(0), camera(2), camera(4)];
        for schedule in [Schedule::Full, Schedule::Ar] {
            let scene =
                SceneViews { images: &images, cameras: &cams, virtual_cameras: &vcams, virtual_indices: &[0, 2, 4] };
            let single = model.forward(&scene, schedule, &mut None).unwrap();
            for size in 1..=3 {
                let group = ThreadGroup::new(size, true);
                let results: Vec<(Option<GaussianTensors>, usize)> = std::thread::scope(|s| {
                    let handles: Vec<_> = group
                        .into_iter()
                        .map(|rank| {
                            let (model, images, cams) = (model.clone(), &images, &cams);
                            s.spawn(move || {
                                let scene = SceneViews {
                                    images,
                                    cameras: cams,
                                    virtual_cameras: &vcams,
                                    virtual_indices: &[0, 2, 4],
                                };
                                let rank = Arc::new(rank);
                                let comm: Arc<dyn Collective> = rank.clone();
                                let g = model.forward_sharded(&scene, schedule, &comm).unwrap();
                                (g, rank.verified())
                            })
                        })
                        .collect();
                    handles.into_iter().map(|h| h.join().unwrap()).collect()
                });
                // Updates per block: one (full) or one per chunk of 2 views (ar: 3), 2 blocks.
                let updates = if schedule == Schedule::Full { 2 } else { 6 };
                assert!(results.iter().all(|(_, v)| *v == updates), "{schedule:?} x{size}: verified updates");
                assert!(results[1..].iter().all(|(g, _)| g.is_none()), "only rank 0 gets the Gaussians");
                let g = results[0].0.as_ref().expect("rank 0 gathers");
                let worst = worst_relative(g, &single);
                assert!(worst <= 1e-5, "{schedule:?} over {size} ranks: worst relative difference {worst:e}");
            }
        }
    }
}
