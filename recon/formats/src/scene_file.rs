//! Gaussian scene files by extension: `.ply` (INRIA layout), `.glb`
//! (KHR_gaussian_splatting) and `.splat` (antimatter15). Every write is atomic.

use std::path::{Path, PathBuf};

use crate::ply::{read_ply, write_ply, PlyError};
use ttt_scene::gaussians::GaussianSet;

/// The scene formats, chosen by file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneFormat {
    Ply,
    Glb,
    Splat,
}

impl SceneFormat {
    /// The format of `path` by its extension (case-insensitive).
    pub fn from_path(path: &Path) -> Result<Self, SceneFileError> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("ply") => Ok(Self::Ply),
            Some("glb") => Ok(Self::Glb),
            Some("splat") => Ok(Self::Splat),
            _ => Err(SceneFileError::UnknownExtension { path: path.into() }),
        }
    }
}

/// A scene file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum SceneFileError {
    #[error(transparent)]
    Ply(#[from] PlyError),
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
    #[error("{}: no such file", path.display())]
    NotFound { path: PathBuf },
    #[error("{}: unknown scene format (use .ply, .glb or .splat)", path.display())]
    UnknownExtension { path: PathBuf },
}

impl SceneFileError {
    pub(crate) fn format(path: &Path, message: impl Into<String>) -> Self {
        Self::Format { path: path.into(), message: message.into() }
    }
}

/// Reads a scene in any supported format.
pub fn read_scene(path: &Path) -> Result<GaussianSet, SceneFileError> {
    if !path.exists() {
        return Err(SceneFileError::NotFound { path: path.into() });
    }
    let format = SceneFormat::from_path(path)?;
    let _span = tracing::info_span!("read_scene", path = %path.display()).entered();
    if format == SceneFormat::Ply {
        return Ok(read_ply(path)?);
    }
    let bytes = std::fs::read(path).map_err(|error| SceneFileError::Io { path: path.into(), error })?;
    match format {
        SceneFormat::Glb => crate::glb::parse_glb(&bytes).map_err(|e| SceneFileError::format(path, e.0)),
        _ => crate::splat::parse_splat(&bytes).map_err(|m| SceneFileError::format(path, m)),
    }
}

/// Writes a scene in the format its extension names, atomically.
pub fn write_scene(path: &Path, set: &GaussianSet) -> Result<(), SceneFileError> {
    let _span = tracing::info_span!("write_scene", path = %path.display(), gaussians = set.len()).entered();
    match SceneFormat::from_path(path)? {
        SceneFormat::Ply => Ok(write_ply(path, set)?),
        SceneFormat::Glb => crate::glb::write_glb(path, set),
        SceneFormat::Splat => {
            set.validate().map_err(|e| SceneFileError::format(path, e.to_string()))?;
            let bytes = crate::splat::encode_splat(set);
            ttt_scene::atomic_write::write_atomic(path, |w| std::io::Write::write_all(w, &bytes))
                .map_err(|error| SceneFileError::Io { path: path.into(), error })
        }
    }
}
