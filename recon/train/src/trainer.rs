//! The training loop for tttLRM: AdamW with linear warm-up and cosine decay,
//! global gradient-norm clipping, checkpoints (weights as safetensors with the
//! official key names, the config as config.json, the optimiser moments, and a
//! JSON of step, options and history) that a later run resumes from exactly.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::{Device, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::adam::Adam;
use super::losses::LossWeights;
use super::lrm::{sample_loss, Objective, TrainSample, TrainableModel};
use super::recipe::DataRecipe;
use super::refine::DifferentiableRenderer;
use ttt_model::{ModelConfig, Schedule, StateDict};

/// Optimiser and schedule settings (kept in the checkpoint).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Total steps of the cosine schedule.
    pub total_steps: usize,
    pub peak_lr: f64,
    pub warmup_steps: usize,
    /// Final learning rate as a fraction of the peak.
    pub min_lr_ratio: f64,
    pub weight_decay: f64,
    /// Clip the global gradient norm to this.
    pub clip_norm: f64,
    pub seed: u64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            total_steps: 2000,
            peak_lr: 4e-4,
            warmup_steps: 100,
            min_lr_ratio: 0.1,
            weight_decay: 0.05,
            clip_norm: 1.0,
            seed: 0,
        }
    }
}

impl TrainOptions {
    /// The learning-rate multiplier at `step` (0-based): linear warm-up, then cosine.
    pub fn lr_scale(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = ((step - self.warmup_steps) as f64 / span).min(1.0);
        self.min_lr_ratio + (1.0 - self.min_lr_ratio) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

/// One logged step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogEntry {
    pub step: usize,
    pub loss: f32,
    /// PSNR of the target renders (from their MSE).
    pub psnr: f32,
    pub lr: f64,
    pub grad_norm: f64,
    pub seconds: f64,
}

/// One invocation of training (for the model card).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub from_step: usize,
    pub to_step: usize,
    /// Schedule, input and target views, data source, as the command gave them.
    pub recipe: String,
    pub wall_seconds: f64,
    pub hardware: String,
}

/// What a checkpoint's `train_state.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub step: usize,
    pub options: TrainOptions,
    pub history: Vec<LogEntry>,
    /// Wall seconds of training so far, all runs.
    pub seconds: f64,
    /// The runs that made this checkpoint.
    #[serde(default)]
    pub runs: Vec<RunRecord>,
    /// What the steps optimise (checkpoints from before the choice: Gaussians).
    #[serde(default)]
    pub objective: Objective,
    /// Name prefixes of the weights being trained; the others stay fixed (all trained when `None`).
    #[serde(default)]
    pub trainable: Option<Vec<String>>,
    /// The data and losses of the latest run (checkpoints from before it was kept: `None`).
    #[serde(default)]
    pub data: Option<DataRecipe>,
}

/// A model being trained.
pub struct Trainer {
    pub model: TrainableModel,
    pub state: TrainState,
    names: Vec<String>,
    opt: Adam,
    /// Optimiser moments of frozen weights, carried from the checkpoint so that
    /// a later run that trains them again resumes where they were.
    frozen_moments: HashMap<String, Tensor>,
}

impl Trainer {
    /// A fresh run from initial weights.
    pub fn new(config: ModelConfig, weights: &StateDict, options: TrainOptions) -> Result<Self> {
        Self::new_partial(config, weights, options, None)
    }

    /// A fresh run that trains only the weights whose names start with one of `trainable`.
    pub fn new_partial(
        config: ModelConfig,
        weights: &StateDict,
        options: TrainOptions,
        trainable: Option<Vec<String>>,
    ) -> Result<Self> {
        // An empty prefix list means every weight (`--train-all` on resume).
        let trainable = trainable.filter(|p| !p.is_empty());
        let model = TrainableModel::from_state_dict_partial(config, weights, trainable.as_deref())?;
        let names: Vec<String> = model.vars.keys().cloned().collect();
        let mut opt = Adam::new(model.vars.values().map(|v| (v.clone(), options.peak_lr)).collect())?;
        opt.weight_decay = options.weight_decay;
        Ok(Self {
            model,
            state: TrainState {
                step: 0,
                options,
                history: Vec::new(),
                seconds: 0.0,
                runs: Vec::new(),
                objective: Objective::Gaussians,
                trainable,
                data: None,
            },
            names,
            opt,
            frozen_moments: HashMap::new(),
        })
    }

    /// Resumes from a checkpoint folder written by `save`.
    pub fn resume(dir: &Path) -> Result<Self> {
        Self::resume_with(dir, None, None)
    }

