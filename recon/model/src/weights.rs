//! Loading state dicts: `.safetensors`, or PyTorch `.pt` zip archives (the
//! official checkpoints keep the state dict under the key `model`). candle's
//! pickle reader interprets the pickle itself and never runs code from it.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

/// A weight file could not be used: which file, which tensor, what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    #[error("{}: missing tensor \"{name}\" (expected shape {expected:?})", path.display())]
    Missing { path: PathBuf, name: String, expected: Vec<usize> },
    #[error("{}: tensor \"{name}\" has shape {found:?}, expected {expected:?}", path.display())]
    Shape { path: PathBuf, name: String, expected: Vec<usize>, found: Vec<usize> },
    #[error("{}: tensor \"{name}\": {detail}", path.display())]
    Inconsistent { path: PathBuf, name: String, detail: String },
    #[error(transparent)]
    Tensor(#[from] candle_core::Error),
}

/// Key prefixes of modules that exist only for training losses.
const TRAINING_ONLY: [&str; 2] = ["depth_anything.", "perceptual_loss_module."];

/// The tensors of a checkpoint, by official key name, as float32.
pub struct StateDict {
    path: PathBuf,
    tensors: HashMap<String, Tensor>,
    ignored: usize,
}

impl StateDict {
    /// Reads a `.safetensors` or `.pt`/`.pth` file.
    pub fn load(path: &Path, device: &Device) -> Result<Self, WeightsError> {
        let file_err = |message: String| WeightsError::File { path: path.to_path_buf(), message };
        if !path.exists() {
            return Err(file_err("no such file".into()));
        }
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        let raw: Vec<(String, Tensor)> = if ext == "safetensors" {
            candle_core::safetensors::load(path, device)
                .map_err(|e| file_err(format!("not a readable safetensors file ({e})")))?
                .into_iter()
                .collect()
        } else {
            // Lengths and shapes first: candle allocates what they claim before reading.
            crate::pt_check::check_pt(path)
                .map_err(|e| file_err(format!("not a readable PyTorch zip checkpoint ({e})")))?;
            // Official checkpoints: {"model": state_dict, ...}; plain saves: the state dict itself.
            match candle_core::pickle::read_all_with_key(path, Some("model")) {
                Ok(t) if !t.is_empty() => t,
                _ => candle_core::pickle::read_all(path)
                    .map_err(|e| file_err(format!("not a readable PyTorch zip checkpoint ({e})")))?,
            }
        };
        if raw.is_empty() {
            return Err(file_err("holds no tensors".into()));
        }
        let mut tensors = HashMap::new();
        let mut ignored = 0usize;
        for (name, t) in raw {
            if TRAINING_ONLY.iter().any(|p| name.starts_with(p)) {
                ignored += 1;
                continue;
            }
            let t = if t.dtype() == DType::F32 { t } else { t.to_dtype(DType::F32)? };
            tensors.insert(name, t.to_device(device)?);
        }
        if ignored > 0 {
            tracing::info!(ignored, "ignored training-only tensors (depth / perceptual loss modules)");
        }
        tracing::info!(tensors = tensors.len(), path = %path.display(), "loaded state dict");
        Ok(Self { path: path.to_path_buf(), tensors, ignored })
    }

    /// A state dict from tensors in memory (e.g. a trained model).
    pub fn from_tensors(path: PathBuf, tensors: HashMap<String, Tensor>) -> Self {
        Self { path, tensors, ignored: 0 }
    }

    /// The tensor `name`, checked against `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor, WeightsError> {
        let t = self.tensors.get(name).ok_or_else(|| WeightsError::Missing {
            path: self.path.clone(),
            name: name.to_string(),
            expected: shape.to_vec(),
        })?;
        if t.dims() != shape {
            return Err(WeightsError::Shape {
                path: self.path.clone(),
                name: name.into(),
                expected: shape.to_vec(),
                found: t.dims().to_vec(),
            });
        }
        Ok(t.clone())
    }

    /// The tensors by name.
    pub fn tensors(&self) -> &HashMap<String, Tensor> {
        &self.tensors
    }

    /// Names of the tensors.
    pub fn names(&self) -> impl Iterator<Item = &String> {
        self.tensors.keys()
    }

    /// How many training-only tensors (depth / perceptual loss modules) were skipped.
    pub fn ignored_training_tensors(&self) -> usize {
        self.ignored
    }

    /// The file the tensors came from.
    pub fn path(&self) -> &Path {
        &self.path
    }
}
