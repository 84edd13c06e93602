//! `ttt-studio train`: trains tttLRM (from scratch or resuming a checkpoint
//! folder) on procedural scenes or a real dataset, saves checkpoints and
//! rewrites the folder's MODEL_CARD.md after each save.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::ValueEnum;
use ttt_model::random_init::random_state_dict;
use ttt_model::{ModelConfig, StateDict};
use ttt_raster::diff::CpuDiffRenderer;
use ttt_raster::RenderSettings;
use ttt_train::data::TrainData;
use ttt_train::losses::LossWeights;
use ttt_train::lrm::Objective;
use ttt_train::prefetch::Prefetch;
use ttt_train::procedural::ProceduralSet;
use ttt_train::recipe::{DataRecipe, ScheduleRecipe, TrainRecipe};
use ttt_train::trainer::{RunRecord, TrainOptions, Trainer};

use super::args::ProceduralArg;
use super::model_card::{hardware, recent_psnr, write_card};
use super::support::bar;

/// The bundled model's shape: small enough to train and run on a laptop CPU.
pub fn small_config() -> ModelConfig {
    let mut c = ModelConfig::new(64, 4, 32, 64, 2);
    c.image_size = Some((64, 96));
    c.miniupdate_views = 4;
    c
}

/// The training schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TrainScheduleArg {
    /// Every step feed-forward with all input views.
    Full,
    /// Every step streamed in chunks, cycling through 1, 2, ... chunks of input views.
    Ar,
    /// Alternating: full on even steps, ar on odd ones.
    Mixed,
}

impl From<TrainScheduleArg> for ScheduleRecipe {
    fn from(s: TrainScheduleArg) -> Self {
        match s {
            TrainScheduleArg::Full => ScheduleRecipe::Full,
            TrainScheduleArg::Ar => ScheduleRecipe::Ar,
            TrainScheduleArg::Mixed => ScheduleRecipe::Mixed,
        }
    }
}

/// Train tttLRM (procedural scenes by default) into a checkpoint folder; --resume continues it.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Checkpoint folder (model.safetensors, config.json, optimizer.safetensors, train_state.json, MODEL_CARD.md).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out.
    #[arg(long)]
    pub resume: bool,
    /// Steps to train in this run.
    #[arg(long, default_value_t = 500)]
    pub steps: usize,
    /// Model config for a new run (default: the bundled small model's shape).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Train on this posed dataset instead of procedural scenes (on --resume: the run's own unless given).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Which procedural scenes to train on, without --data (default: classic for a new run, the
    /// run's own on --resume).
    #[arg(long, value_enum, conflicts_with = "data")]
    pub procedural: Option<ProceduralArg>,
    /// Input views a step sees (default 8; on --resume the run's own).
    #[arg(long)]
    pub input_views: Option<usize>,
    /// Target views a step renders (default 4; on --resume the run's own).
    #[arg(long)]
    pub target_views: Option<usize>,
    /// The fast-weight schedule of the steps (default mixed; on --resume the run's own).
    #[arg(long, value_enum)]
    pub schedule: Option<TrainScheduleArg>,
    /// Save a checkpoint every this many steps.
    #[arg(long, default_value_t = 100)]
    pub save_every: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Peak learning rate (default 4e-4 for a new run; on --resume it replaces the checkpoint's).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Length of the cosine schedule (default: --steps for a new run; kept on --resume unless given).
    #[arg(long)]
    pub total_steps: Option<usize>,
    /// Weight of the point loss on procedural scenes (each input pixel's Gaussian
    /// against the surface point it sees; not in the paper); 0 turns it off (default 0 for a
    /// new run, the run's own on --resume).
    #[arg(long)]
    pub point_loss: Option<f32>,
    /// What the steps optimise: the Gaussians' renders, the novel-view head's
    /// direct renders (TTT-LVSM pretraining), or both (default: gaussians for a
    /// new run, the checkpoint's own on --resume).
    #[arg(long, value_enum)]
    pub objective: Option<ObjectiveArg>,
    /// Start a new run from this checkpoint folder's weights (fine-tuning a
    /// pretrained backbone): its config is used, tensors it lacks (a head it was
    /// not trained with) start from the seeded random init; a fresh optimiser.
    #[arg(long, conflicts_with_all = ["resume", "config"])]
    pub init: Option<PathBuf>,
    /// Train only the weights whose names start with this (repeatable; e.g.
    /// `novel_view.` to fit the novel-view head to a fixed backbone); a new run only.
    /// On --resume, tensors the checkpoint lacks (a head it never had) start from the seeded random init.
    #[arg(long)]
    pub train_only: Vec<String>,
    /// On --resume, train every weight again (after a --train-only run).
    #[arg(long, conflicts_with = "train_only", requires = "resume")]
    pub train_all: bool,
    /// Which decoder the steps train: `triplane` renders the triplane decoder's field at the
    /// targets (the decoder is added, randomly initialised, to --init weights that lack it;
    /// shape R 96 in 8x8 patches, 32 channels, 64 hidden units, the unit box with a shell of
    /// 0.5 around it, a detail path of 128 units) and sets the objective; `gaussian`
    /// (default) keeps --objective.
    #[arg(long, value_enum, conflicts_with = "objective")]
    pub decoder: Option<DecoderArg>,
    /// With --init weights whose triplane decoder has no shell: grow each plane by a ring of
    /// this many tokens a side, which becomes the contracted shell beyond the box (2 gives
    /// an 8x8-token model the default's 0.5).
    #[arg(long, requires = "init")]
    pub grow_shell: Option<usize>,
    /// With --init weights whose triplane decoder has no detail path: add one of this many
    /// hidden units (its output layer starts at zero, so the model starts where it was).
    #[arg(long, requires = "init")]
    pub grow_detail: Option<usize>,
}

