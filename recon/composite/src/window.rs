//! The streaming compositor: frames arrive one at a time, each is registered to
//! the one before, windows of K frames pass the span gate (or are bisected with
//! a shared middle frame) and leave as composite views.

use std::ops::RangeInclusive;

use image::Rgb32FImage;
use ttt_scene::{Camera, Intrinsics};

use crate::canvas::{compose, normalized_span, CanvasOptions, CompositeImage, WarpInput};
use crate::features::{to_gray, Features};
use crate::homography::Homography;
use crate::registration::{frame_features, register_pair, PairFit, RegistrationError, RegistrationOptions};

/// Everything the input side can be tuned by.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompositeOptions {
    /// Window size K: at most this many frames per composite.
    pub window: usize,
    /// Span gate λ: a (sub-)window is composed in one shot when its normalised span is at most this.
    pub lambda: f64,
    pub registration: RegistrationOptions,
    pub canvas: CanvasOptions,
}

impl Default for CompositeOptions {
    fn default() -> Self {
        // K = 10 as in IncVGGT's experiments; λ = 2: a composite is at most two frames wide.
        Self { window: 10, lambda: 2.0, registration: RegistrationOptions::default(), canvas: CanvasOptions::default() }
    }
}

/// ViT tokens of a `w x h` image in patches of `patch` pixels (partial patches count).
pub fn tokens(size: (u32, u32), patch: u32) -> usize {
    let p = patch.max(1);
    (size.0.div_ceil(p) * size.1.div_ceil(p)) as usize
}

/// One composite view and the frames fused into it.
#[derive(Clone, Debug)]
pub struct Composite {
    pub image: CompositeImage,
    /// Stream indices of the fused frames; the first is the reference.
    pub frames: Vec<usize>,
}

impl Composite {
    /// The stream index of the reference frame.
    pub fn reference(&self) -> usize {
        self.frames[0]
    }

    /// The composite's camera: the reference camera with its principal point moved by the canvas
    /// offset and the canvas as its image. Exact for rotation-only motion (and a planar scene);
    /// under parallax the off-reference pixels are approximate.
    pub fn camera(&self, reference: &Camera) -> Camera {
        let (w, h) = self.image.size();
        let k = reference.intrinsics;
        let intrinsics = Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx + self.image.offset[0] as f32,
            cy: k.cy + self.image.offset[1] as f32,
        };
        Camera::new(w, h, intrinsics, reference.w2c)
    }
}

/// What became of registering frame `from` to frame `to = from - 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct PairRecord {
    pub from: usize,
    pub to: usize,
    pub result: Result<PairFit, RegistrationError>,
}

/// Why a window was closed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WindowEnd {
    /// It held K frames.
    Full,
    /// The next frame could not be registered to its last frame.
    RegistrationFailed,
    /// The stream ended.
    EndOfStream,
}

/// One window of the stream and the composites it gave.
#[derive(Clone, Debug, PartialEq)]
pub struct WindowRecord {
    /// Stream indices of its frames.
    pub frames: Vec<usize>,
    /// Normalised span of the whole window (before any bisection).
    pub span: Option<f64>,
    /// How many composites it gave (more than one when bisected).
    pub composites: usize,
    pub end: WindowEnd,
}

/// The two sub-windows of a K-frame window that failed the span gate: `0..=K/2` and `K/2..=K-1`,
/// sharing the middle frame; two frames split into one each (they share nothing left to share).
pub fn bisect(k: usize) -> Option<(RangeInclusive<usize>, RangeInclusive<usize>)> {
    match k {
        0 | 1 => None,
        2 => Some((0..=0, 1..=1)),
        _ => Some((0..=k / 2, k / 2..=k - 1)),
    }
}

/// A frame held in the open window.
struct HeldFrame {
    index: usize,
    image: Rgb32FImage,
    /// `H_{i->0}` to the window's reference.
    to_reference: Homography,
}

