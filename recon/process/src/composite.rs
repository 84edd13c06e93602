//! Composite inputs for a stream (IncVGGT's input side in the workbench): the
//! worker builds them once per opened set and swaps them in or out on request;
//! the summary is what the UI shows (token savings, each composite with its seams).

use image::{imageops, Rgb32FImage};
use ttt_composite::CompositeOptions;
use ttt_datasets::prepare::PreparedScene;
use ttt_datasets::Dataset;
use ttt_pipeline::composite::{composite_inputs, CompositeError};

/// Height of the composite previews the UI shows.
const PREVIEW_HEIGHT: u32 = 96;

/// One composite as the UI shows it.
#[derive(Clone, Debug)]
pub struct CompositeCard {
    /// The composite with its seams in red and voids in magenta, `PREVIEW_HEIGHT` pixels high.
    pub preview: Rgb32FImage,
    /// File names of the fused frames (the first is the reference).
    pub frames: Vec<String>,
    /// Model-resolution tiles it enters the model as.
    pub tiles: usize,
    /// Normalised span of its frames.
    pub span: f64,
    /// Canvas size at the registration size.
    pub size: (u32, u32),
}

/// What composing the inputs gave.
#[derive(Clone, Debug)]
pub struct CompositeSummary {
    pub frames_in: usize,
    pub cards: Vec<CompositeCard>,
    /// Input views before (raw frames) and after (tiles).
    pub views_in: usize,
    pub views_out: usize,
    /// Adjacent pairs registration refused (each started a new window).
    pub unregistered: usize,
    pub pairs: usize,
    /// Seconds of registration and composition.
    pub seconds: f64,
}

/// The composite scene and, for every new input view, the raw frames it stands for.
pub struct CompositeScene {
    pub prepared: PreparedScene,
    pub frames_per_view: Vec<f64>,
    pub summary: CompositeSummary,
}

/// Composes `raw`'s inputs (in file-name order) into tiles of the model resolution.
pub fn compose_scene(
    raw: &PreparedScene,
    dataset: &Dataset,
    opts: &CompositeOptions,
    max_side: Option<u32>,
) -> Result<CompositeScene, CompositeError> {
    let mut prepared = raw.clone();
    let c = composite_inputs(&mut prepared, dataset, opts, max_side, &|_, _| {})?;
    let name =
        |i: usize| c.run.frames[i].path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let cards = c
        .run
        .composites
        .iter()
        .zip(&c.tiles)
        .map(|(comp, &tiles)| {
            let (_, ch) = comp.image.size();
            let overlay = comp.image.seam_overlay_thick(ch.div_ceil(PREVIEW_HEIGHT));
            let (w, h) = overlay.dimensions();
            let pw = ((w as f64 * PREVIEW_HEIGHT as f64 / h.max(1) as f64).round() as u32).max(1);
            CompositeCard {
                preview: imageops::resize(&overlay, pw, PREVIEW_HEIGHT, imageops::FilterType::Triangle),
                frames: comp.frames.iter().map(|&i| name(i)).collect(),
                tiles,
                span: comp.image.span,
                size: comp.image.size(),
            }
        })
        .collect();
    let summary = CompositeSummary {
        frames_in: c.run.frames.len(),
        cards,
        views_in: raw.inputs.len(),
        views_out: prepared.inputs.len(),
        unregistered: c.run.pairs.iter().filter(|p| p.result.is_err()).count(),
        pairs: c.run.pairs.len(),
        seconds: c.run.register_s + c.run.compose_s,
    };
    Ok(CompositeScene { frames_per_view: c.frames_per_view(), prepared, summary })
}
