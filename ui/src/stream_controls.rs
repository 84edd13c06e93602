//! The streaming panel: Play / Pause / Step / Reset, the speed, and the run's
//! toggles (decoder, schedule, chunk size, merge policy, selective update).

use ttt_model::MergePolicy;
use ttt_pipeline::streaming::StreamSettings;

/// Which decoder turns the fast-weight readout into what the viewport shows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Decoder {
    #[default]
    Gaussian,
    /// The paper's triplane NeRF decoder (ours: the official release has none): the same
    /// fast weights read by the triplane tokens into a field, volume-rendered.
    Triplane,
    /// TTT-LVSM's direct head: the viewport camera rendered straight from the fast weights.
    NovelView,
}

/// Why Predict&Merge is off while the triplane decoder is shown.
pub const PREDICT_MERGE_FIELD_NOTE: &str = "Predict&Merge appends the new chunk's Gaussians to the old ones; a triplane is one field of the whole scene, read afresh from the fast weights after every chunk, so there is nothing to merge (the triplane is always regenerated).";

/// What the user asked for this frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StreamAction {
    Play,
    Pause,
    Step,
    /// Back to no views pushed, with the current settings.
    Reset,
    /// Chunk size, merge policy or selective update changed: apply from the next chunk.
    Apply,
    /// The schedule changed: the run restarts.
    Restart,
    /// Raw frames or composite views: the run restarts on the other inputs.
    Inputs,
}

/// Where the run stands, to enable the buttons.
#[derive(Clone, Copy, Debug, Default)]
pub struct StreamStatus {
    /// An image set is open.
    pub open: bool,
    pub views_done: usize,
    pub total_views: usize,
    /// A chunk or refine is running on the worker.
    pub busy: bool,
    pub playing: bool,
}

impl StreamStatus {
    /// Every view is in.
    pub fn finished(&self) -> bool {
        self.open && self.views_done >= self.total_views
    }
}

/// The streaming panel over the run's settings.
pub struct StreamControls<'a> {
    pub settings: &'a mut StreamSettings,
    pub decoder: &'a mut Decoder,
    /// The selective update's lambda, kept while it is off.
    pub lambda: &'a mut f32,
    /// Play speed: at most this many chunks per second.
    pub chunks_per_second: &'a mut f32,
    pub status: StreamStatus,
    /// The model has the novel-view head.
    pub novel_view_available: bool,
    /// The model has the triplane decoder.
    pub triplane_available: bool,
    /// Stream composite views (IncVGGT's registration and composition) instead of the frames.
    pub composite: &'a mut bool,
}

