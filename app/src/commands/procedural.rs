//! `ttt-studio procedural`: one procedural scene as a posed image folder.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use ttt_scene::Resolution;

use super::args::{parse_resolution, ProceduralArg};

/// Write a procedural scene as a posed dataset (PNG images + opencv_cameras.json).
#[derive(clap::Args, Debug)]
pub struct ProceduralArgs {
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 77)]
    pub seed: u64,
    /// Which scene of the seed's sequence (classic: every third is a room; captures:
    /// turntable, forward-facing, tabletop, walkthrough in turn).
    #[arg(long, default_value_t = 0)]
    pub index: u64,
    /// Which procedural scenes.
    #[arg(long, value_enum, default_value_t = ProceduralArg::Classic)]
    pub set: ProceduralArg,
    #[arg(long, default_value_t = 12)]
    pub views: usize,
    /// Image size as HxW.
    #[arg(long, default_value = "128x192", value_parser = parse_resolution)]
    pub resolution: Resolution,
}

impl ProceduralArgs {
    /// Renders the views and writes the folder.
    pub fn run(self) -> Result<()> {
        let out = &self.out;
        if self.views < 2 {
            bail!("--views must be at least 2");
        }
        std::fs::create_dir_all(out.join("images")).with_context(|| format!("{}: cannot create", out.display()))?;
        let set = ttt_train::procedural::ProceduralSet::from(self.set);
        let rendered = ttt_train::data::procedural_views(self.seed, self.index, set, self.views, self.resolution);
        let mut frames = Vec::with_capacity(rendered.len());
        for v in &rendered {
            let name = format!("images/{:03}.png", v.frame);
            let path = out.join(&name);
            ttt_datasets::image_file::save_png(&ttt_datasets::image_file::to_rgb8(&v.rgb), &path)
                .with_context(|| format!("{}: cannot write", path.display()))?;
            frames.push((name, v.camera));
        }
        ttt_datasets::cameras_json::write_cameras_json(&out.join("opencv_cameras.json"), &frames)?;
        eprintln!(
            "wrote {} ({} views of procedural scene {} ({}) of seed {}, {})",
            out.display(),
            frames.len(),
            self.index,
            set.kind(self.index).name(),
            self.seed,
            self.resolution
        );
        Ok(())
    }
}
