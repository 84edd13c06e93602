//! Argument groups and choices that several subcommands share.

use std::path::PathBuf;

use clap::ValueEnum;
use ttt_datasets::prepare::Normalization;
use ttt_model::{FastWeightPrecision, MergePolicy, NsPrecision, Schedule};
use ttt_scene::Resolution;

/// Which renderer draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// The CPU reference rasterizer (gsplat classic).
    Cpu,
    /// The wgpu renderer (any adapter, lavapipe included).
    Gpu,
}

/// Which procedural scenes (`ttt_train::procedural::ProceduralSet`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ProceduralArg {
    /// Primitives on a ground disc and rooms, Lambert light (the bundled model's data).
    Classic,
    /// Turntable objects, forward-facing tables, objects on a desk orbited, furnished rooms
    /// walked through; shadows, gloss, varied shapes, textures, image sizes and lenses.
    Captures,
    /// Three classic scenes in eight, five capture-like ones (the tabletop twice).
    Mixed,
}

impl From<ProceduralArg> for ttt_train::procedural::ProceduralSet {
    fn from(s: ProceduralArg) -> Self {
        match s {
            ProceduralArg::Classic => Self::Classic,
            ProceduralArg::Captures => Self::Captures,
            ProceduralArg::Mixed => Self::Mixed,
        }
    }
}

/// The fast-weight schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ScheduleArg {
    Full,
    Ar,
}

impl From<ScheduleArg> for Schedule {
    fn from(s: ScheduleArg) -> Self {
        match s {
            ScheduleArg::Full => Schedule::Full,
            ScheduleArg::Ar => Schedule::Ar,
        }
    }
}

/// Newton-Schulz precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum NsPrecisionArg {
    /// Float32 (matches the official numerics with the bf16 cast removed).
    F32,
    /// Every operation rounded to bfloat16, as the official code runs it.
    Bf16,
}

impl From<NsPrecisionArg> for NsPrecision {
    fn from(p: NsPrecisionArg) -> Self {
        match p {
            NsPrecisionArg::F32 => NsPrecision::F32,
            NsPrecisionArg::Bf16 => NsPrecision::Bf16,
        }
    }
}

/// Precision of the fast-weight products (the LaCT update's gradients and the apply).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FastWeightPrecisionArg {
    /// Float32, as the official code (bf16 or not) runs them.
    F32,
    /// bfloat16 inputs, float32 sums, on AMX tiles where the CPU has them (a speed mode).
    Bf16,
}

impl From<FastWeightPrecisionArg> for FastWeightPrecision {
    fn from(p: FastWeightPrecisionArg) -> Self {
        match p {
            FastWeightPrecisionArg::F32 => FastWeightPrecision::F32,
            FastWeightPrecisionArg::Bf16 => FastWeightPrecision::Bf16,
        }
    }
}

/// What happens after each chunk when streaming.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MergeArg {
    /// Decode every virtual view so far from the new state.
    Regenerate,
    /// Decode only the new chunk's virtual views and append them.
    PredictMerge,
}

impl From<MergeArg> for MergePolicy {
    fn from(m: MergeArg) -> Self {
        match m {
            MergeArg::Regenerate => MergePolicy::Regenerate,
            MergeArg::PredictMerge => MergePolicy::PredictMerge,
        }
    }
}

/// The frame poses are normalised to before inference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum NormalizeArg {
    /// The official mean camera.
    Mean,
    /// The first input camera.
    First,
}

impl From<NormalizeArg> for Normalization {
    fn from(n: NormalizeArg) -> Self {
        match n {
            NormalizeArg::Mean => Normalization::MeanCamera,
            NormalizeArg::First => Normalization::FirstCamera,
        }
    }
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
    /// Keep the Gaussian count fixed (no 3DGS cloning, splitting and opacity resets; --prune-every still prunes).
    #[arg(long)]
    pub no_densify: bool,
    /// Densify every this many steps (default: scaled to --steps).
    #[arg(long)]
    pub densify_every: Option<usize>,
    /// Last densifying step, as a fraction of --steps (default 0.5).
    #[arg(long)]
    pub densify_until: Option<f64>,
    /// Mean screen-space gradient (NDC) above which Gaussians are cloned or split (default 0.0002).
    #[arg(long)]
    pub grad_threshold: Option<f32>,
    /// Most Gaussians densification may grow to.
    #[arg(long)]
    pub max_gaussians: Option<usize>,
    /// Weight of the mean opacity in the loss (fades Gaussians that do not earn their opacity; 0: off).
    #[arg(long, default_value_t = ttt_train::refine::OPACITY_REG, value_parser = parse_non_negative)]
    pub opacity_reg: f64,
    /// Learning rate of a per-view affine colour (gain and bias per channel, the capture's
    /// changing exposure and white balance; held-out views render without it; 0: off).
    #[arg(long, default_value_t = ttt_train::refine::EXPOSURE_LR, value_parser = parse_non_negative)]
    pub exposure_lr: f64,
}

