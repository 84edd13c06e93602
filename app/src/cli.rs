//! The command line (clap).

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

/// ttt-studio: a workbench for feed-forward 3D reconstruction.
#[derive(Parser, Debug)]
#[command(name = "ttt-studio", version, about)]
pub struct Cli {
    /// More logging (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// Which renderer draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// The CPU reference rasterizer (gsplat classic).
    Cpu,
    /// The wgpu renderer (any adapter, lavapipe included).
    Gpu,
}

/// The fast-weight schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ScheduleArg {
    Full,
    Ar,
}

/// Newton-Schulz precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum NsPrecisionArg {
    /// Float32 (matches the official numerics with the bf16 cast removed).
    F32,
    /// Every operation rounded to bfloat16, as the official code runs it.
    Bf16,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Open the viewer window (the default without a subcommand).
    View {
        /// A scene (.ply, .glb, .splat) to view, or an image set (dataset folder or camera file) to stream.
        file: Option<PathBuf>,
        /// Start streaming the image set as soon as it is open (as if Play were pressed).
        #[arg(long)]
        play: bool,
    },
    /// Render one camera of an opencv_cameras.json to an 8-bit RGB PNG.
    Render {
        /// The scene (.ply).
        #[arg(long)]
        scene: PathBuf,
        /// Cameras in the opencv_cameras.json format.
        #[arg(long)]
        cameras: PathBuf,
        /// Which frame of the camera file.
        #[arg(long, default_value_t = 0)]
        frame: usize,
        /// Output width (default: the frame's w; height follows the aspect if only one is given).
        #[arg(long)]
        width: Option<u32>,
        /// Output height (default: the frame's h).
        #[arg(long)]
        height: Option<u32>,
        /// Background colour as r,g,b in 0..1.
        #[arg(long, default_value = "0,0,0", value_parser = parse_rgb)]
        background: [f32; 3],
        /// Highest SH degree to evaluate.
        #[arg(long, default_value_t = 3)]
        sh_degree: u32,
        #[arg(long, value_enum, default_value_t = Backend::Cpu)]
        backend: Backend,
        /// The PNG to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Convert a Gaussian scene between .ply (any variant in, INRIA out), .glb and .splat.
    Convert {
        input: PathBuf,
        output: PathBuf,
    },
    /// Reconstruct a posed image folder with tttLRM and write the scene (.ply, .glb or .splat).
    Reconstruct {
        #[command(flatten)]
        model: ModelArgs,
        /// The scene to write, in the dataset's original world frame.
        #[arg(long)]
        out: PathBuf,
    },
    /// Score a reconstruction (or an existing scene) on a dataset's held-out views.
    Eval {
        #[command(flatten)]
        model: ModelArgs,
        /// Score this scene (.ply, .glb, .splat; original world frame) instead of reconstructing.
        #[arg(long, conflicts_with = "checkpoint")]
        scene: Option<PathBuf>,
        /// The metrics file to write.
        #[arg(long)]
        json: PathBuf,
        /// Also write each held-out view's render and ground truth as PNGs here.
        #[arg(long)]
        renders: Option<PathBuf>,
    },
    /// Refine a scene (or the dataset's sparse points) by gradient descent against the input views.
    Refine {
        /// Dataset folder (opencv_cameras.json, transforms.json or a COLMAP model).
        #[arg(long)]
        input: PathBuf,
        /// The starting scene (.ply, .glb, .splat; original world frame).
        #[arg(long, conflicts_with = "from_points", required_unless_present = "from_points")]
        scene: Option<PathBuf>,
        /// Start from the dataset's sparse points (COLMAP points3D) instead.
        #[arg(long)]
        from_points: bool,
        /// SH degree of Gaussians made from points.
        #[arg(long, default_value_t = 0)]
        sh_degree: u32,
        #[command(flatten)]
        refine: RefineArgs,
        /// Image size as HxW (default: the first frame scaled to 384 pixels on its long side).
        #[arg(long, value_parser = parse_resolution)]
        resolution: Option<(u32, u32)>,
        /// Also write held-out PSNR/SSIM before and after as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// The refined scene to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Train tttLRM (procedural scenes by default) into a checkpoint folder; --resume continues it.
    Train {
        /// Checkpoint folder (model.safetensors, config.json, optimizer.safetensors, train_state.json, MODEL_CARD.md).
        #[arg(long)]
        out: PathBuf,
        /// Continue the run in --out.
        #[arg(long)]
        resume: bool,
        /// Steps to train in this run.
        #[arg(long, default_value_t = 500)]
        steps: usize,
        /// Model config for a new run (default: the bundled small model's shape).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Train on this posed dataset instead of procedural scenes.
        #[arg(long)]
        data: Option<PathBuf>,
        #[arg(long, default_value_t = 8)]
        input_views: usize,
        #[arg(long, default_value_t = 4)]
        target_views: usize,
        /// full, ar (random input counts in chunks), or mixed (alternating).
        #[arg(long, default_value = "mixed")]
        schedule: String,
        /// Save a checkpoint every this many steps.
        #[arg(long, default_value_t = 100)]
        save_every: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Peak learning rate of a new run.
        #[arg(long, default_value_t = 4e-4)]
        lr: f64,
        /// Length of the cosine schedule (default: --steps for a new run; kept on --resume unless given).
        #[arg(long)]
        total_steps: Option<usize>,
        /// Weight of the point loss on procedural scenes (each input pixel's Gaussian
        /// against the surface point it sees; not in the paper); 0 turns it off.
        #[arg(long, default_value_t = 0.0)]
        point_loss: f32,
    },
    /// Score a checkpoint folder on the procedural test set (and a real dataset) and append it to its MODEL_CARD.md.
    ModelCard {
        /// Checkpoint folder (default: the bundled model's, assets/models/tttlrm-small).
        #[arg(long)]
        dir: Option<PathBuf>,
        #[arg(long, default_value_t = 8)]
        scenes: usize,
        /// Also score feed-forward + this many refine steps.
        #[arg(long, default_value_t = 20)]
        refine: usize,
        /// A real posed dataset to score as well.
        #[arg(long)]
        real: Option<PathBuf>,
    },
    /// Write a procedural scene as a posed dataset (PNG images + opencv_cameras.json).
    Procedural {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 77)]
        seed: u64,
        /// Which scene of the seed's sequence (every third is a room).
        #[arg(long, default_value_t = 0)]
        index: u64,
        #[arg(long, default_value_t = 12)]
        views: usize,
        /// Image size as HxW.
        #[arg(long, default_value = "128x192", value_parser = parse_resolution)]
        resolution: (u32, u32),
    },
    /// Write the cameras of any supported dataset as opencv_cameras.json (original world frame).
    Cameras {
        /// Dataset folder (opencv_cameras.json, transforms.json or a COLMAP model).
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Run tttLRM on tensors in the fixtures' input layout and write the five Gaussian tensors.
    Forward {
        /// Model weights (.safetensors, or a PyTorch .pt such as the official checkpoints).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Model config (official .yaml, or a fixture's config.json).
        #[arg(long)]
        config: PathBuf,
        /// Inputs: image, fxfycxcy, c2w, virtual_fxfycxcy, virtual_c2w, virtual_input_indices.
        #[arg(long)]
        inputs: PathBuf,
        /// Output .safetensors with xyz, features, scaling, rotation, opacity.
        #[arg(long)]
        out: PathBuf,
        /// Override the config's schedule.
        #[arg(long, value_enum)]
        schedule: Option<ScheduleArg>,
        /// Newton-Schulz precision.
        #[arg(long, value_enum, default_value_t = NsPrecisionArg::F32)]
        ns_precision: NsPrecisionArg,
    },
    /// Write the procedural demo scene as a PLY.
    DemoScene {
        #[arg(long)]
        out: PathBuf,
        /// Number of Gaussians.
        #[arg(long, default_value_t = 30_000)]
        count: usize,
    },
}

