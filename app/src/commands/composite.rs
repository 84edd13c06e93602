//! `ttt-studio composite`: a folder of frames (a video's, in name order) into composite
//! views by IncVGGT's registration and composition, with a JSON report.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use image::RgbImage;
use serde_json::{json, Value};
use ttt_composite::{tokens, CompositeOptions, Homography, WindowEnd};
use ttt_datasets::cameras_json::write_cameras_json;
use ttt_datasets::{detect_format, image_file};
use ttt_pipeline::composite::{compose_frames, stream_order, CompositeRun, StreamFrame};
use ttt_pipeline::poses::list_images;

use super::support::{bar, open};

/// Register and fuse overlapping frames into composite views.
#[derive(clap::Args, Debug)]
pub struct CompositeArgs {
    /// A folder of frames (.png, .jpg), taken in file-name order; a posed dataset folder also gives the
    /// composites their cameras.
    #[arg(long)]
    pub input: PathBuf,
    /// Output folder: composite_NNNN.png, opencv_cameras.json (posed input) and composite.json.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub options: CompositeFlags,
    /// Count tokens in patches of this many pixels (StreamVGGT's 14 by default).
    #[arg(long, default_value_t = 14)]
    pub patch: u32,
    /// Also write each composite with its seams in red and its voids in magenta (seams/).
    #[arg(long)]
    pub seams: bool,
}

/// The compositor's options as flags (shared with `reconstruct --composite`).
#[derive(clap::Args, Debug, Clone)]
pub struct CompositeFlags {
    /// Window size K: at most this many frames per composite.
    #[arg(long, default_value_t = 10)]
    pub window: usize,
    /// Span gate λ: a window wider than this many frame widths is bisected.
    #[arg(long, default_value_t = 2.0)]
    pub lambda: f64,
    /// Keep rows outside the reference frame's (no crop to its height).
    #[arg(long)]
    pub no_crop: bool,
    /// Register and compose at most this many pixels on the longer side (frames are resized).
    #[arg(long)]
    pub max_size: Option<u32>,
}

impl CompositeFlags {
    /// The library's options; refuses values that cannot work.
    pub fn options(&self) -> Result<CompositeOptions> {
        if self.window == 0 {
            bail!("--window must be at least 1 (frames per composite)");
        }
        if !(self.lambda >= 1.0) || !self.lambda.is_finite() {
            bail!("--lambda {} is below 1: no window of two or more frames could pass the span gate", self.lambda);
        }
        if self.max_size.is_some_and(|m| m < 64) {
            bail!("--max-size must be at least 64 pixels");
        }
        let mut o = CompositeOptions { window: self.window, lambda: self.lambda, ..Default::default() };
        o.canvas.crop_to_reference_height = !self.no_crop;
        Ok(o)
    }
}

