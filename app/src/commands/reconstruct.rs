//! `ttt-studio reconstruct`: a posed image folder through tttLRM to a scene file.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Result};
use indicatif::ProgressBar;
use ttt_datasets::prepare::PrepareOptions;
use ttt_datasets::Dataset;
use ttt_model::TttLrm;
use ttt_pipeline::distributed::reconstruct_sharded;
use ttt_pipeline::field::{reconstruct_field, FieldReconstruction};
use ttt_pipeline::reconstruct::{reconstruct, Progress, ReconstructOptions, Reconstruction};
use ttt_process::models::ModelChoice;
use ttt_scene::Resolution;

use super::args::{DecoderChoice, ModelArgs};
use super::forward::DistributedArgs;
use super::ranks::Ranks;
use super::support::{bar, cameras_dir_for, open_or_estimate, refine, RefineSettings};

/// Reconstruct a posed image folder with tttLRM and write the scene (.ply, .compressed.ply, .glb, .splat or .spz).
#[derive(clap::Args, Debug)]
pub struct ReconstructArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// The scene to write, in the dataset's original world frame: Gaussians as .ply,
    /// .compressed.ply, .glb, .splat or .spz; with --decoder triplane the field's surface as a
    /// mesh (.glb or .ply) or the field itself (.triplane, which `view` opens).
    #[arg(long)]
    pub out: PathBuf,
    /// --decoder triplane with a mesh --out: grid points per side of the box for marching cubes.
    #[arg(long, default_value_t = 128)]
    pub mesh_resolution: usize,
    /// --decoder triplane with a mesh --out: the density the surface passes through.
    #[arg(long, default_value_t = 5.0)]
    pub mesh_threshold: f32,
    #[command(flatten)]
    pub distributed: DistributedArgs,
}

impl ReconstructArgs {
    /// Reconstructs and writes the scene.
    pub fn run(self) -> Result<()> {
        if self.model.decoder == DecoderChoice::Triplane {
            return self.run_triplane();
        }
        ttt_formats::scene_file::SceneFormat::from_path(&self.out)?;
        if self.distributed.distributed {
            return self.run_distributed();
        }
        let dataset = open_or_estimate(&self.model, &cameras_dir_for(&self.out))?;
        let rec = run_reconstruction(&self.model, &dataset)?;
        ttt_formats::scene_file::write_scene(&self.out, &rec.scene)?;
        eprintln!("wrote {} ({} Gaussians, SH degree {})", self.out.display(), rec.scene.len(), rec.scene.sh_degree);
        Ok(())
    }

    /// The triplane decoder: the field, written as a mesh (.glb, .ply) or as itself (.triplane).
    fn run_triplane(&self) -> Result<()> {
        let ext = self.out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
        if !["glb", "ply", "triplane"].contains(&ext.as_str()) {
            bail!(
                "{}: with --decoder triplane the output is a mesh (.glb, .ply) or the field (.triplane)",
                self.out.display()
            );
        }
        if self.distributed.distributed {
            bail!("--distributed runs the Gaussian decoder only (for now)");
        }
        let dataset = open_or_estimate(&self.model, &cameras_dir_for(&self.out))?;
        let rec = run_field_reconstruction(&self.model, &dataset)?;
        if ext == "triplane" {
            ttt_formats::field_file::write_field(&self.out, &rec.field)?;
            eprintln!(
                "wrote {} (a {}^2 x {} triplane)",
                self.out.display(),
                rec.field.field.resolution,
                rec.field.field.channels
            );
            return Ok(());
        }
        let settings = ttt_volume::MeshSettings { resolution: self.mesh_resolution, threshold: self.mesh_threshold };
        let mesh = rec.field.mesh_to_world(&ttt_volume::extract_mesh(&rec.field.field, &settings));
        if mesh.triangle_count() == 0 {
            bail!(
                "the field's density never reaches {} inside its box: no surface (try a lower --mesh-threshold)",
                self.mesh_threshold
            );
        }
        ttt_formats::mesh_file::write_mesh(&self.out, &mesh)?;
        eprintln!(
            "wrote {} ({} vertices, {} triangles; marching cubes at density {} on a {}^3 grid)",
            self.out.display(),
            mesh.positions.len(),
            mesh.triangle_count(),
            self.mesh_threshold,
            self.mesh_resolution
        );
        Ok(())
    }

