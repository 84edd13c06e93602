//! `ttt-studio cameras`: any dataset's cameras as opencv_cameras.json.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ttt_datasets::cameras_json::write_cameras_json;

use super::support::open;

/// Write the cameras of any supported dataset as opencv_cameras.json (original world frame).
#[derive(clap::Args, Debug)]
pub struct CamerasArgs {
    /// Dataset folder (opencv_cameras.json, transforms.json or a COLMAP model).
    #[arg(long)]
    pub input: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
}

impl CamerasArgs {
    /// Reads the dataset and writes its cameras.
    pub fn run(self) -> Result<()> {
        let dataset = open(&self.input)?;
        let out_dir = existing_parent(&self.out)?;
        let frames: Vec<(String, ttt_scene::Camera)> = dataset
            .frames
            .iter()
            .map(|f| {
                // Relative to the written file where the image lies below it; absolute otherwise.
                let abs = std::fs::canonicalize(&f.image_path).unwrap_or_else(|_| f.image_path.clone());
                let rel = abs.strip_prefix(&out_dir).map(Path::to_path_buf).unwrap_or(abs);
                (rel.to_string_lossy().into_owned(), f.camera)
            })
            .collect();
        write_cameras_json(&self.out, &frames)
            .with_context(|| format!("{}: could not write the cameras", self.out.display()))?;
        eprintln!("wrote {} ({} frames from {})", self.out.display(), frames.len(), dataset.format);
        Ok(())
    }
}

/// The folder `out` will be written into, which must exist.
fn existing_parent(out: &Path) -> Result<PathBuf> {
    let dir = out.parent().map(|p| if p.as_os_str().is_empty() { Path::new(".") } else { p }).unwrap_or(Path::new("."));
    std::fs::canonicalize(dir).map_err(|_| anyhow::anyhow!("{}: the output folder does not exist", dir.display()))
}
