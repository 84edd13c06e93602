//! The workbench's panels: stream controls, model, refine, the plots and
//! comparison, the thumbnail strip and the frusta over the viewport. They draw
//! the `Workbench` state and turn clicks into its commands.

use ttt_ui::chunk_plots::ChunkPlots;
use ttt_ui::comparison::Comparison;
use ttt_ui::composite_panel::{CompositePanel, CompositePreview};
use ttt_ui::frusta::Frustum;
use ttt_ui::geometry_panel::GeometryPanel;
use ttt_ui::stream_controls::StreamControls;
use ttt_ui::view_strip::{role_color, Thumb, ViewRole, ViewStrip, VIRTUAL_COLOR};

use crate::workbench::Workbench;
use crate::worker::Pick;
use ttt_process::models::ModelChoice;
use ttt_process::{GeometryChoice, GeometryMemory, RefineStart};

impl Workbench {
    /// The left panel's stream, refine and model sections; returns a file dialog to open.
    pub(crate) fn controls_ui(&mut self, ui: &mut egui::Ui) -> Option<Pick> {
        ui.heading("Stream");
        let status = self.status();
        if !status.open {
            ui.weak("Open an image set (File > Open scene folder..., or File > Open bundled scene) to stream it.");
        }
        let mut decoder = self.decoder;
        let action = StreamControls {
            settings: &mut self.settings,
            decoder: &mut decoder,
            lambda: &mut self.lambda,
            chunks_per_second: &mut self.chunks_per_second,
            status,
            novel_view_available: self.scene.as_ref().is_some_and(|s| s.has_novel_view),
            triplane_available: self.scene.as_ref().is_some_and(|s| s.has_triplane),
            composite: &mut self.composite,
        }
        .ui(ui);
        if decoder != self.decoder {
            self.set_decoder(decoder);
        }
        if let Some(a) = action {
            self.act(a);
        }

        ui.separator();
        ui.heading("Refine");
        match self.refining {
            Some((step, total)) => {
                ui.add(
                    egui::ProgressBar::new(step as f32 / total.max(1) as f32).text(format!("step {step} of {total}")),
                );
                if ui.button("Cancel").clicked() {
                    self.cancel_refine();
                }
            }
            None => {
                let has_points = self.scene.as_ref().is_some_and(|s| s.has_points);
                if !has_points {
                    self.refine_start = RefineStart::Streamed;
                }
                let triplane = self.decoder == ttt_ui::stream_controls::Decoder::Triplane;
                if triplane {
                    ui.weak("Triplane: the planes and the field MLP are optimised against the views streamed so far (4096 rays a step).");
                }
                ui.add_enabled_ui(!triplane, |ui| {
                    ui.horizontal(|ui| {
                        ui.label("Start from");
                        ui.radio_value(&mut self.refine_start, RefineStart::Streamed, "streamed")
                            .on_hover_text("The Gaussians on screen");
                        ui.add_enabled_ui(has_points, |ui| {
                            ui.radio_value(&mut self.refine_start, RefineStart::SparsePoints, "sparse points")
                                .on_hover_text("The dataset's COLMAP points, as 3DGS starts, and fill points where the views agree on the colour (the floor and walls the points miss)")
                                .on_disabled_hover_text("Only COLMAP datasets carry sparse points");
                        });
                    })
                });
                ui.horizontal(|ui| {
                    ui.add(
                        egui::DragValue::new(&mut self.refine_max_size)
                            .range(64..=4096)
                            .prefix("at most ")
                            .suffix(" px"),
                    )
                    .on_hover_text("Optimise at the dataset's own image size, scaled down to this on the long side");
                });
                ui.horizontal(|ui| {
                    ui.add(egui::DragValue::new(&mut self.refine_steps).range(1..=20000).suffix(" steps"));
                    let start_ok = match self.refine_start {
                        _ if triplane => !self.series.points.is_empty() && self.triplane_views().is_some(),
                        RefineStart::Streamed => !self.series.points.is_empty(),
                        RefineStart::SparsePoints => status.open,
                    };
                    let hover = if triplane {
                        "Optimise the triplane field (planes and MLP) against the views streamed so far at full resolution; the viewport follows every 25 steps (the next chunk reads the field afresh)"
                    } else {
                        "Optimise against the views streamed so far at full resolution, with 3DGS densification and a growing SH degree; the viewport follows every few steps (the next chunk decodes afresh)"
                    };
                    if ui
                        .add_enabled(start_ok && !status.busy, egui::Button::new("Refine"))
                        .on_hover_text(hover)
                        .clicked()
                    {
                        self.refine();
                    }
                });
            }
        }

        ui.separator();
        self.model_ui(ui)
    }

