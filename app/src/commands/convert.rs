//! `ttt-studio convert`: any supported scene file to any other.

use std::path::PathBuf;

use anyhow::Result;

/// Convert a Gaussian scene between .ply (any variant in, INRIA out), .glb and .splat.
#[derive(clap::Args, Debug)]
pub struct ConvertArgs {
    pub input: PathBuf,
    pub output: PathBuf,
}

impl ConvertArgs {
    /// Reads the input and writes the output (formats by extension).
    pub fn run(self) -> Result<()> {
        let scene = ttt_formats::scene_file::read_scene(&self.input)?;
        ttt_formats::scene_file::write_scene(&self.output, &scene)?;
        eprintln!("wrote {} ({} Gaussians, SH degree {})", self.output.display(), scene.len(), scene.sh_degree);
        Ok(())
    }
}