    /// Resumes, optionally training only the weights under the name prefixes
    /// `trainable` from now on, with tensors the checkpoint lacks taken from
    /// `fill` (a head added to a trained model); they start with zero moments.
    pub fn resume_with(dir: &Path, trainable: Option<Vec<String>>, fill: Option<&StateDict>) -> Result<Self> {
        let err = |m: String| candle_core::Error::Msg(format!("{}: {m}", dir.display()));
        let config = ModelConfig::from_file(&dir.join("config.json")).map_err(|e| err(e.to_string()))?;
        let loaded = StateDict::load(&dir.join("model.safetensors"), &Device::Cpu).map_err(|e| err(e.to_string()))?;
        let mut tensors = loaded.tensors().clone();
        let mut added = Vec::new();
        for (name, t) in fill.map(|f| f.tensors().iter()).into_iter().flatten() {
            if !tensors.contains_key(name) {
                tensors.insert(name.clone(), t.clone());
                added.push(name.clone());
            }
        }
        let weights = StateDict::from_tensors(dir.join("model.safetensors"), tensors);
        let text =
            std::fs::read_to_string(dir.join("train_state.json")).map_err(|e| err(format!("train_state.json: {e}")))?;
        let mut state: TrainState = serde_json::from_str(&text).map_err(|e| err(format!("train_state.json: {e}")))?;
        if let Some(t) = trainable {
            state.trainable = (!t.is_empty()).then_some(t);
        }
        let mut t = Self::new_partial(config, &weights, state.options.clone(), state.trainable.clone())?;
        let moments = candle_core::safetensors::load(dir.join("optimizer.safetensors"), &Device::Cpu)?;
        let pairs = t
            .names
            .iter()
            .map(|n| match (moments.get(&format!("m.{n}")), moments.get(&format!("v.{n}"))) {
                (Some(m), Some(v)) => Ok((m.clone(), v.clone())),
                _ if added.contains(n) => {
                    let zeros = t.model.vars[n].zeros_like()?;
                    Ok((zeros.clone(), zeros))
                }
                _ => Err(err(format!("optimizer.safetensors lacks the moments of {n}"))),
            })
            .collect::<Result<Vec<_>>>()?;
        t.opt.restore(state.step, pairs)?;
        t.frozen_moments = moments
            .into_iter()
            .filter(|(k, _)| {
                let name = k.strip_prefix("m.").or_else(|| k.strip_prefix("v.")).unwrap_or(k);
                t.model.frozen.contains_key(name)
            })
            .collect();
        t.state = state;
        Ok(t)
    }

    /// Changes the peak learning rate of the schedule from the next step on.
    pub fn set_peak_lr(&mut self, lr: f64) {
        self.state.options.peak_lr = lr;
        for p in &mut self.opt.params {
            p.lr = lr;
        }
    }

    /// Writes weights, config, optimiser moments and state into `dir` (each file atomically).
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir)?;
        self.model.save(&dir.join("model.safetensors"))?;
        let mut moments: HashMap<String, Tensor> = self.frozen_moments.clone();
        for (i, n) in self.names.iter().enumerate() {
            let (m, v) = self.opt.moments(i);
            moments.insert(format!("m.{n}"), m.clone());
            moments.insert(format!("v.{n}"), v.clone());
        }
        let optimizer = dir.join("optimizer.safetensors");
        ttt_scene::atomic_write::write_atomic_via(&optimizer, |tmp| candle_core::safetensors::save(&moments, tmp))?;
        let write_json = |name: &str, v: &serde_json::Value| -> Result<()> {
            let text = serde_json::to_string_pretty(v).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            ttt_scene::atomic_write::write_atomic(&dir.join(name), |w| std::io::Write::write_all(w, text.as_bytes()))?;
            Ok(())
        };
        write_json("config.json", &self.model.config.to_json())?;
        write_json(
            "train_state.json",
            &serde_json::to_value(&self.state).map_err(|e| candle_core::Error::Msg(e.to_string()))?,
        )?;
        Ok(())
    }

    /// Trains `steps` more steps on samples from `next_sample(step)`; `progress`
    /// gets every step's log; stops early when `cancel` is set.
    pub fn train(
        &mut self,
        steps: usize,
        schedule: &mut dyn FnMut(usize) -> Schedule,
        next_sample: &mut dyn FnMut(usize) -> Result<TrainSample>,
        renderer: &dyn DifferentiableRenderer,
        loss: &LossWeights,
        progress: &mut dyn FnMut(&LogEntry),
        cancel: &AtomicBool,
    ) -> Result<()> {
        let _span = tracing::info_span!("train", from = self.state.step, steps).entered();
        for _ in 0..steps {
            if cancel.load(Ordering::Relaxed) {
                break;
            }
            let start = Instant::now();
            let step = self.state.step;
            let sample = next_sample(step)?;
            let model = self.model.model()?;
            let (l, renders) = sample_loss(&model, &sample, schedule(step), renderer, loss, self.state.objective)?;
            let grads = l.backward()?;
            let norm = self.opt.grad_norm(&grads)?;
            let clip = if norm > self.state.options.clip_norm && norm.is_finite() {
                self.state.options.clip_norm / norm
            } else {
                1.0
            };
            if !norm.is_finite() {
                candle_core::bail!("step {step}: the gradient is not finite (loss {})", l.to_scalar::<f32>()?);
            }
            let lr_scale = self.state.options.lr_scale(step);
            self.opt.step_scaled(&grads, lr_scale, clip)?;
            let mut mse = 0.0f64;
            for (img, target) in &renders {
                mse += (img - target)?.sqr()?.mean_all()?.to_scalar::<f32>()? as f64;
            }
            mse /= renders.len().max(1) as f64;
            let seconds = start.elapsed().as_secs_f64();
            let entry = LogEntry {
                step: step + 1,
                loss: l.to_scalar::<f32>()?,
                psnr: (-10.0 * mse.max(1e-10).log10()) as f32,
                lr: self.state.options.peak_lr * lr_scale,
                grad_norm: norm,
                seconds,
            };
            progress(&entry);
            self.state.history.push(entry);
            self.state.step += 1;
            self.state.seconds += seconds;
        }
        Ok(())
    }
}
