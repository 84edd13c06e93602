//! `ttt-studio refine`: a scene (or a dataset's sparse points) refined by
//! gradient descent against the input views, scored before and after.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Result};
use ttt_datasets::prepare::{prepare, PrepareOptions};
use ttt_formats::scene_file::{read_scene, write_scene};
use ttt_scene::Resolution;
use ttt_train::fill::{filled_start, FillOptions, POINTS_SH_DEGREE};

use super::args::{parse_resolution, parse_share, RefineArgs};
use super::support::{bar, mean, name_of, open, refine_watched, score, write_json, RefineSettings};

/// Refine a scene (or the dataset's sparse points) by gradient descent against the input views.
#[derive(clap::Args, Debug)]
pub struct RefineCommandArgs {
    /// Dataset folder (opencv_cameras.json, transforms.json or a COLMAP model).
    #[arg(long)]
    pub input: PathBuf,
    /// The starting scene (.ply, .glb, .splat, .spz; original world frame).
    #[arg(long, conflicts_with = "from_points", required_unless_present = "from_points")]
    pub scene: Option<PathBuf>,
    /// Start from the dataset's sparse points (COLMAP points3D) instead.
    #[arg(long)]
    pub from_points: bool,
    /// With --from-points, also start this many fill points where the input views agree on
    /// the colour (the floor and walls the sparse points miss); 0: the sparse points alone.
    #[arg(long, default_value_t = FillOptions::default().count)]
    pub fill_points: usize,
    /// The share of the fill points found by a per-pixel depth sweep (textured surfaces at
    /// their depth) instead of random draws in the region the cameras see, in [0, 1] (default
    /// 0.5 on images of 256 to 511 px on the long side, else 0). On the real capture 0.5
    /// helped at 256 px, hurt at 96 px and was level at 512 px (docs/benchmarks.md).
    #[arg(long, value_parser = parse_share)]
    pub fill_sweep: Option<f32>,
    /// SH degree to refine with (default 3 from a scene, 1 from points): Gaussians made
    /// from points get it, a start scene of a lower degree is raised to it (new coefficients
    /// zero); the degree used in the renders grows to it during the run unless --no-densify.
    /// From the 20 views of a real capture degree 3 overfit the view-dependent colour.
    #[arg(long)]
    pub sh_degree: Option<u32>,
    #[command(flatten)]
    pub refine: RefineArgs,
    /// Image size as HxW (default: the dataset's own, scaled down to --max-size on its long side).
    #[arg(long, value_parser = parse_resolution)]
    pub resolution: Option<Resolution>,
    /// Longest image side of the default resolution.
    #[arg(long, default_value_t = 1024)]
    pub max_size: u32,
    /// Seed of the view order and of the split samples: runs that differ only in it show the
    /// refine's spread (the held-out PSNR of one run moves by about 0.5 dB; docs/benchmarks.md).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Score the held-out views every this many steps into the JSON's curve (0: before and after only).
    #[arg(long, default_value_t = 0)]
    pub eval_every: usize,
    /// Also write held-out PSNR/SSIM before and after as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// The refined scene to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// The default image size: the first frame scaled down to `max` pixels on its long side.
fn default_resolution(w: u32, h: u32, max: u32) -> Resolution {
    let s = max.max(1) as f64 / w.max(h) as f64;
    if s >= 1.0 {
        Resolution::new(w, h)
    } else {
        Resolution::new(((w as f64 * s).round() as u32).max(1), ((h as f64 * s).round() as u32).max(1))
    }
}

impl RefineCommandArgs {
    /// Start scene -> refined scene, scored on the held-out views before and after.
    pub fn run(self) -> Result<()> {
        ttt_formats::scene_file::SceneFormat::from_path(&self.out)?;
        let total = Instant::now();
        let sh_degree = self.sh_degree.unwrap_or(if self.from_points { POINTS_SH_DEGREE } else { 3 });
        if sh_degree > 3 {
            bail!("--sh-degree must be 0..=3");
        }
        let dataset = open(&self.input)?;
        // The start scene is read (or the points checked) before the images load: bad input fails fast.
        let from_file = match (&self.scene, self.from_points) {
            (Some(p), _) => Some(read_scene(p)?),
            (None, true) if dataset.points.is_empty() => bail!(
                "{}: the dataset has no sparse points (only COLMAP models carry points3D); start from --scene",
                dataset.source.display()
            ),
            (None, true) => None,
            (None, false) => bail!("refine needs --scene or --from-points"),
        };
        let first = &dataset.frames[0].camera;
        let resolution =
            self.resolution.unwrap_or_else(|| default_resolution(first.width, first.height, self.max_size));
        let pb = bar(0, "loading");
        let opts = PrepareOptions {
            resolution,
            views: None,
            virtual_views: None,
            holdout: true,
            seed: 0,
            ..PrepareOptions::default()
        };
        let prepared = prepare(&dataset, &opts, &|done, n| {
            pb.set_length(n as u64);
            pb.set_position(done as u64);
        })?;
        pb.finish_and_clear();
        let mut fill = FillOptions { count: self.fill_points, ..FillOptions::for_images(&prepared.inputs) };
        if let Some(share) = self.fill_sweep {
            fill.sweep_share = share;
        }
        let (init, filled) = match from_file {
            Some(set) => (set, None),
            None => {
                let (set, filled) = filled_start(&prepared.inputs, &dataset.points, sh_degree, &fill);
                if self.fill_points > 0 {
                    eprintln!("{} sparse points and {filled} fill points", dataset.points.len());
                }
                (set, Some(filled))
            }
        };
        let init = init.with_sh_degree(sh_degree);
        let before = score(&init, &prepared.tests, None)?;
        let settings = RefineSettings {
            steps: self.refine.steps,
            prune_every: self.refine.prune_every,
            lr_scale: self.refine.lr_scale,
            seed: self.seed,
            densify: self.refine.densify(),
            opacity_reg: self.refine.opacity_reg,
            exposure_lr: self.refine.exposure_lr,
        };
        // The held-out curve: scored on the snapshots, the scoring time left out of the seconds.
        let mut curve = vec![serde_json::json!({"step": 0, "seconds": 0.0, "gaussians": init.len(),
            "psnr": mean(&before, |s| s.psnr), "ssim": mean(&before, |s| s.ssim)})];
        let mut scoring = 0.0f64;
        let mut score_error = None;
        let result = refine_watched(&init, &prepared.inputs, &settings, self.eval_every, &mut |p| {
            let Some(scene) = &p.scene else { return };
            let t = Instant::now();
            match score(scene, &prepared.tests, None) {
                Ok(s) => curve.push(serde_json::json!({"step": p.step, "seconds": p.seconds - scoring,
                    "gaussians": scene.len(), "psnr": mean(&s, |v| v.psnr), "ssim": mean(&s, |v| v.ssim)})),
                Err(e) => score_error = Some(e),
            }
            scoring += t.elapsed().as_secs_f64();
        })?;
        if let Some(e) = score_error {
            return Err(e.context("scoring the held-out views during refinement"));
        }
        let after = score(&result.scene, &prepared.tests, None)?;
        write_scene(&self.out, &result.scene)?;
        let (p0, p1) = (mean(&before, |s| s.psnr), mean(&after, |s| s.psnr));
        let (s0, s1) = (mean(&before, |s| s.ssim), mean(&after, |s| s.ssim));
        eprintln!("held-out views ({}): PSNR {p0:.2} -> {p1:.2} dB, SSIM {s0:.4} -> {s1:.4}", after.len());
        eprintln!("wrote {} ({} Gaussians)", self.out.display(), result.scene.len());
        if let Some(json) = &self.json {
            let report = serde_json::json!({
                "dataset": dataset.source.display().to_string(),
                "start": self.scene.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "sparse points".into()),
                "resolution": {"width": resolution.width, "height": resolution.height},
                "steps": result.steps_done,
                "input_views": prepared.inputs.len(),
                "gaussians": {"before": init.len(), "after": result.scene.len()},
                "views": before.iter().zip(&after).map(|(b, a)| serde_json::json!({
                    "image": name_of(&a.view), "psnr_before": b.score.psnr, "psnr_after": a.score.psnr, "ssim_before": b.score.ssim, "ssim_after": a.score.ssim,
                })).collect::<Vec<_>>(),
                "mean": {"psnr_before": p0, "psnr_after": p1, "ssim_before": s0, "ssim_after": s1},
                "losses": result.losses,
                "curve": curve,
                "densify": settings.densify.map(|d| serde_json::json!({"from": d.from, "until": d.until, "every": d.every, "grad_threshold": d.grad_threshold, "max_gaussians": d.max_gaussians, "reset_every": d.reset_every})),
                "fill": filled.map(|n| serde_json::json!({"points": n, "sweep_share": fill.sweep_share})),
                "sh_degree": sh_degree,
                "opacity_reg": settings.opacity_reg,
                "seed": settings.seed,
                "exposure_lr": settings.exposure_lr,
                "exposures": prepared.inputs.iter().zip(&result.exposures).map(|(v, e)| serde_json::json!({
                    "image": name_of(v), "gain": &e[..3], "bias": &e[3..],
                })).collect::<Vec<_>>(),
                "timings": {"refine_s": result.seconds - scoring, "scoring_s": scoring, "steps_per_s": result.steps_done as f64 / result.seconds.max(1e-9), "total_s": total.elapsed().as_secs_f64()},
            });
            write_json(json, &report)?;
        }
        Ok(())
    }
}