/// The decoder a run trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DecoderArg {
    Gaussian,
    Triplane,
}

/// The training objective.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ObjectiveArg {
    Gaussians,
    NovelView,
    Both,
}

impl From<ObjectiveArg> for Objective {
    fn from(o: ObjectiveArg) -> Self {
        match o {
            ObjectiveArg::Gaussians => Objective::Gaussians,
            ObjectiveArg::NovelView => Objective::NovelView,
            ObjectiveArg::Both => Objective::Both,
        }
    }
}

/// The weights of `dir` with any tensor of `config`'s random init that they lack (and a
/// random triplane decoder when `triplane` and they have none).
fn init_weights(
    dir: &std::path::Path,
    seed: u64,
    triplane: bool,
    grow_shell: Option<usize>,
    grow_detail: Option<usize>,
) -> Result<(ModelConfig, StateDict)> {
    let config = ModelConfig::from_file(&dir.join("config.json"))
        .with_context(|| format!("{}: cannot read the config to start from", dir.display()))?;
    let loaded = StateDict::load(&dir.join("model.safetensors"), &candle_core::Device::Cpu)
        .with_context(|| format!("{}: cannot read the weights to start from", dir.display()))?;
    let mut random = random_state_dict(&config, seed, &candle_core::Device::Cpu)?.tensors().clone();
    if triplane && !loaded.tensors().contains_key(ttt_model::triplane::TOKENS_KEY) {
        let shape = ttt_model::triplane::TriplaneShape::default();
        random.extend(ttt_model::triplane::random_triplane(config.d, shape, seed, &candle_core::Device::Cpu)?);
    }
    let mut tensors = loaded.tensors().clone();
    if let Some(ring) = grow_shell {
        ttt_model::triplane::grow_shell(&mut tensors, ring).with_context(|| format!("{}", dir.display()))?;
        // The grown tokens and the shell are this run's; the random ones would not fit.
        random.retain(|name, _| !name.starts_with("triplane."));
    }
    if let Some(hidden) = grow_detail {
        ttt_model::triplane::grow_detail(&mut tensors, hidden, seed).with_context(|| format!("{}", dir.display()))?;
    }
    for (name, t) in &random {
        match tensors.get(name) {
            Some(have) if have.dims() != t.dims() => {
                bail!("{}: {name} has shape {:?}, the config needs {:?}", dir.display(), have.dims(), t.dims())
            }
            Some(_) => {}
            None => {
                tensors.insert(name.clone(), t.clone());
            }
        }
    }
    Ok((config, StateDict::from_tensors(dir.join("model.safetensors"), tensors)))
}

