//! `ttt-studio convert`: any supported scene file to any other.

use std::path::PathBuf;

use anyhow::Result;

/// Convert a Gaussian scene between .ply (any variant in, INRIA out), .compressed.ply, .glb, .splat and .spz.
#[derive(clap::Args, Debug)]
pub struct ConvertArgs {
    pub input: PathBuf,
    pub output: PathBuf,
    /// The input holds SPZ's nominal RUB frame (Niantic's own captures): turn it into the PLY frame.
    /// Files from splat-transform and most converters store the PLY's values and need no flag.
    #[arg(long)]
    pub from_rub: bool,
}

impl ConvertArgs {
    /// Reads the input and writes the output (formats by extension).
    pub fn run(self) -> Result<()> {
        let mut scene = ttt_formats::scene_file::read_scene(&self.input)?;
        if self.from_rub {
            scene = ttt_formats::spz::rub_to_ply_frame(&scene);
        }
        ttt_formats::scene_file::write_scene(&self.output, &scene)?;
        eprintln!("wrote {} ({} Gaussians, SH degree {})", self.output.display(), scene.len(), scene.sh_degree);
        Ok(())
    }
}