    /// Every rank opens the dataset and prepares it the same way, then runs its shard of
    /// the views (one pass, or each chunk of the stream); rank 0 refines (if asked) and writes.
    fn run_distributed(&self) -> Result<()> {
        let ranks = Ranks::start(self.distributed.verify_fast_weights)?;
        let args = &self.model;
        let setup = || -> Result<_> {
            if args.composite {
                bail!("--composite is not supported with --distributed");
            }
            if ttt_datasets::detect_format(&args.input).is_err() {
                // Estimating cameras on every rank would write the same files N times.
                bail!(
                    "{}: --distributed needs a posed dataset (estimate the cameras first:                      ttt-studio geometry --input DIR ...)",
                    args.input.display()
                );
            }
            let dataset = super::support::open(&args.input)?;
            let model = load_model(args)?;
            let resolution = model_resolution(args, &model)?;
            Ok((dataset, model, resolution))
        };
        let (dataset, model, resolution) = ranks.agree(setup())?;
        let opts = ReconstructOptions {
            prepare: prepare_options(args, resolution),
            schedule: args.schedule.map_or(model.config.schedule, Into::into),
            merge: args.merge.map(Into::into),
            prune: !args.no_prune,
            composite: None,
        };
        let comm = ranks.collective();
        let start = std::time::Instant::now();
        let modelling = if ranks.is_root() { bar(0, "views") } else { ProgressBar::hidden() };
        let rec = reconstruct_sharded(&model, &dataset, &opts, &comm, &|p| {
            if let Progress::Model { done, total } = p {
                modelling.set_length(total as u64);
                modelling.set_position(done as u64);
            }
        });
        modelling.finish_and_clear();
        let rec = ranks.or_abort(rec.map_err(anyhow::Error::from));
        let report = super::forward::report(&ranks, start.elapsed().as_secs_f64())?;
        let Some(mut rec) = rec else { return Ok(()) };
        eprintln!(
            "reconstructed {} Gaussians from {} input views ({} virtual) at {resolution} over {} ranks: \
             prepare {:.2} s, model {:.2} s",
            rec.scene.len(),
            rec.prepared.inputs.len(),
            rec.prepared.virtual_of.len(),
            ranks.size(),
            rec.timings.prepare_s,
            rec.timings.model_s
        );
        eprintln!("{}", report.summary);
        if let Some(path) = &self.distributed.report_json {
            super::support::write_json(path, &report.json)?;
        }
        if args.refine > 0 {
            rec.scene = refine(&rec.scene, &rec.prepared.inputs, &refine_settings(args))?.scene;
        }
        ttt_formats::scene_file::write_scene(&self.out, &rec.scene)?;
        eprintln!("wrote {} ({} Gaussians, SH degree {})", self.out.display(), rec.scene.len(), rec.scene.sh_degree);
        Ok(())
    }
}

/// Loads the model (the bundled one without a checkpoint) with the CLI's overrides applied.
fn load_model(args: &ModelArgs) -> Result<Arc<TttLrm>> {
    if args.chunk == Some(0) {
        bail!("--chunk must be at least 1");
    }
    let choice = match &args.checkpoint {
        None if args.decoder == DecoderChoice::Triplane => {
            eprintln!("model: the bundled tttlrm-small-triplane (give --checkpoint for another)");
            ModelChoice::BundledTriplane
        }
        None => {
            eprintln!("model: the bundled tttlrm-small (give --checkpoint for another)");
            ModelChoice::Bundled
        }
        Some(c) => ModelChoice::Checkpoint { weights: c.clone(), config: args.config.clone() },
    };
    ttt_process::models::load(&choice, |c| {
        if let Some(k) = args.chunk {
            c.miniupdate_views = k;
        }
    })
}