impl TrainArgs {
    /// Trains for `--steps` steps, saving every `--save-every`.
    pub fn run(self) -> Result<()> {
        // Before any candle op: see docs/benchmarks.md, "Training step: LaCT and attention as ops".
        ttt_model::threads::serial_candle_elementwise();
        let c = &self;
        let trainable = (!c.train_only.is_empty()).then(|| c.train_only.clone());
        let mut trainer = if c.resume {
            let trainable = if c.train_all { Some(Vec::new()) } else { trainable.clone() };
            let config = ModelConfig::from_file(&c.out.join("config.json"))
                .with_context(|| format!("{}: cannot resume", c.out.display()))?;
            let fill = random_state_dict(&config, c.seed, &candle_core::Device::Cpu)?;
            let mut t = Trainer::resume_with(&c.out, trainable, Some(&fill))
                .with_context(|| format!("{}: cannot resume", c.out.display()))?;
            if let Some(lr) = c.lr {
                t.set_peak_lr(lr);
            }
            t
        } else {
            if c.out.join("model.safetensors").exists() {
                bail!(
                    "{}: already holds a model; pass --resume to continue it, or choose another --out",
                    c.out.display()
                );
            }
            let (config, weights) = match (&c.init, &c.config) {
                (Some(dir), _) => {
                    init_weights(dir, c.seed, c.decoder == Some(DecoderArg::Triplane), c.grow_shell, c.grow_detail)?
                }
                (None, Some(p)) => {
                    let config = ModelConfig::from_file(p)?;
                    let w = random_state_dict(&config, c.seed, &candle_core::Device::Cpu)?;
                    (config, w)
                }
                (None, None) => {
                    let config = small_config();
                    let w = random_state_dict(&config, c.seed, &candle_core::Device::Cpu)?;
                    (config, w)
                }
            };
            if config.image_size.is_none() {
                bail!("the config must give an image size (image_size, image_size_x)");
            }
            let options = TrainOptions {
                total_steps: c.total_steps.unwrap_or(c.steps).max(1),
                peak_lr: c.lr.unwrap_or(4e-4),
                seed: c.seed,
                ..TrainOptions::default()
            };
            Trainer::new_partial(config, &weights, options, trainable)?
        };
        if let Some(o) = c.objective {
            trainer.state.objective = o.into();
        }
        match c.decoder {
            Some(DecoderArg::Triplane) => {
                if trainer
                    .model
                    .vars
                    .keys()
                    .chain(trainer.model.frozen.keys())
                    .all(|k| k != ttt_model::triplane::TOKENS_KEY)
                {
                    bail!("--decoder triplane needs weights with the triplane decoder: start from --init DIR (it is added) or resume such a run");
                }
                trainer.state.objective = Objective::Triplane;
            }
            Some(DecoderArg::Gaussian) if trainer.state.objective == Objective::Triplane => {
                trainer.state.objective = Objective::Gaussians;
            }
            _ => {}
        }
        if let (true, Some(total)) = (c.resume, c.total_steps) {
            trainer.state.options.total_steps = total.max(1);
        }
        let resolution =
            ttt_scene::Resolution::from_hw(trainer.model.config.image_size.context("the config gives no image size")?);
        let data_recipe = self.data_recipe(&trainer);
        let data = match &data_recipe.dataset {
            None => TrainData::Procedural {
                seed: trainer.state.options.seed,
                set: data_recipe.procedural,
                points: data_recipe.point_loss > 0.0,
            },
            Some(dir) => {
                let ds = super::support::open(dir)?;
                let opts = ttt_datasets::prepare::PrepareOptions { resolution, holdout: false, ..Default::default() };
                TrainData::Views(ttt_datasets::prepare::prepare(&ds, &opts, &|_, _| {})?.inputs)
            }
        };
        let recipe = TrainRecipe {
            schedule: data_recipe.schedule,
            input_views: data_recipe.input_views,
            chunk: trainer.model.config.miniupdate_views.max(1),
        };
        let start_step = trainer.state.step;
        if trainer.state.runs.is_empty() && start_step > 0 {
            // A checkpoint from before runs were recorded: one row from its history.
            let wall = trainer.state.history.iter().map(|e| e.seconds).sum();
            trainer.state.runs.push(RunRecord {
                from_step: 0,
                to_step: start_step,
                recipe: "earlier run (mixed, 8 in, 4 targets, procedural)".into(),
                wall_seconds: wall,
                hardware: hardware(),
            });
        }
        // The classic set keeps the recipe's old wording, so earlier rows read the same.
        let data_name = match (&data_recipe.dataset, data_recipe.procedural) {
            (Some(d), _) => d.display().to_string(),
            (None, ProceduralSet::Classic) => "procedural".into(),
            (None, set) => format!("procedural {}", set.name()),
        };
        trainer.state.runs.push(RunRecord {
            from_step: start_step,
            to_step: start_step,
            recipe: format!(
                "{}{}, {} in, {} targets, {data_name}{}",
                match (trainer.state.objective, &c.init) {
                    (Objective::Gaussians, None) => String::new(),
                    (o, None) => format!("{}: ", o.name()),
                    (o, Some(d)) => format!(
                        "{} from {}{}: ",
                        o.name(),
                        d.display(),
                        c.grow_shell.map_or(String::new(), |k| format!(" grown a shell of {k} tokens a side"))
                            + &c.grow_detail.map_or(String::new(), |k| format!(" grown a detail path of {k} units"))
                    ),
                } + &trainer
                    .state
                    .trainable
                    .as_ref()
                    .map_or(String::new(), |p| format!("only {} trained, ", p.join(" "))),
                recipe_label(&recipe),
                data_recipe.input_views,
                data_recipe.target_views,
                if data_recipe.point_loss > 0.0 && data_recipe.dataset.is_none() {
                    format!(", point loss {}", data_recipe.point_loss)
                } else {
                    String::new()
                }
            ),
            wall_seconds: 0.0,
            hardware: hardware(),
        });
        eprintln!(
            "training {} parameters ({resolution}, {} views in, {} targets, objective {}) from step {start_step} for {} steps",
            trainer.model.parameter_count(),
            data_recipe.input_views,
            data_recipe.target_views,
            trainer.state.objective.name(),
            c.steps
        );
        let renderer = CpuDiffRenderer { settings: RenderSettings::WHITE };
        let loss = LossWeights { l1: 0.0, l2: 1.0, ssim: 0.0, points: data_recipe.point_loss };
        let target_views = data_recipe.target_views;
        trainer.state.data = Some(data_recipe);
        let patch = trainer.model.config.patch;
        // The next step's scene renders while this one trains (the same samples either way).
        let mut samples =
            Prefetch::new(move |step| data.sample(step, recipe.input_views_at(step), target_views, resolution, patch));
        let pb = bar(c.steps as u64, "training");
        let cancel = AtomicBool::new(false);
        let started = Instant::now();
        let mut done = 0;
        while done < c.steps {
            let n = c.save_every.max(1).min(c.steps - done);
            trainer.train(
                n,
                &mut |step| recipe.schedule_at(step),
                &mut |step| samples.sample(step),
                &renderer,
                &loss,
                &mut |e| {
                    pb.inc(1);
                    pb.set_message(format!("loss {:.4} psnr {:.2}", e.loss, e.psnr));
                    if e.step % 25 == 0 {
                        tracing::info!(
                            step = e.step,
                            loss = e.loss,
                            psnr = e.psnr,
                            lr = e.lr,
                            grad_norm = e.grad_norm,
                            "train"
                        );
                    }
                },
                &cancel,
            )?;
            done += n;
            let step = trainer.state.step;
            if let Some(run) = trainer.state.runs.last_mut() {
                run.to_step = step;
                run.wall_seconds = started.elapsed().as_secs_f64();
            }
            trainer.save(&c.out)?;
            write_card(&c.out, &trainer)?;
        }
        pb.finish_and_clear();
        let wall = started.elapsed().as_secs_f64();
        eprintln!(
            "trained {} steps in {wall:.0} s; last 50 steps mean training PSNR {:.2} dB; saved {}",
            c.steps,
            recent_psnr(&trainer, trainer.state.step),
            c.out.display()
        );
        Ok(())
    }
}

