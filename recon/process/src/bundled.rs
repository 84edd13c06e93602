//! What ships inside the binary, so it is there wherever the program runs:
//! the default model (`assets/models/tttlrm-small`, trained by `ttt-studio
//! train`; see its MODEL_CARD.md) and the demo image set
//! (`assets/scenes/procedural-objects`).
//!
//! The model loads straight from the embedded bytes. Where a folder on disk
//! is needed (the workbench opens image sets by path; `model-card` appends to
//! a checkpoint folder), the embedded files are written once into the user's
//! cache (`$XDG_CACHE_HOME`, else `~/.cache`, else the temp folder), inside a
//! folder whose name carries a hash of the contents, so a newer binary never
//! reuses an older copy. The copy is written beside its final name and renamed into
//! place, so a crash never leaves half a folder to be reused.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use ttt_model::{ModelConfig, StateDict, TttLrm};

macro_rules! asset {
    ($rel:literal) => {
        ($rel, include_bytes!(concat!("../../../assets/", $rel)).as_slice())
    };
}

const WEIGHTS: &[u8] = include_bytes!("../../../assets/models/tttlrm-small/model.safetensors");
const CONFIG: &str = include_str!("../../../assets/models/tttlrm-small/config.json");
/// The bundled triplane model (the same backbone fine-tuned with the triplane decoder).
const TRIPLANE_WEIGHTS: &[u8] = include_bytes!("../../../assets/models/tttlrm-small-triplane/model.safetensors");
const TRIPLANE_CONFIG: &str = include_str!("../../../assets/models/tttlrm-small-triplane/config.json");

/// The checkpoint folder's files (weights and config are the ones above).
const CHECKPOINT: &[(&str, &[u8])] = &[
    ("model.safetensors", WEIGHTS),
    ("config.json", CONFIG.as_bytes()),
    asset!("models/tttlrm-small/train_state.json"),
    asset!("models/tttlrm-small/optimizer.safetensors"),
    asset!("models/tttlrm-small/MODEL_CARD.md"),
];

/// The bundled image set: 12 procedural views with exact cameras.
const SCENE: &[(&str, &[u8])] = &[
    asset!("scenes/procedural-objects/opencv_cameras.json"),
    asset!("scenes/procedural-objects/images/000.png"),
    asset!("scenes/procedural-objects/images/001.png"),
    asset!("scenes/procedural-objects/images/002.png"),
    asset!("scenes/procedural-objects/images/003.png"),
    asset!("scenes/procedural-objects/images/004.png"),
    asset!("scenes/procedural-objects/images/005.png"),
    asset!("scenes/procedural-objects/images/006.png"),
    asset!("scenes/procedural-objects/images/007.png"),
    asset!("scenes/procedural-objects/images/008.png"),
    asset!("scenes/procedural-objects/images/009.png"),
    asset!("scenes/procedural-objects/images/010.png"),
    asset!("scenes/procedural-objects/images/011.png"),
];

/// The bundled model's checkpoint folder (a copy in the user's cache), to score or resume.
pub fn checkpoint_dir() -> Result<PathBuf> {
    materialize("tttlrm-small", CHECKPOINT, "models/tttlrm-small/")
}

