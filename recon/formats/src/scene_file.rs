//! Gaussian scene files by extension: `.ply` (INRIA layout; PlayCanvas's
//! compressed layout is recognised by its header), `.compressed.ply` (written
//! compressed), `.glb` (KHR_gaussian_splatting), `.splat` (antimatter15) and
//! `.spz` (Niantic; v2 to v4 read, v3 written). Every write is atomic.

use std::path::{Path, PathBuf};

use crate::ply::{read_ply, write_ply, PlyError};
use ttt_scene::gaussians::GaussianSet;

/// The scene formats, chosen by file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneFormat {
    Ply,
    CompressedPly,
    Glb,
    Splat,
    Spz,
}

/// The extensions the readers take, for file dialogs and drop handling.
pub const SCENE_EXTENSIONS: [&str; 4] = ["ply", "glb", "splat", "spz"];

impl SceneFormat {
    /// The format of `path` by its extension (case-insensitive).
    pub fn from_path(path: &Path) -> Result<Self, SceneFileError> {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_ascii_lowercase();
        if name.ends_with(".compressed.ply") {
            return Ok(Self::CompressedPly);
        }
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("ply") => Ok(Self::Ply),
            Some("spz") => Ok(Self::Spz),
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
    #[error("{}: {error}", path.display())]
    Spz { path: PathBuf, error: crate::spz::SpzError },
    #[error("{}: unknown scene format (use .ply, .compressed.ply, .glb, .splat or .spz)", path.display())]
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
    if matches!(format, SceneFormat::Ply | SceneFormat::CompressedPly) {
        return Ok(read_ply(path)?);
    }
    let bytes = std::fs::read(path).map_err(|error| SceneFileError::Io { path: path.into(), error })?;
    parse_scene(format, &bytes).map_err(|e| e.at(path))
}

/// Why scene bytes could not be decoded (no path yet: see [`read_scene`]).
#[derive(Debug, thiserror::Error)]
pub enum SceneBytesError {
    #[error(transparent)]
    Ply(#[from] crate::ply::PlyProblem),
    #[error(transparent)]
    Spz(#[from] crate::spz::SpzError),
    #[error("{0}")]
    Glb(String),
    #[error("{0}")]
    Splat(String),
}

impl SceneBytesError {
    fn at(self, path: &Path) -> SceneFileError {
        match self {
            Self::Ply(problem) => SceneFileError::Ply(PlyError { path: path.into(), problem }),
            Self::Spz(error) => SceneFileError::Spz { path: path.into(), error },
            Self::Glb(m) | Self::Splat(m) => SceneFileError::format(path, m),
        }
    }
}

/// Decodes the bytes of a scene file in `format`.
pub fn parse_scene(format: SceneFormat, bytes: &[u8]) -> Result<GaussianSet, SceneBytesError> {
    Ok(match format {
        SceneFormat::Ply | SceneFormat::CompressedPly => crate::ply::parse_ply(bytes, &mut |_| {})?,
        SceneFormat::Glb => crate::glb::parse_glb(bytes).map_err(|e| SceneBytesError::Glb(e.0))?,
        SceneFormat::Splat => crate::splat::parse_splat(bytes).map_err(SceneBytesError::Splat)?,
        SceneFormat::Spz => crate::spz::parse_spz(bytes)?.0,
    })
}

/// Writes a scene in the format its extension names, atomically.
pub fn write_scene(path: &Path, set: &GaussianSet) -> Result<(), SceneFileError> {
    let _span = tracing::info_span!("write_scene", path = %path.display(), gaussians = set.len()).entered();
    match SceneFormat::from_path(path)? {
        SceneFormat::Ply => Ok(write_ply(path, set)?),
        SceneFormat::CompressedPly => Ok(crate::ply::write_compressed_ply(path, set)?),
        SceneFormat::Spz => {
            let spz_err = |error| SceneFileError::Spz { path: path.into(), error };
            let bytes = crate::spz::encode_spz(set, &crate::spz::SpzWriteOptions::default()).map_err(spz_err)?;
            ttt_scene::atomic_write::write_atomic(path, |w| std::io::Write::write_all(w, &bytes))
                .map_err(|error| SceneFileError::Io { path: path.into(), error })
        }
        SceneFormat::Glb => crate::glb::write_glb(path, set),
        SceneFormat::Splat => {
            set.validate().map_err(|e| SceneFileError::format(path, e.to_string()))?;
            let bytes = crate::splat::encode_splat(set);
            ttt_scene::atomic_write::write_atomic(path, |w| std::io::Write::write_all(w, &bytes))
                .map_err(|error| SceneFileError::Io { path: path.into(), error })
        }
    }
}
