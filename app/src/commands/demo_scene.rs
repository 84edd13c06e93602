//! `ttt-studio demo-scene`: the procedural demo scene as a PLY.

use std::path::PathBuf;

use anyhow::{bail, Result};

/// Write the procedural demo scene as a PLY.
#[derive(clap::Args, Debug)]
pub struct DemoSceneArgs {
    #[arg(long)]
    pub out: PathBuf,
    /// Number of Gaussians.
    #[arg(long, default_value_t = 30_000)]
    pub count: usize,
}

impl DemoSceneArgs {
    /// Generates and writes the scene.
    pub fn run(self) -> Result<()> {
        if self.count == 0 {
            bail!("--count must be at least 1");
        }
        let scene = ttt_scene::demo::demo_scene(self.count);
        ttt_formats::ply::write_ply(&self.out, &scene)?;
        eprintln!("wrote {} ({} Gaussians)", self.out.display(), scene.len());
        Ok(())
    }
}