/// Composes `frames` (warps relative to `frames[0]`) through the span gate, bisecting as needed.
fn compose_window(frames: &[(usize, &Rgb32FImage, Homography)], opts: &CompositeOptions, out: &mut Vec<Composite>) {
    let base = frames[0].2.inverse().unwrap_or(Homography::IDENTITY);
    // Warps to this (sub-)window's own first frame: H_{i->m} = H_{m->0}^{-1} H_{i->0}.
    let local: Vec<(usize, &Rgb32FImage, Homography)> =
        frames.iter().map(|&(i, img, h)| (i, img, base.compose(&h))).collect();
    let sizes: Vec<(Homography, (u32, u32))> = local.iter().map(|(_, img, h)| (*h, img.dimensions())).collect();
    let span = normalized_span(&sizes, local[0].1.dimensions(), opts.canvas.band);
    let passes = span.is_some_and(|s| s <= opts.lambda) || local.len() == 1;
    if passes {
        let inputs: Vec<WarpInput> =
            local.iter().map(|(_, img, h)| WarpInput { image: img, to_reference: *h }).collect();
        if let Some(image) = compose(&inputs, &opts.canvas) {
            out.push(Composite { image, frames: local.iter().map(|f| f.0).collect() });
            return;
        }
    }
    if let Some((left, right)) = bisect(local.len()) {
        compose_window(&frames[left], opts, out);
        compose_window(&frames[right], opts, out);
    }
}

/// The streaming compositor (IncVGGT's input side).
pub struct Compositor {
    opts: CompositeOptions,
    window: Vec<HeldFrame>,
    last_features: Option<Features>,
    next_index: usize,
    pairs: Vec<PairRecord>,
    windows: Vec<WindowRecord>,
    compose_s: f64,
}

impl Compositor {
    /// An empty stream.
    pub fn new(opts: CompositeOptions) -> Self {
        Self {
            opts,
            window: Vec::new(),
            last_features: None,
            next_index: 0,
            pairs: Vec::new(),
            windows: Vec::new(),
            compose_s: 0.0,
        }
    }

    /// The options it runs with.
    pub fn options(&self) -> &CompositeOptions {
        &self.opts
    }

    /// Takes the next frame; returns the composites it completed (none while a window fills).
    pub fn push(&mut self, image: Rgb32FImage) -> Vec<Composite> {
        let index = self.next_index;
        self.next_index += 1;
        let size = image.dimensions();
        let features = frame_features(&to_gray(&image), &self.opts.registration);
        // Frames of different sizes register as well (the homography absorbs a resize).
        let pair = self.last_features.as_ref().map(|prev| {
            let result = register_pair(prev, &features, size, &self.opts.registration);
            PairRecord { from: index, to: index - 1, result }
        });
        self.last_features = Some(features);
        let mut done = Vec::new();
        let to_reference = match (&pair, self.window.last()) {
            (Some(PairRecord { result: Ok(fit), .. }), Some(last)) => Some(last.to_reference.compose(&fit.h)),
            _ => None,
        };
        match to_reference {
            Some(h) => self.window.push(HeldFrame { index, image, to_reference: h }),
            None => {
                if !self.window.is_empty() {
                    done = self.close(WindowEnd::RegistrationFailed);
                }
                self.window.push(HeldFrame { index, image, to_reference: Homography::IDENTITY });
            }
        }
        if let Some(p) = pair {
            self.pairs.push(p);
        }
        if self.window.len() >= self.opts.window.max(1) {
            done.extend(self.close(WindowEnd::Full));
        }
        done
    }

    /// Ends the stream: composes whatever the open window holds.
    pub fn finish(&mut self) -> Vec<Composite> {
        if self.window.is_empty() {
            return Vec::new();
        }
        self.close(WindowEnd::EndOfStream)
    }

    fn close(&mut self, end: WindowEnd) -> Vec<Composite> {
        let start = std::time::Instant::now();
        let held = std::mem::take(&mut self.window);
        let frames: Vec<(usize, &Rgb32FImage, Homography)> =
            held.iter().map(|f| (f.index, &f.image, f.to_reference)).collect();
        let sizes: Vec<(Homography, (u32, u32))> = frames.iter().map(|(_, img, h)| (*h, img.dimensions())).collect();
        let span = normalized_span(&sizes, frames[0].1.dimensions(), self.opts.canvas.band);
        let mut out = Vec::new();
        compose_window(&frames, &self.opts, &mut out);
        self.windows.push(WindowRecord {
            frames: held.iter().map(|f| f.index).collect(),
            span,
            composites: out.len(),
            end,
        });
        self.compose_s += start.elapsed().as_secs_f64();
        out
    }

    /// Every adjacent pair registered so far.
    pub fn pairs(&self) -> &[PairRecord] {
        &self.pairs
    }

    /// Every closed window.
    pub fn windows(&self) -> &[WindowRecord] {
        &self.windows
    }

    /// Seconds spent composing closed windows (the rest of `push` is registration).
    pub fn compose_seconds(&self) -> f64 {
        self.compose_s
    }

    /// Frames taken so far.
    pub fn frames_in(&self) -> usize {
        self.next_index
    }
}

#[cfg(test)]
mod tests;
