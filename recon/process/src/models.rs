//! Which model reconstructs: the bundled default or a checkpoint with its
//! config (the official `.pt` releases or our safetensors), for the CLI and the GUI.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use ttt_model::{ModelConfig, StateDict, TttLrm};

/// A model to load.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum ModelChoice {
    /// The bundled tttlrm-small (assets/models/tttlrm-small).
    #[default]
    Bundled,
    /// The bundled tttlrm-small-triplane (assets/models/tttlrm-small-triplane): the triplane decoder.
    BundledTriplane,
    /// A checkpoint; its config is `config`, else config.json / config.yaml beside it.
    Checkpoint { weights: PathBuf, config: Option<PathBuf> },
}

impl ModelChoice {
    /// A short name for status lines.
    pub fn label(&self) -> String {
        match self {
            ModelChoice::Bundled => "bundled tttlrm-small".into(),
            ModelChoice::BundledTriplane => "bundled tttlrm-small-triplane".into(),
            ModelChoice::Checkpoint { weights, .. } => {
                weights.file_name().map_or_else(|| weights.display().to_string(), |n| n.to_string_lossy().into_owned())
            }
        }
    }
}

/// The config for `checkpoint`: the one given, else config.json or config.yaml beside it.
pub fn find_config(checkpoint: &Path, given: Option<&Path>) -> Result<PathBuf> {
    if let Some(c) = given {
        return Ok(c.to_path_buf());
    }
    let dir = checkpoint.parent().unwrap_or(Path::new("."));
    ["config.json", "config.yaml"].iter().map(|n| dir.join(n)).find(|p| p.is_file()).with_context(|| {
        format!("{}: no config.json or config.yaml beside the checkpoint; choose its config", checkpoint.display())
    })
}

/// Loads the chosen model, with `adjust` applied to its config first.
pub fn load(choice: &ModelChoice, adjust: impl FnOnce(&mut ModelConfig)) -> Result<Arc<TttLrm>> {
    let (weights, config) = match choice {
        ModelChoice::Bundled => return crate::bundled::load(adjust),
        ModelChoice::BundledTriplane => return crate::bundled::load_triplane(adjust),
        ModelChoice::Checkpoint { weights, config } => (weights, config),
    };
    let _span = tracing::info_span!("load_model", checkpoint = %weights.display()).entered();
    let device = candle_core::Device::Cpu;
    let mut cfg = ModelConfig::from_file(&find_config(weights, config.as_deref())?)?;
    adjust(&mut cfg);
    let sd = StateDict::load(weights, &device)?;
    Ok(Arc::new(TttLrm::from_state_dict(cfg, &sd, &device)?))
}
