//! `ttt-studio eval`: a reconstruction (or a given scene) scored on a dataset's held-out views.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Result};
use ttt_formats::scene_file::read_scene;
use ttt_pipeline::reconstruct::Timings;
use ttt_scene::Resolution;

use super::args::{DecoderChoice, ModelArgs};
use super::reconstruct::{prepare_options, refine_settings, run_field_reconstruction, run_reconstruction};
use super::support::{bar, cameras_dir_for, mean, name_of, open_or_estimate, refine, score, score_with, write_json};

/// Score a reconstruction (or an existing scene) on a dataset's held-out views.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Score this scene (.ply, .glb, .splat, .spz; original world frame) instead of reconstructing.
    #[arg(long, conflicts_with = "checkpoint")]
    pub scene: Option<PathBuf>,
    /// The metrics file to write.
    #[arg(long)]
    pub json: PathBuf,
    /// Also write each held-out view's render and ground truth as PNGs here.
    #[arg(long)]
    pub renders: Option<PathBuf>,
}

impl EvalArgs {
    /// Reconstructs (or reads the scene), scores and writes the metrics.
    pub fn run(self) -> Result<()> {
        let total = Instant::now();
        let args = &self.model;
        if args.no_holdout {
            bail!("eval scores the held-out views; --no-holdout leaves none");
        }
        let dataset = open_or_estimate(args, &cameras_dir_for(&self.json))?;
        if args.decoder == DecoderChoice::Triplane && self.scene.is_none() {
            let rec = run_field_reconstruction(args, &dataset)?;
            if rec.prepared.tests.is_empty() {
                bail!("{}: no held-out views to score", dataset.source.display());
            }
            let field = &rec.field;
            let scores = score_with(&rec.prepared.tests, self.renders.as_deref(), |v| {
                ttt_train::held_out::score_field_view(field, &v.camera, v)
            })?;
            let first = &rec.prepared.inputs[0].camera;
            let resolution = Resolution::new(first.width, first.height);
            let f = &field.field;
            let decoder = serde_json::json!({"triplane": {"resolution": f.resolution, "channels": f.channels,
                "hidden": f.mlp.hidden, "extent": f.extent, "shell": f.shell,
                "samples": ttt_volume::VolumeSettings::WHITE.samples,
                "shell_samples": if f.shell > 0.0 { ttt_volume::VolumeSettings::WHITE.shell_samples } else { 0 }}});
            return self.report(&dataset, &rec.prepared, &scores, rec.timings, resolution, decoder, total);
        }
        let (scene, prepared, timings, resolution) = match &self.scene {
            Some(path) => {
                let scene = read_scene(path)?;
                // Default: the first frame's own size (others are covered and cropped to it).
                let first = &dataset.frames[0].camera;
                let resolution = args.resolution.unwrap_or(Resolution::new(first.width, first.height));
                let start = Instant::now();
                let pb = bar(0, "loading");
                let prepared =
                    ttt_datasets::prepare::prepare(&dataset, &prepare_options(args, resolution), &|done, total| {
                        pb.set_length(total as u64);
                        pb.set_position(done as u64);
                    })?;
                pb.finish_and_clear();
                let prepare_s = start.elapsed().as_secs_f64();
                let scene = if args.refine > 0 {
                    refine(&scene, &prepared.inputs, &refine_settings(args))?.scene
                } else {
                    scene
                };
                (scene, prepared, Timings { prepare_s, model_s: 0.0 }, resolution)
            }
            None => {
                let rec = run_reconstruction(args, &dataset)?;
                let first = &rec.prepared.inputs[0].camera;
                let resolution = Resolution::new(first.width, first.height);
                (rec.scene, rec.prepared, rec.timings, resolution)
            }
        };
        if prepared.tests.is_empty() {
            bail!("{}: no held-out views to score", dataset.source.display());
        }
        let scores = score(&scene, &prepared.tests, self.renders.as_deref())?;
        let decoder = serde_json::json!({"gaussian": {"gaussians": scene.len()}});
        self.report(&dataset, &prepared, &scores, timings, resolution, decoder, total)
    }

    /// Writes the metrics file and prints each view's scores.
    #[allow(clippy::too_many_arguments)]
    fn report(
        &self,
        dataset: &ttt_datasets::Dataset,
        prepared: &ttt_datasets::prepare::PreparedScene,
        scores: &[super::support::Scored],
        timings: Timings,
        resolution: Resolution,
        decoder: serde_json::Value,
        total: Instant,
    ) -> Result<()> {
        let args = &self.model;
        let (mean_psnr, mean_ssim) = (mean(scores, |s| s.psnr), mean(scores, |s| s.ssim));
        let render_s: f64 = scores.iter().map(|s| s.score.render_s).sum();
        let report = serde_json::json!({
            "dataset": dataset.source.display().to_string(),
            "format": dataset.format.to_string(),
            "checkpoint": self.scene.is_none().then(|| args.checkpoint.as_ref().map_or_else(|| match args.decoder {
                DecoderChoice::Gaussian => "bundled:tttlrm-small".to_string(),
                DecoderChoice::Triplane => "bundled:tttlrm-small-triplane".to_string(),
            }, |p| p.display().to_string())),
            "scene": self.scene.as_ref().map(|p| p.display().to_string()),
            "resolution": {"width": resolution.width, "height": resolution.height},
            "background": ttt_raster::RenderSettings::WHITE.background,
            "gaussians": decoder.get("gaussian").map(|g| g["gaussians"].clone()),
            "decoder": decoder,
            "input_views": prepared.inputs.iter().map(name_of).collect::<Vec<_>>(),
            "views": scores.iter().map(|s| serde_json::json!({
                "image": name_of(&s.view), "frame": s.view.frame, "psnr": s.score.psnr, "ssim": s.score.ssim, "render_s": s.score.render_s,
            })).collect::<Vec<_>>(),
            "mean": {"psnr": mean_psnr, "ssim": mean_ssim},
            "lpips": serde_json::Value::Null,
            "timings": {"prepare_s": timings.prepare_s, "model_s": timings.model_s, "render_s": render_s, "total_s": total.elapsed().as_secs_f64()},
        });
        write_json(&self.json, &report)?;
        for s in scores {
            eprintln!("  {:<24} PSNR {:6.2} dB  SSIM {:.4}", name_of(&s.view), s.score.psnr, s.score.ssim);
        }
        eprintln!(
            "mean over {} held-out views: PSNR {mean_psnr:.2} dB, SSIM {mean_ssim:.4}; wrote {}",
            scores.len(),
            self.json.display()
        );
        Ok(())
    }
}