impl RefineArgs {
    /// The density control of these options for a run of `steps` steps; `None` with --no-densify.
    pub fn densify(&self) -> Option<ttt_train::densify::DensifyOptions> {
        if self.no_densify {
            return None;
        }
        let mut d = ttt_train::densify::DensifyOptions::for_steps(self.steps);
        if let Some(e) = self.densify_every {
            d.every = e.max(1);
        }
        if let Some(u) = self.densify_until {
            d.until = (u.clamp(0.0, 1.0) * self.steps as f64).round() as usize;
        }
        if let Some(g) = self.grad_threshold {
            d.grad_threshold = g;
        }
        if let Some(m) = self.max_gaussians {
            d.max_gaussians = m;
        }
        Some(d)
    }
}

/// Dataset and model options shared by `reconstruct` and `eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct ModelArgs {
    /// Dataset folder (opencv_cameras.json, transforms.json or a COLMAP model), or a folder of
    /// unposed images with --geometry-checkpoint.
    #[arg(long)]
    pub input: PathBuf,
    /// For a folder without cameras: StreamVGGT (or VGGT) weights that estimate them first
    /// (written to OUTPUT_STEM.cameras/ beside --out or --json, which the run then reads).
    #[arg(long, requires = "geometry_config")]
    pub geometry_checkpoint: Option<PathBuf>,
    /// The geometry model's config.json.
    #[arg(long)]
    pub geometry_config: Option<PathBuf>,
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
    pub resolution: Option<Resolution>,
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
    /// Feed composites of the input frames (registered and fused, IncVGGT's input side) instead of
    /// the frames; held-out views stay raw frames. Exact for rotation-only motion, approximate under parallax.
    #[arg(long)]
    pub composite: bool,
    #[command(flatten)]
    pub composite_flags: super::composite::CompositeFlags,
    /// Which decoder reads the fast weights: `gaussian` (pixel-aligned Gaussians from virtual
    /// views) or `triplane` (a triplane radiance field; without --checkpoint the bundled
    /// tttlrm-small-triplane).
    #[arg(long, value_enum, default_value_t = DecoderChoice::Gaussian)]
    pub decoder: DecoderChoice,
}

/// The decoder of `--decoder`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DecoderChoice {
    #[default]
    Gaussian,
    Triplane,
}

/// Parses "HxW" (height first, as the model's image_size).
pub fn parse_resolution(s: &str) -> Result<Resolution, String> {
    let (h, w) = s.split_once(['x', 'X']).ok_or_else(|| format!("expected HxW like 256x384, got \"{s}\""))?;
    let parse = |v: &str| v.trim().parse::<u32>().ok().filter(|&n| n > 0 && n <= 8192);
    match (parse(h), parse(w)) {
        (Some(h), Some(w)) => Ok(Resolution::new(w, h)),
        _ => Err(format!("expected HxW with sizes in 1..=8192, got \"{s}\"")),
    }
}

/// Parses a share: a number in 0..=1.
pub fn parse_share(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("expected a number from 0 to 1, got \"{s}\"")),
    }
}

/// Parses a loss weight or a learning rate: a finite number at or above 0.
pub fn parse_non_negative(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v >= 0.0 && v.is_finite() => Ok(v),
        _ => Err(format!("expected a number at or above 0, got \"{s}\"")),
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
    fn share_parsing() {
        assert_eq!(parse_share(" 0.5"), Ok(0.5));
        assert_eq!(parse_share("1"), Ok(1.0));
        assert!(parse_share("1.5").unwrap_err().contains("from 0 to 1"));
        assert!(parse_share("-0").is_ok() && parse_share("half").is_err() && parse_share("NaN").is_err());
    }

    #[test]
    fn weight_and_rate_parsing() {
        assert_eq!(parse_non_negative("0.01"), Ok(0.01));
        assert_eq!(parse_non_negative(" 0"), Ok(0.0));
        assert!(parse_non_negative("-1").unwrap_err().contains("at or above 0"));
        assert!(parse_non_negative("-0.1").unwrap_err().contains("at or above 0"));
        for bad in ["inf", "NaN", "nan", "much"] {
            assert!(parse_non_negative(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn resolution_parsing_is_height_first() {
        assert_eq!(parse_resolution("32x48"), Ok(Resolution::new(48, 32)));
        assert!(parse_resolution("32").is_err());
        assert!(parse_resolution("0x48").is_err());
    }
}