impl TrainArgs {
    /// The run's data and losses: each option given, else (on --resume) the checkpoint's own,
    /// else the default. A checkpoint from before recipes were kept resumes on the defaults,
    /// and says so.
    fn data_recipe(&self, trainer: &Trainer) -> DataRecipe {
        let stored = trainer.state.data.clone().filter(|_| self.resume);
        if self.resume && stored.is_none() {
            // Name the parts that fall back to the defaults: those the options did not give.
            let d = DataRecipe::default();
            let defaulted: Vec<String> = [
                (self.data.is_none() && self.procedural.is_none())
                    .then(|| format!("--procedural {}", d.procedural.name())),
                self.input_views.is_none().then(|| format!("--input-views {}", d.input_views)),
                self.target_views.is_none().then(|| format!("--target-views {}", d.target_views)),
                self.schedule.is_none().then(|| format!("--schedule {}", d.schedule.name())),
                self.point_loss.is_none().then(|| format!("--point-loss {}", d.point_loss)),
            ]
            .into_iter()
            .flatten()
            .collect();
            if defaulted.is_empty() {
                eprintln!(
                    "{}: the checkpoint does not record its data recipe (it predates that); every part of it is given",
                    self.out.display()
                );
            } else {
                eprintln!(
                    "{}: the checkpoint does not record its data recipe (it predates that); the parts not given \
                     resume on the defaults: {}",
                    self.out.display(),
                    defaulted.join(" ")
                );
            }
        }
        let base = stored.unwrap_or_default();
        let (dataset, procedural) = match (&self.data, self.procedural) {
            (Some(d), _) => (Some(d.clone()), base.procedural),
            (None, Some(p)) => (None, p.into()),
            (None, None) => (base.dataset.clone(), base.procedural),
        };
        DataRecipe {
            dataset,
            procedural,
            schedule: self.schedule.map_or(base.schedule, Into::into),
            input_views: self.input_views.unwrap_or(base.input_views),
            target_views: self.target_views.unwrap_or(base.target_views),
            point_loss: self.point_loss.unwrap_or(base.point_loss),
        }
    }
}

/// The schedule as the runs table records it; `ar` view counts are spelled
/// out so that runs of the old `mixed` recipe (every `ar` step 8 views) stand apart.
fn recipe_label(r: &TrainRecipe) -> String {
    match r.schedule {
        ScheduleRecipe::Full => "full".into(),
        s => {
            let counts: Vec<String> =
                (1..=(r.input_views / r.chunk).max(1)).map(|k| (k * r.chunk).min(r.input_views).to_string()).collect();
            format!("{} (ar steps {} views)", s.name(), counts.join("/"))
        }
    }
}
