//! Folding the stream worker's replies into the workbench: opened sets, chunk
//! outcomes, refine progress and errors, and the textures they bring.

use super::*;

/// Textures of the opened set: thumbnails (inputs, then held-out views) and the latest
/// held-out renders of the Gaussians and of the triplane field.
pub(crate) struct Textures {
    pub thumbs: Vec<egui::TextureHandle>,
    pub renders: Vec<egui::TextureHandle>,
    pub triplane_renders: Vec<egui::TextureHandle>,
}

impl Textures {
    /// The opened set's thumbnails, before any render.
    fn of(ctx: &egui::Context, scene: &StreamScene) -> Self {
        Self { thumbs: thumbnails(ctx, scene), renders: Vec::new(), triplane_renders: Vec::new() }
    }
}

impl Workbench {
    /// Folds in a message of the stream worker; returns what the app must do.
    pub(crate) fn handle(&mut self, msg: StreamMsg, ctx: &egui::Context) -> Option<WorkbenchEvent> {
        match self.client.accept(msg)? {
            StreamMsg::Progress { stage, fraction, .. } => {
                Some(WorkbenchEvent::Progress { input: self.last_input.clone()?, stage, fraction })
            }
            StreamMsg::OpenFailed { input, error, .. } => Some(WorkbenchEvent::OpenFailed { input, error }),
            StreamMsg::Restarted { .. } => None,
            StreamMsg::Opened { scene, .. } => {
                // A model configured with the selective update starts with it on.
                if let Some(l) = scene.model_selective {
                    self.lambda = l;
                    self.settings.selective = Some(l);
                    self.send(StreamCommand::Apply(self.settings));
                }
                self.textures = Some(Textures::of(ctx, &scene));
                self.geometry_textures = scene.geometry.as_ref().map(|g| {
                    let load = |kind: &str, imgs: &[image::Rgb32FImage]| -> Vec<egui::TextureHandle> {
                        imgs.iter()
                            .enumerate()
                            .map(|(i, img)| {
                                ctx.load_texture(
                                    format!("geometry-{kind}-{i}"),
                                    color_image(img.width(), img.height(), img.pixels().map(|p| p.0)),
                                    egui::TextureOptions::LINEAR,
                                )
                            })
                            .collect()
                    };
                    (load("depth", &g.depth_previews), load("points", &g.point_previews))
                });
                let input = scene.input.clone();
                self.scene = Some(scene);
                self.playing = std::mem::take(&mut self.play_when_open);
                if self.composite {
                    // The Inputs toggle carries over to a newly opened set.
                    let playing = self.playing;
                    self.set_inputs();
                    self.playing = playing;
                }
                Some(WorkbenchEvent::Opened(input))
            }
            StreamMsg::Chunk { outcome, .. } => Some(self.fold_outcome(*outcome, ctx)),
            StreamMsg::RefineProgress { progress, .. } => {
                let p = *progress;
                self.refining = Some((p.step, p.total));
                self.series.refine_scored_at = Some(p.scored_at);
                if let Some(psnr) = p.psnr {
                    self.series.refine_curve.push(RefinePoint { step: p.step, seconds: p.seconds, psnr, ssim: p.ssim });
                }
                p.scene.map(|scene| WorkbenchEvent::Scene { scene, frame: false })
            }
            StreamMsg::NovelView { camera, image, .. } => {
                self.novel.receive(ctx, camera, &image);
                None
            }
            StreamMsg::Triplane { outcome, .. } => {
                let o = *outcome;
                match o.refine {
                    // A refine's snapshot: the field follows, the point waits for the end.
                    Some(m) if !m.finished => {}
                    Some(m) => {
                        self.busy = false;
                        self.refining = None;
                        self.last_chunk = Some(Instant::now());
                        let point = DecoderPoint { views: o.views, psnr: o.psnr, ssim: o.ssim, refined: Some(m.steps) };
                        self.series.triplane.push(point);
                    }
                    None => {
                        self.triplane_pending = false;
                        let point = DecoderPoint { views: o.views, psnr: o.psnr, ssim: o.ssim, refined: None };
                        // One point per readout of new views (switching back and forth reads nothing new).
                        if self.series.triplane.last().is_some_and(|p| p.views == o.views) {
                            self.series.triplane.pop();
                        }
                        self.series.triplane.push(point);
                    }
                }
                if let Some(t) = &mut self.textures {
                    t.triplane_renders = load_renders(ctx, "triplane-render", &o.renders);
                }
                tracing::info!(views = o.views, psnr = ?o.psnr, seconds = o.seconds, "triplane read");
                let label = match o.refine {
                    Some(m) => format!("{} views, refined {} steps", o.views, m.steps),
                    None => format!("{} views", o.views),
                };
                Some(WorkbenchEvent::Field { field: o.field, label })
            }
            StreamMsg::InputsChanged { scene, composites, .. } => {
                self.busy = false;
                self.selected = None;
                self.textures = Some(Textures::of(ctx, &scene));
                self.scene = Some(scene);
                self.composites = composites.map(|c| {
                    let textures = c
                        .cards
                        .iter()
                        .enumerate()
                        .map(|(i, card)| {
                            let (w, h) = card.preview.dimensions();
                            ctx.load_texture(
                                format!("composite-{i}"),
                                color_image(w, h, card.preview.pixels().map(|p| p.0)),
                                egui::TextureOptions::LINEAR,
                            )
                        })
                        .collect();
                    (c, textures)
                });
                None
            }
            StreamMsg::Failed { error, .. } => {
                self.busy = false;
                self.triplane_pending = false;
                self.playing = false;
                self.refining = None;
                self.novel.clear();
                Some(WorkbenchEvent::Error(error))
            }
        }
    }

