//! The bundled default model (`assets/models/tttlrm-small`, trained by
//! `ttt-studio train`; see its MODEL_CARD.md), compiled into the binary so it
//! is there wherever the program runs.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use ttt_recon::model::{ModelConfig, StateDict, TttLrm};

const WEIGHTS: &[u8] = include_bytes!("../../assets/models/tttlrm-small/model.safetensors");
const CONFIG: &str = include_str!("../../assets/models/tttlrm-small/config.json");

/// The checkpoint folder in the source tree (to resume training from).
pub fn checkpoint_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/tttlrm-small")
}

/// The bundled procedural scene (12 views with exact cameras), for File > Open bundled scene.
pub fn scene_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes/procedural-objects")
}

/// The bundled model's config.
pub fn config() -> Result<ModelConfig> {
    let value: serde_json::Value = serde_json::from_str(CONFIG).context("the bundled config is not JSON")?;
    ModelConfig::from_value(&value).map_err(|e| anyhow::anyhow!("the bundled config: {e}"))
}

/// The bundled model, with `config` adjusted by the caller if given.
pub fn load(adjust: impl FnOnce(&mut ModelConfig)) -> Result<Arc<TttLrm>> {
    let device = candle_core::Device::Cpu;
    let mut config = config()?;
    adjust(&mut config);
    let tensors: HashMap<String, candle_core::Tensor> = candle_core::safetensors::load_buffer(WEIGHTS, &device)?;
    let sd = StateDict::from_tensors(PathBuf::from("<bundled tttlrm-small>"), tensors);
    Ok(Arc::new(TttLrm::from_state_dict(config, &sd, &device)?))
}