    fn model_ui(&mut self, ui: &mut egui::Ui) -> Option<Pick> {
        ui.heading("Model");
        let mut pick = None;
        let checkpoint = matches!(self.model, ModelChoice::Checkpoint { .. });
        ui.horizontal(|ui| {
            if ui
                .radio(self.model == ModelChoice::Bundled, "Bundled")
                .on_hover_text("tttlrm-small, trained by ttt-studio (assets/models/tttlrm-small)")
                .clicked()
            {
                self.set_model(ModelChoice::Bundled);
            }
            if ui
                .radio(self.model == ModelChoice::BundledTriplane, "Bundled triplane")
                .on_hover_text("tttlrm-small-triplane: the bundled backbone fine-tuned with the triplane decoder (assets/models/tttlrm-small-triplane)")
                .clicked()
            {
                self.set_model(ModelChoice::BundledTriplane);
            }
            if ui.radio(checkpoint, "Checkpoint").clicked() && !checkpoint {
                pick = Some(Pick::Checkpoint);
            }
        });
        if let ModelChoice::Checkpoint { weights, config } = &self.model {
            ui.weak(format!("weights: {}", weights.display()));
            ui.weak(match config {
                Some(c) => format!("config: {}", c.display()),
                None => "config: beside the checkpoint".into(),
            });
        }
        ui.horizontal(|ui| {
            if ui.button("Choose checkpoint...").clicked() {
                pick = Some(Pick::Checkpoint);
            }
            let has_checkpoint = matches!(self.model, ModelChoice::Checkpoint { .. });
            if ui.add_enabled(has_checkpoint, egui::Button::new("Choose config...")).clicked() {
                pick = Some(Pick::Config);
            }
        });
        ui.label(egui::RichText::new("Geometry (folders without cameras)").strong());
        match self.geometry.clone() {
            None => {
                ui.weak("None: image folders need a camera file.");
            }
            Some(g) => {
                ui.weak(format!("StreamVGGT: {}", g.weights.display()));
                let mut memory = g.memory;
                ui.horizontal(|ui| {
                    ui.radio_value(&mut memory, GeometryMemory::TopK, "Top-k")
                        .on_hover_text("IncVGGT: attend to the 5 most relevant cached frames and the newest");
                    ui.radio_value(&mut memory, GeometryMemory::Full, "Full cache")
                        .on_hover_text("StreamVGGT: every earlier frame (memory and time grow with the stream)");
                    ui.radio_value(&mut memory, GeometryMemory::Window, "Window")
                        .on_hover_text("The newest 6 frames only");
                });
                if memory != g.memory {
                    self.set_geometry(Some(GeometryChoice { memory, ..g }));
                }
            }
        }
        ui.horizontal(|ui| {
            if ui
                .button("Choose geometry...")
                .on_hover_text("A StreamVGGT or VGGT checkpoint with config.json beside it: it estimates the cameras of an image folder that has none")
                .clicked()
            {
                pick = Some(Pick::Geometry);
            }
            if ui.add_enabled(self.geometry.is_some(), egui::Button::new("No geometry")).clicked() {
                self.set_geometry(None);
            }
        });
        pick
    }