    fn fold_outcome(&mut self, o: StreamOutcome, ctx: &egui::Context) -> WorkbenchEvent {
        self.busy = false;
        self.novel.invalidate();
        self.last_chunk = Some(Instant::now());
        match o.refined {
            Some(r) => {
                self.refining = None;
                self.series.refined = Some((o.stats, r.steps));
                self.series.refine_scored_at = Some(r.scored_at);
            }
            None => {
                self.series.points.push(o.stats);
                self.series.refined = None;
                self.series.label =
                    RunSeries::describe(&self.series.points, self.settings.chunk, self.settings.streaming);
            }
        }
        if let Some(t) = &mut self.textures {
            t.renders = load_renders(ctx, "held-out-render", &o.renders);
        }
        if self.decoder == Decoder::Triplane && o.refined.is_none() {
            // The new chunk changed the fast weights: read the field again.
            self.read_triplane();
        }
        let frame = !self.framed;
        self.framed = true;
        WorkbenchEvent::Scene { scene: o.scene, frame }
    }
}

/// Textures of held-out renders, named `{name}-{i}`.
fn load_renders(ctx: &egui::Context, name: &str, renders: &[ttt_raster::Image]) -> Vec<egui::TextureHandle> {
    renders
        .iter()
        .enumerate()
        .map(|(i, img)| {
            ctx.load_texture(
                format!("{name}-{i}"),
                color_image(img.width, img.height, img.rgb.iter().copied()),
                egui::TextureOptions::LINEAR,
            )
        })
        .collect()
}

/// An egui image from float RGB in [0, 1].
fn color_image(width: u32, height: u32, rgb: impl Iterator<Item = [f32; 3]>) -> egui::ColorImage {
    let bytes: Vec<u8> = rgb.flat_map(|c| c.map(ttt_scene::metrics::unit_to_u8)).collect();
    egui::ColorImage::from_rgb([width as usize, height as usize], &bytes)
}

/// Thumbnails of the inputs then the held-out views.
fn thumbnails(ctx: &egui::Context, scene: &StreamScene) -> Vec<egui::TextureHandle> {
    scene
        .prepared
        .inputs
        .iter()
        .chain(&scene.prepared.tests)
        .enumerate()
        .map(|(i, v)| {
            let rgb = v.rgb.pixels().map(|p| p.0);
            ctx.load_texture(
                format!("view-thumb-{i}"),
                color_image(v.rgb.width(), v.rgb.height(), rgb),
                egui::TextureOptions::LINEAR,
            )
        })
        .collect()
}