/// The preparation the options ask for, at `resolution`.
pub(crate) fn prepare_options(args: &ModelArgs, resolution: Resolution) -> PrepareOptions {
    PrepareOptions {
        resolution,
        views: args.views,
        virtual_views: args.virtual_views,
        normalization: args.normalize.into(),
        holdout: !args.no_holdout,
        seed: args.seed,
    }
}

/// The model resolution: `--resolution HxW` or the config's image size.
fn model_resolution(args: &ModelArgs, model: &TttLrm) -> Result<Resolution> {
    match (args.resolution, model.config.image_size) {
        (Some(r), _) => Ok(r),
        (None, Some(hw)) => Ok(Resolution::from_hw(hw)),
        (None, None) => bail!("the model config gives no image size; choose one with --resolution HxW"),
    }
}

/// The `--refine N` step of `reconstruct` and `eval`.
pub(crate) fn refine_settings(args: &ModelArgs) -> RefineSettings {
    RefineSettings {
        steps: args.refine,
        prune_every: 100,
        lr_scale: 1.0,
        seed: args.seed,
        densify: None,
        opacity_reg: 0.0,
        exposure_lr: 0.0,
    }
}

/// A triplane field reconstruction, for `reconstruct` and `eval` with `--decoder triplane`.
pub(crate) fn run_field_reconstruction(args: &ModelArgs, dataset: &Dataset) -> Result<FieldReconstruction> {
    let model = load_model(args)?;
    let resolution = model_resolution(args, &model)?;
    let opts = ReconstructOptions {
        prepare: prepare_options(args, resolution),
        schedule: args.schedule.map_or(model.config.schedule, Into::into),
        merge: args.merge.map(Into::into),
        prune: false,
        composite: match args.composite {
            true => Some((args.composite_flags.options()?, args.composite_flags.max_size)),
            false => None,
        },
    };
    if args.refine > 0 {
        bail!("--refine refines Gaussians; the triplane decoder's field is not refined from the CLI yet");
    }
    let loading = bar(0, "loading");
    let rec = reconstruct_field(&model, dataset, &opts, &|p| {
        if let Progress::Loading { done, total } = p {
            loading.set_length(total as u64);
            loading.set_position(done as u64);
        }
    });
    loading.finish_and_clear();
    let rec = rec?;
    eprintln!(
        "reconstructed a triplane field from {} input views at {resolution}: prepare {:.2} s, model {:.2} s",
        rec.prepared.inputs.len(),
        rec.timings.prepare_s,
        rec.timings.model_s
    );
    Ok(rec)
}

/// A reconstruction and its timings, for `reconstruct` and `eval`.
pub(crate) fn run_reconstruction(args: &ModelArgs, dataset: &Dataset) -> Result<Reconstruction> {
    let model = load_model(args)?;
    let resolution = model_resolution(args, &model)?;
    let schedule = args.schedule.map_or(model.config.schedule, Into::into);
    let opts = ReconstructOptions {
        prepare: prepare_options(args, resolution),
        schedule,
        merge: args.merge.map(Into::into),
        prune: !args.no_prune,
        composite: match args.composite {
            true => Some((args.composite_flags.options()?, args.composite_flags.max_size)),
            false => None,
        },
    };
    let loading = bar(0, "loading");
    let modelling = ProgressBar::hidden();
    let rec = reconstruct(&model, dataset, &opts, &|p| match p {
        Progress::Loading { done, total } => {
            loading.set_length(total as u64);
            loading.set_position(done as u64);
        }
        Progress::Model { done, total } => {
            if modelling.is_hidden() && done == 0 {
                loading.finish_and_clear();
            }
            modelling.set_length(total as u64);
            modelling.set_position(done as u64);
        }
    });
    loading.finish_and_clear();
    let mut rec = rec?;
    eprintln!(
        "reconstructed {} Gaussians from {} input views ({} virtual) at {resolution}: prepare {:.2} s, model {:.2} s",
        rec.scene.len(),
        rec.prepared.inputs.len(),
        rec.prepared.virtual_of.len(),
        rec.timings.prepare_s,
        rec.timings.model_s
    );
    if args.refine > 0 {
        rec.scene = refine(&rec.scene, &rec.prepared.inputs, &refine_settings(args))?.scene;
    }
    Ok(rec)
}