impl StreamControls<'_> {
    /// Draws the panel; returns what the user asked for, if anything.
    pub fn ui(self, ui: &mut egui::Ui) -> Option<StreamAction> {
        let s = self.status;
        let mut action = None;
        ui.horizontal(|ui| {
            let can_run = s.open && !s.finished();
            if s.playing {
                if ui.button("Pause").on_hover_text("Stop after the chunk in flight").clicked() {
                    action = Some(StreamAction::Pause);
                }
            } else if ui
                .add_enabled(can_run, egui::Button::new("Play"))
                .on_hover_text("Push chunks one after another")
                .clicked()
            {
                action = Some(StreamAction::Play);
            }
            if ui
                .add_enabled(can_run && !s.playing && !s.busy, egui::Button::new("Step"))
                .on_hover_text("Push the next chunk")
                .clicked()
            {
                action = Some(StreamAction::Step);
            }
            if ui
                .add_enabled(s.open && s.views_done > 0, egui::Button::new("Reset"))
                .on_hover_text("Start over from the first view")
                .clicked()
            {
                action = Some(StreamAction::Reset);
            }
        });
        if s.open {
            let progress = s.views_done as f32 / s.total_views.max(1) as f32;
            ui.add(egui::ProgressBar::new(progress).text(format!("{} of {} views", s.views_done, s.total_views)));
        }
        ui.add(egui::Slider::new(self.chunks_per_second, 0.25..=8.0).logarithmic(true).text("chunks/s"))
            .on_hover_text("Play speed (at most; a chunk takes as long as it takes)");

        ui.add_space(6.0);
        ui.label(egui::RichText::new("Decoder").strong());
        ui.horizontal(|ui| {
            ui.radio_value(self.decoder, Decoder::Gaussian, "Gaussians");
            let triplane = ui
                .add_enabled(
                    self.triplane_available,
                    egui::RadioButton::new(*self.decoder == Decoder::Triplane, "Triplane"),
                )
                .on_hover_text("Read the same fast weights with the triplane tokens into a NeRF field and volume-render it (switch at any time: nothing is pushed again)")
                .on_disabled_hover_text("This model has no triplane decoder (weights triplane.*): choose Model > bundled triplane, or train one with `ttt-studio train --init DIR --decoder triplane`.");
            if triplane.clicked() {
                *self.decoder = Decoder::Triplane;
            }
            let novel = ui
                .add_enabled(
                    self.novel_view_available,
                    egui::RadioButton::new(*self.decoder == Decoder::NovelView, "Novel view"),
                )
                .on_hover_text("Render the viewport camera straight from the fast weights (TTT-LVSM's head, the pretraining task), at the model's resolution")
                .on_disabled_hover_text("This model has no novel-view head (weights novel_view.*): train one with `ttt-studio train --objective novel-view` or `both`.");
            if novel.clicked() {
                *self.decoder = Decoder::NovelView;
            }
        });
        // Only once a set is open: before, nothing is known of the model (`view --decoder`).
        if s.open
            && ((!self.novel_view_available && *self.decoder == Decoder::NovelView)
                || (!self.triplane_available && *self.decoder == Decoder::Triplane))
        {
            *self.decoder = Decoder::Gaussian;
        }

        ui.label(egui::RichText::new("Inputs").strong());
        let composite_before = *self.composite;
        ui.add_enabled_ui(s.open && !s.busy, |ui| {
            ui.checkbox(self.composite, "Composite views").on_hover_text(format!(
                "Register overlapping frames by homographies and fuse windows of up to 10 into one view, so the model takes fewer tokens (IncVGGT's input side). {}",
                crate::composite_panel::APPROXIMATION_NOTE
            ));
        });

        ui.label(egui::RichText::new("Schedule").strong());
        let before = *self.settings;
        ui.horizontal(|ui| {
            ui.radio_value(&mut self.settings.streaming, true, "Streaming")
                .on_hover_text("K views per chunk; the fast weights carry the scene");
            ui.radio_value(&mut self.settings.streaming, false, "Feed-forward")
                .on_hover_text("All views in one chunk (the full schedule)");
        });
        ui.add_enabled_ui(self.settings.streaming, |ui| {
            ui.horizontal(|ui| {
                let label = ui.label("Views per chunk (K)");
                ui.add(egui::DragValue::new(&mut self.settings.chunk).range(1..=32)).labelled_by(label.id);
            });
        });

        ui.label(egui::RichText::new("After each chunk").strong());
        let field = *self.decoder == Decoder::Triplane;
        ui.horizontal(|ui| {
            ui.radio_value(&mut self.settings.policy, MergePolicy::Regenerate, "Regenerate")
                .on_hover_text("Decode every virtual view from the new state (corrects old errors)");
            ui.add_enabled_ui(!field, |ui| {
                ui.radio_value(&mut self.settings.policy, MergePolicy::PredictMerge, "Predict&Merge")
                    .on_hover_text("Decode only the new views and append them (cheaper)")
                    .on_disabled_hover_text(PREDICT_MERGE_FIELD_NOTE);
            });
        });
        if field && self.settings.policy == MergePolicy::PredictMerge {
            ui.weak("The triplane is read afresh after every chunk (Predict&Merge applies to the Gaussians only).");
        }

        let mut selective = self.settings.selective.is_some();
        ui.horizontal(|ui| {
            ui.checkbox(&mut selective, "Selective update")
                .on_hover_text("Fisher-weighted pull towards an EMA anchor of the fast weights (paper appendix)");
            ui.add_enabled(
                selective,
                egui::DragValue::new(self.lambda).range(0.01..=1.0).speed(0.01).prefix("lambda "),
            );
        });
        self.settings.selective = selective.then_some(*self.lambda);

        if *self.composite != composite_before {
            action = Some(StreamAction::Inputs);
        } else if self.settings.streaming != before.streaming {
            action = action.or(Some(StreamAction::Restart));
        } else if *self.settings != before {
            action = action.or(Some(StreamAction::Apply));
        }
        action
    }
}