/// The folder's frames: a posed dataset's in name order, else its images.
pub fn frames_of(input: &Path) -> Result<(Vec<StreamFrame>, Option<ttt_datasets::Dataset>)> {
    if detect_format(input).is_ok() {
        let dataset = open(input)?;
        let all: Vec<usize> = (0..dataset.frames.len()).collect();
        return Ok((stream_order(&dataset, &all), Some(dataset)));
    }
    let images = list_images(input)?;
    eprintln!("{}: {} frames (no cameras: the composites get none)", input.display(), images.len());
    Ok((images.into_iter().enumerate().map(|(index, path)| StreamFrame { path, camera: None, index }).collect(), None))
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

fn to_rgb8(img: &image::Rgb32FImage) -> RgbImage {
    RgbImage::from_fn(img.width(), img.height(), |x, y| {
        image::Rgb(img.get_pixel(x, y).0.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
    })
}

/// `H` in the input frames' own pixels when registration ran on frames resized by `s` (`S⁻¹ H S`).
fn in_input_pixels(h: &Homography, s: (f64, f64)) -> [[f64; 3]; 3] {
    let scale = Homography([[s.0, 0.0, 0.0], [0.0, s.1, 0.0], [0.0, 0.0, 1.0]]);
    let unscale = Homography([[1.0 / s.0, 0.0, 0.0], [0.0, 1.0 / s.1, 0.0], [0.0, 0.0, 1.0]]);
    unscale.compose(h).compose(&scale).0
}

/// The `composite.json` report.
pub fn report(
    run: &CompositeRun,
    files: &[String],
    opts: &CompositeOptions,
    patch: u32,
    input_size: (u32, u32),
) -> Value {
    let name = |i: usize| file_name(&run.frames[i].path);
    let (tokens_in, tokens_out) = run.tokens(patch);
    let s = (run.working_size.0 as f64 / input_size.0 as f64, run.working_size.1 as f64 / input_size.1 as f64);
    let pairs: Vec<Value> = run
        .pairs
        .iter()
        .map(|p| match &p.result {
            Ok(fit) => json!({
                "from": name(p.from), "to": name(p.to), "H": in_input_pixels(&fit.h, s),
                "inliers": fit.inliers, "matches": fit.matches, "rms_px": fit.rms,
            }),
            Err(e) => json!({ "from": name(p.from), "to": name(p.to), "error": e.to_string() }),
        })
        .collect();
    let windows: Vec<Value> = run
        .windows
        .iter()
        .map(|w| {
            let end = match w.end {
                WindowEnd::Full => "full",
                WindowEnd::RegistrationFailed => "registration_failed",
                WindowEnd::EndOfStream => "end_of_stream",
            };
            json!({
                "frames": w.frames.iter().map(|&i| name(i)).collect::<Vec<_>>(),
                "span": w.span, "composites": w.composites, "end": end,
            })
        })
        .collect();
    let composites: Vec<Value> = run
        .composites
        .iter()
        .zip(files)
        .map(|(c, f)| {
            let (w, h) = c.image.size();
            json!({
                "file": f, "frames": c.frames.iter().map(|&i| name(i)).collect::<Vec<_>>(),
                "width": w, "height": h, "span": c.image.span, "offset": c.image.offset,
                "tokens": tokens((w, h), patch),
            })
        })
        .collect();
    let n = run.frames.len() as f64;
    json!({
        "frames_in": run.frames.len(), "composites_out": run.composites.len(),
        "tokens_in": tokens_in, "tokens_out": tokens_out, "patch": patch,
        "working_size": [run.working_size.0, run.working_size.1],
        "window": opts.window, "lambda": opts.lambda, "band": opts.canvas.band,
        "crop_to_reference_height": opts.canvas.crop_to_reference_height,
        "register_seconds": run.register_s, "register_fps": n / run.register_s.max(1e-9),
        "compose_seconds": run.compose_s,
        "windows": windows, "composites": composites, "pairs": pairs,
    })
}

impl CompositeArgs {
    /// Composes the folder and writes the composites, their cameras and the report.
    pub fn run(self) -> Result<()> {
        let opts = self.options.options()?;
        if self.patch == 0 {
            bail!("--patch must be at least 1 pixel");
        }
        let (frames, dataset) = frames_of(&self.input)?;
        let input_size = image_file::oriented_dimensions(&frames[0].path)?;
        let pb = bar(frames.len() as u64, "composing");
        let run = compose_frames(&frames, dataset.as_ref(), &opts, self.options.max_size, &|done, _| {
            pb.set_position(done as u64)
        })?;
        pb.finish_and_clear();
        write_composites(&run, &self.out, &opts, self.patch, self.seams, input_size)?;
        let (tin, tout) = run.tokens(self.patch);
        let failed = run.pairs.iter().filter(|p| p.result.is_err()).count();
        eprintln!(
            "{} frames -> {} composites; tokens {} -> {} ({:.2}x fewer); registration {:.1} frames/s; {} of {} pairs not registered",
            run.frames.len(),
            run.composites.len(),
            tin,
            tout,
            tin as f64 / tout.max(1) as f64,
            run.frames.len() as f64 / run.register_s.max(1e-9),
            failed,
            run.pairs.len()
        );
        eprintln!("wrote {}", self.out.display());
        Ok(())
    }
}

/// Writes the composites as PNGs (and their seams), their cameras (posed input) and `composite.json` into `out`.
pub fn write_composites(
    run: &CompositeRun,
    out: &Path,
    opts: &CompositeOptions,
    patch: u32,
    seams: bool,
    input_size: (u32, u32),
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    if seams {
        std::fs::create_dir_all(out.join("seams"))?;
    }
    let mut files = Vec::new();
    for (i, c) in run.composites.iter().enumerate() {
        let file = format!("composite_{i:04}.png");
        let path = out.join(&file);
        image_file::save_png(&to_rgb8(&c.image.image), &path).with_context(|| format!("writing {}", path.display()))?;
        if seams {
            let path = out.join("seams").join(&file);
            image_file::save_png(&to_rgb8(&c.image.seam_overlay()), &path)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        files.push(file);
    }
    if let Some(cameras) = &run.cameras {
        let entries: Vec<(String, ttt_scene::Camera)> = files.iter().cloned().zip(cameras.iter().copied()).collect();
        let path = out.join("opencv_cameras.json");
        write_cameras_json(&path, &entries).with_context(|| format!("writing {}", path.display()))?;
    }
    let report = report(run, &files, opts, patch, input_size);
    let path = out.join("composite.json");
    let text = serde_json::to_string_pretty(&report)?;
    ttt_scene::atomic_write::write_atomic(&path, |w| std::io::Write::write_all(w, text.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