    /// The geometry model's results for a folder it estimated the cameras of.
    fn geometry_ui(&mut self, ui: &mut egui::Ui, hide_timings: bool) {
        let Some(g) = self.scene.as_ref().and_then(|s| s.geometry.clone()) else { return };
        let Some((depth, points)) = &self.geometry_textures else { return };
        ui.label(egui::RichText::new("Cameras estimated").strong());
        let ms = 1e3 * g.frame_seconds.iter().sum::<f64>() / g.frame_seconds.len().max(1) as f64;
        let timing =
            if hide_timings { "timings hidden".to_string() } else { format!("{:.1} s, {ms:.0} ms a frame", g.seconds) };
        let summary = format!(
            "{} frames by StreamVGGT ({}), {timing}; cache {:.1} KiB after the last; the frusta are its cameras",
            g.names.len(),
            g.memory.label(),
            g.cache_bytes.last().copied().unwrap_or(0) as f64 / 1024.0
        );
        GeometryPanel {
            summary,
            cache_bytes: &g.cache_bytes,
            depth,
            points,
            names: &g.names,
            show_points: &mut self.show_point_maps,
        }
        .ui(ui);
        ui.separator();
    }

    /// A checkpoint or config chosen in a dialog.
    pub(crate) fn picked_model_file(&mut self, pick: Pick, path: std::path::PathBuf) {
        let model = match (pick, &self.model) {
            (Pick::Config, ModelChoice::Checkpoint { weights, .. }) => {
                ModelChoice::Checkpoint { weights: weights.clone(), config: Some(path) }
            }
            (Pick::Checkpoint, _) => ModelChoice::Checkpoint { weights: path, config: None },
            _ => return,
        };
        self.set_model(model);
    }

    /// The right panel: per-chunk plots, the table and the held-out comparison.
    pub(crate) fn plots_ui(&mut self, ui: &mut egui::Ui, hide_timings: bool) {
        ui.heading("Chunks");
        if self.series.points.is_empty() && self.overlay.is_none() {
            ui.weak(
                "Press Play or Step: each chunk adds a point (held-out PSNR and SSIM, Gaussians, latency, state size).",
            );
        }
        ui.horizontal(|ui| {
            if ui
                .add_enabled(self.overlay.is_some(), egui::Button::new("Clear overlay"))
                .on_hover_text("Reset keeps the previous run as a dashed overlay")
                .clicked()
            {
                self.overlay = None;
            }
        });
        // Above the plots: the toggle's result is what the user looks for first.
        self.composites_ui(ui);
        self.geometry_ui(ui, hide_timings);
        ChunkPlots { current: &self.series, overlay: self.overlay.as_ref(), hide_timings }.ui(ui);
        ui.separator();
        self.compare_ui(ui);
    }