/// What happens after each chunk when streaming.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MergeArg {
    /// Decode every virtual view so far from the new state.
    Regenerate,
    /// Decode only the new chunk's virtual views and append them.
    PredictMerge,
}

/// The frame poses are normalised to before inference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum NormalizeArg {
    /// The official mean camera.
    Mean,
    /// The first input camera.
    First,
}

/// Refinement options.
#[derive(clap::Args, Debug, Clone)]
pub struct RefineArgs {
    /// Optimisation steps (one view each).
    #[arg(long = "steps", default_value_t = 300)]
    pub steps: usize,
    /// Remove Gaussians below opacity 0.005 every this many steps (0: never).
    #[arg(long, default_value_t = 100)]
    pub prune_every: usize,
    /// Multiplies every learning rate.
    #[arg(long, default_value_t = 1.0)]
    pub lr_scale: f64,
}

/// Dataset and model options shared by `reconstruct` and `eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct ModelArgs {
    /// Dataset folder (opencv_cameras.json, transforms.json or a COLMAP model).
    #[arg(long)]
    pub input: PathBuf,
    /// Model weights (.safetensors, or an official PyTorch .pt); default: the bundled tttlrm-small.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Model config (official .yaml or config.json); default: config.json or config.yaml beside the checkpoint.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Number of input views, chosen by k-means over the non-held-out frames (default: all).
    #[arg(long)]
    pub views: Option<usize>,
    /// Number of virtual views, chosen by k-means over the inputs (default: one per input view).
    #[arg(long)]
    pub virtual_views: Option<usize>,
    /// Model resolution as HxW, e.g. 256x384 (default: the config's image size).
    #[arg(long, value_parser = parse_resolution)]
    pub resolution: Option<(u32, u32)>,
    /// Fast-weight schedule (default: the config's).
    #[arg(long, value_enum)]
    pub schedule: Option<ScheduleArg>,
    /// Views per fast-weight update chunk (ar schedule and streaming; default: the config's).
    #[arg(long)]
    pub chunk: Option<usize>,
    /// Stream the views in chunks and, after each, regenerate or predict-and-merge.
    #[arg(long, value_enum)]
    pub merge: Option<MergeArg>,
    /// Pose normalisation.
    #[arg(long, value_enum, default_value_t = NormalizeArg::Mean)]
    pub normalize: NormalizeArg,
    /// Use every frame as an input (no held-out test views).
    #[arg(long)]
    pub no_holdout: bool,
    /// Keep every Gaussian (skip the config's opacity pruning).
    #[arg(long)]
    pub no_prune: bool,
    /// Seed of the view selection and pruning.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// After the model, refine the Gaussians for this many steps against the input views.
    #[arg(long, default_value_t = 0)]
    pub refine: usize,
}