/// The bundled procedural scene (a copy in the user's cache), for File > Open bundled scene and `view`.
pub fn scene_dir() -> Result<PathBuf> {
    materialize("procedural-objects", SCENE, "scenes/procedural-objects/")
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

/// The bundled triplane model (`assets/models/tttlrm-small-triplane`), config adjusted by the caller.
pub fn load_triplane(adjust: impl FnOnce(&mut ModelConfig)) -> Result<Arc<TttLrm>> {
    let device = candle_core::Device::Cpu;
    let value: serde_json::Value =
        serde_json::from_str(TRIPLANE_CONFIG).context("the bundled triplane config is not JSON")?;
    let mut config =
        ModelConfig::from_value(&value).map_err(|e| anyhow::anyhow!("the bundled triplane config: {e}"))?;
    adjust(&mut config);
    let tensors: HashMap<String, candle_core::Tensor> =
        candle_core::safetensors::load_buffer(TRIPLANE_WEIGHTS, &device)?;
    let sd = StateDict::from_tensors(PathBuf::from("<bundled tttlrm-small-triplane>"), tensors);
    Ok(Arc::new(TttLrm::from_state_dict(config, &sd, &device)?))
}

/// Where copies of the bundled folders go.
fn cache_root() -> PathBuf {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").filter(|v| !v.is_empty()).map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    base.join("ttt-studio")
}

/// FNV-1a over the files' names and bytes: names the copy after what is in it.
fn content_hash(files: &[(&str, &[u8])]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (name, bytes) in files {
        for &b in name.as_bytes().iter().chain([0u8].iter()).chain(bytes.iter()) {
            h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// Writes `files` (paths under `prefix`) into the cache folder `name-<hash>/name` unless it is there.
fn materialize(name: &str, files: &[(&str, &[u8])], prefix: &str) -> Result<PathBuf> {
    // <cache>/<hash>/<name>: the folder keeps its own name (the window shows it).
    let dir = cache_root().join(format!("{name}-{:016x}", content_hash(files))).join(name);
    if dir.is_dir() {
        return Ok(dir);
    }
    let parent = dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent)
        .with_context(|| format!("{}: cannot create the cache folder for the bundled {name}", parent.display()))?;
    let partial = parent.join(format!(".{name}-partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&partial);
    for (path, bytes) in files {
        let rel = path.strip_prefix(prefix).unwrap_or(path);
        let target = partial.join(rel);
        if let Some(p) = target.parent() {
            std::fs::create_dir_all(p).with_context(|| format!("{}: cannot create", p.display()))?;
        }
        std::fs::write(&target, bytes)
            .with_context(|| format!("{}: cannot write the bundled {name}", target.display()))?;
    }
    match std::fs::rename(&partial, &dir) {
        Ok(()) => Ok(dir),
        // Another process put the same copy there first.
        Err(_) if dir.is_dir() => {
            let _ = std::fs::remove_dir_all(&partial);
            Ok(dir)
        }
        Err(e) => Err(e).with_context(|| format!("{}: cannot put the bundled {name} in place", dir.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scene_copy_is_a_complete_dataset_named_by_its_contents() {
        let dir = scene_dir().unwrap();
        assert_eq!(dir.file_name().unwrap(), "procedural-objects");
        assert!(dir.parent().unwrap().file_name().unwrap().to_string_lossy().starts_with("procedural-objects-"));
        for (path, bytes) in SCENE {
            let on_disk = std::fs::read(dir.join(path.strip_prefix("scenes/procedural-objects/").unwrap())).unwrap();
            assert_eq!(&on_disk, bytes, "{path}");
        }
        // Asking again reuses the copy.
        assert_eq!(scene_dir().unwrap(), dir);
        let ds = ttt_datasets::open_dataset(&dir).unwrap();
        assert_eq!(ds.frames.len(), 12);
    }

    #[test]
    fn another_content_gets_another_folder() {
        let a = content_hash(&[("a", b"1")]);
        assert_ne!(a, content_hash(&[("a", b"2")]));
        assert_ne!(a, content_hash(&[("b", b"1")]));
    }

    #[test]
    fn the_checkpoint_copy_loads_as_a_checkpoint() {
        let dir = checkpoint_dir().unwrap();
        let cfg = ModelConfig::from_file(&dir.join("config.json")).unwrap();
        assert_eq!(cfg, config().unwrap());
        assert!(
            dir.join("train_state.json").is_file()
                && dir.join("optimizer.safetensors").is_file()
                && dir.join("MODEL_CARD.md").is_file()
        );
    }
}