    fn composites_ui(&self, ui: &mut egui::Ui) {
        if self.composite && self.composites.is_none() && self.status().busy {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label("Registering and composing the frames...");
            });
        }
        let Some((summary, textures)) = &self.composites else { return };
        ui.label(egui::RichText::new("Composite views").strong());
        let previews: Vec<CompositePreview> = summary
            .cards
            .iter()
            .zip(textures)
            .map(|(c, texture)| CompositePreview {
                texture,
                caption: format!("{} frames, span {:.2}, {} tiles", c.frames.len(), c.span, c.tiles),
                details: format!(
                    "{} ({}x{} px at registration size); seams in red, voids in magenta",
                    match c.frames.as_slice() {
                        [one] => one.clone(),
                        [first, .., last] => format!("{first} .. {last}"),
                        [] => String::new(),
                    },
                    c.size.0,
                    c.size.1
                ),
            })
            .collect();
        let text = format!(
            "{} frames -> {} composites -> {} views (from {}): {:.2}x fewer tokens; {} of {} frame pairs not registered (each starts a new composite)",
            summary.frames_in,
            summary.cards.len(),
            summary.views_out,
            summary.views_in,
            summary.views_in as f64 / summary.views_out.max(1) as f64,
            summary.unregistered,
            summary.pairs,
        );
        CompositePanel { summary: text, previews: &previews }.ui(ui);
        ui.separator();
    }

    fn compare_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Held-out view");
        let (Some(scene), Some(tex)) = (&self.scene, &self.textures) else { return };
        if scene.prepared.tests.is_empty() {
            ui.weak("This set has no held-out views.");
            return;
        }
        // The selected held-out view, else the first.
        let n_in = scene.prepared.inputs.len();
        let t = self.selected.filter(|&i| i >= n_in).map_or(0, |i| i - n_in);
        let triplane = self.decoder == ttt_ui::stream_controls::Decoder::Triplane;
        let renders = if triplane { &tex.triplane_renders } else { &tex.renders };
        let Some(rendered) = renders.get(t) else {
            ui.weak(if triplane {
                "The triplane's renders appear once the field is read (after the first chunk)."
            } else {
                "Rendered after the first chunk."
            });
            return;
        };
        let caption = format!(
            "{}frame {} ({}), {}",
            if triplane { "triplane: " } else { "" },
            scene.prepared.tests[t].frame,
            file_name(&scene.prepared.tests[t].image_path),
            if self.selected.is_some_and(|i| i >= n_in) { "selected" } else { "click a held-out thumbnail to choose" }
        );
        Comparison { rendered, truth: &tex.thumbs[n_in + t], mode: &mut self.compare_mode, caption }.ui(ui);
    }

    /// The thumbnail strip; returns the index of a clicked view (to snap to).
    pub(crate) fn strip_ui(&mut self, ui: &mut egui::Ui) -> Option<usize> {
        let (scene, tex) = (self.scene.as_ref()?, self.textures.as_ref()?);
        let done = self.status().views_done;
        let thumbs: Vec<Thumb> = scene
            .prepared
            .inputs
            .iter()
            .enumerate()
            .map(|(i, v)| Thumb {
                texture: &tex.thumbs[i],
                role: ViewRole::Input,
                is_virtual: scene.prepared.virtual_of.contains(&i),
                streamed: i < done,
                label: format!(
                    "input {} of {}: frame {} ({})",
                    i + 1,
                    scene.prepared.inputs.len(),
                    v.frame,
                    file_name(&v.image_path)
                ),
            })
            .chain(scene.prepared.tests.iter().enumerate().map(|(i, v)| Thumb {
                texture: &tex.thumbs[scene.prepared.inputs.len() + i],
                role: ViewRole::HeldOut,
                is_virtual: false,
                streamed: true,
                label: format!("held out: frame {} ({})", v.frame, file_name(&v.image_path)),
            }))
            .collect();
        ViewStrip { thumbs: &thumbs, selected: self.selected }.ui(ui)
    }

    /// Frusta of the input (blue), virtual (green, inset) and held-out (orange) views,
    /// and the depth to draw them at.
    pub(crate) fn frusta(&self) -> Option<(Vec<Frustum>, f32)> {
        let scene = self.scene.as_ref().filter(|_| self.show_frusta)?;
        let centres: Vec<glam::Vec3> = scene.prepared.inputs.iter().map(|v| v.camera.center()).collect();
        let mean = centres.iter().copied().sum::<glam::Vec3>() / centres.len().max(1) as f32;
        let spread =
            (centres.iter().map(|c| (*c - mean).length_squared()).sum::<f32>() / centres.len().max(1) as f32).sqrt();
        let depth = (0.1 * spread).max(1e-3);
        let n_in = scene.prepared.inputs.len();
        let mut frusta: Vec<Frustum> = scene
            .prepared
            .inputs
            .iter()
            .chain(&scene.prepared.tests)
            .enumerate()
            .map(|(i, v)| Frustum {
                camera: v.camera,
                color: role_color(if i < n_in { ViewRole::Input } else { ViewRole::HeldOut }),
                highlight: self.selected == Some(i),
                scale: 1.0,
            })
            .collect();
        frusta.extend(scene.prepared.virtual_of.iter().map(|&i| Frustum {
            camera: scene.prepared.inputs[i].camera,
            color: VIRTUAL_COLOR,
            highlight: false,
            scale: 0.7,
        }));
        Some((frusta, depth))
    }
}

fn file_name(path: &std::path::Path) -> String {
    path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned())
}