/// Parses "HxW" (height first, as the model's image_size).
pub fn parse_resolution(s: &str) -> Result<(u32, u32), String> {
    let (h, w) = s.split_once(['x', 'X']).ok_or_else(|| format!("expected HxW like 256x384, got \"{s}\""))?;
    let parse = |v: &str| v.trim().parse::<u32>().ok().filter(|&n| n > 0 && n <= 8192);
    match (parse(h), parse(w)) {
        (Some(h), Some(w)) => Ok((h, w)),
        _ => Err(format!("expected HxW with sizes in 1..=8192, got \"{s}\"")),
    }
}

/// Parses "r,g,b" with components in 0..=1.
pub fn parse_rgb(s: &str) -> Result<[f32; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("expected three comma-separated numbers like 1,1,1, got \"{s}\""));
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(&parts) {
        let v: f32 = p.parse().map_err(|_| format!("\"{p}\" is not a number"))?;
        if !(0.0..=1.0).contains(&v) {
            return Err(format!("{v} is outside 0..1 (colours are given as fractions, e.g. 1,1,1 for white)"));
        }
        *o = v;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_parsing() {
        assert_eq!(parse_rgb("1, 0.5,0"), Ok([1.0, 0.5, 0.0]));
        assert!(parse_rgb("255,0,0").unwrap_err().contains("outside"));
        assert!(parse_rgb("1,1").is_err());
        assert!(parse_rgb("a,1,1").unwrap_err().contains("not a number"));
    }

    #[test]
    fn resolution_parsing() {
        assert_eq!(parse_resolution("32x48"), Ok((32, 48)));
        assert!(parse_resolution("32").is_err());
        assert!(parse_resolution("0x48").is_err());
    }

    #[test]
    fn cli_is_well_formed() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
