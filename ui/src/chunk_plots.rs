//! Per-chunk plots (held-out PSNR and SSIM, Gaussian count, chunk latency,
//! fast-weight state bytes) against views pushed, with the current values in a
//! table; a second run on the same stream can be overlaid (dashed). The
//! novel-view decoder's scores, when the model has it, are a second series
//! (violet) in the PSNR and SSIM plots, and so are the triplane decoder's
//! (teal squares: one per readout, made when that decoder is shown); a
//! refine's held-out curve against its steps and seconds gets a plot of its own.

use egui_plot::{Line, LineStyle, Plot, PlotPoints, Points};
use ttt_model::MergePolicy;
use ttt_pipeline::streaming::ChunkStats;

/// The chunks of one run, with a label that says how it ran.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunSeries {
    pub label: String,
    pub points: Vec<ChunkStats>,
    /// Scores after a refine of the last chunk's Gaussians, with the steps done.
    pub refined: Option<(ChunkStats, usize)>,
    /// The held-out scores of the last refine as it ran.
    pub refine_curve: Vec<RefinePoint>,
    /// The image size the refine's scores are taken at (its own, not the model's).
    pub refine_scored_at: Option<ttt_scene::Resolution>,
    /// The triplane decoder's held-out scores, one per readout (views pushed when read).
    pub triplane: Vec<DecoderPoint>,
}

/// Held-out scores of a decoder other than the Gaussians at some point of the stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecoderPoint {
    pub views: usize,
    pub psnr: Option<f64>,
    pub ssim: Option<f64>,
    /// Set when the scores are of a refined field: its steps.
    pub refined: Option<usize>,
}

/// One point of a refine's held-out curve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefinePoint {
    pub step: usize,
    /// Seconds of optimisation so far.
    pub seconds: f64,
    pub psnr: f64,
    pub ssim: Option<f64>,
}

impl RunSeries {
    /// The label of a run with these settings: the merge policies it used and K.
    pub fn describe(points: &[ChunkStats], chunk: usize, streaming: bool) -> String {
        if !streaming {
            return "feed-forward".into();
        }
        let name = |p: MergePolicy| match p {
            MergePolicy::Regenerate => "regenerate",
            MergePolicy::PredictMerge => "Predict&Merge",
        };
        let first = points.first().map_or(MergePolicy::Regenerate, |p| p.policy);
        let mixed = points.iter().any(|p| p.policy != first);
        format!("{}{} K={chunk}", name(first), if mixed { " (policy changed)" } else { "" })
    }
}

/// The plots panel over the current run and an optional overlay.
pub struct ChunkPlots<'a> {
    pub current: &'a RunSeries,
    pub overlay: Option<&'a RunSeries>,
    /// Hide wall-clock values (deterministic snapshots).
    pub hide_timings: bool,
}

type Metric = (&'static str, fn(&ChunkStats) -> Option<f64>);

const METRICS: [Metric; 6] = [
    ("held-out PSNR (dB): Gaussians (blue), triplane (teal), novel view (violet)", |c| c.psnr),
    ("held-out SSIM", |c| c.ssim),
    ("Gaussians", |c| Some(c.gaussians as f64)),
    ("chunk latency (ms)", |c| Some(1e3 * c.latency_s)),
    ("fast-weight state (KiB)", |c| Some(c.state_bytes as f64 / 1024.0)),
    ("image tokens into the model; grey: what the raw frames would take", |c| Some(c.tokens as f64)),
];

/// Index of the tokens plot in `METRICS` (it adds the raw frames' line).
const TOKENS_PLOT: usize = 5;
const RAW_FRAMES: egui::Color32 = egui::Color32::from_rgb(150, 150, 150);

const CURRENT: egui::Color32 = egui::Color32::from_rgb(90, 170, 255);
const NOVEL: egui::Color32 = egui::Color32::from_rgb(190, 110, 255);
const REFINE: egui::Color32 = egui::Color32::from_rgb(120, 220, 120);
const TRIPLANE: egui::Color32 = egui::Color32::from_rgb(40, 200, 190);

/// The novel-view decoder's value of the PSNR (0) and SSIM (1) plots.
fn novel_metric(i: usize, c: &ChunkStats) -> Option<f64> {
    match i {
        0 => c.novel_psnr,
        1 => c.novel_ssim,
        _ => None,
    }
}
const OVERLAY: egui::Color32 = egui::Color32::from_rgb(255, 160, 60);

impl ChunkPlots<'_> {
    /// Draws the table and the six plots.
    pub fn ui(self, ui: &mut egui::Ui) {
        self.table(ui);
        ui.add_space(4.0);
        self.refine_plot(ui);
        for (i, (name, metric)) in METRICS.iter().enumerate() {
            if i == 3 && self.hide_timings {
                ui.label(egui::RichText::new("chunk latency: hidden in this run").weak());
                continue;
            }
            ui.label(*name);
            // No legend over the lines: the table's column headers carry the run colours.
            let total =
                self.current.points.last().or(self.overlay.and_then(|o| o.points.last())).map_or(1, |c| c.total_views);
            let plot = Plot::new(("chunk-plot", i))
                .height(78.0)
                .allow_drag(false)
                .allow_zoom(false)
                .allow_scroll(false)
                .include_x(0.0)
                .include_x(total as f64);
            let series = |run: &RunSeries| -> Vec<[f64; 2]> {
                run.points.iter().filter_map(|c| metric(c).map(|v| [c.views as f64, v])).collect()
            };
            plot.show(ui, |p| {
                if let Some(o) = self.overlay {
                    p.line(
                        Line::new(o.label.clone(), PlotPoints::from(series(o)))
                            .color(OVERLAY)
                            .style(LineStyle::Dashed { length: 6.0 }),
                    );
                }
                let novel: Vec<[f64; 2]> = self
                    .current
                    .points
                    .iter()
                    .filter_map(|c| novel_metric(i, c).map(|v| [c.views as f64, v]))
                    .collect();
                if !novel.is_empty() {
                    p.line(Line::new("novel view", PlotPoints::from(novel.clone())).color(NOVEL).width(1.5));
                    p.points(Points::new("novel view chunks", PlotPoints::from(novel)).color(NOVEL).radius(2.5));
                }
                let triplane = self.triplane_series(i, false);
                if !triplane.is_empty() {
                    p.line(Line::new("triplane", PlotPoints::from(triplane.clone())).color(TRIPLANE).width(1.5));
                    p.points(
                        Points::new("triplane readouts", PlotPoints::from(triplane))
                            .color(TRIPLANE)
                            .radius(3.5)
                            .shape(egui_plot::MarkerShape::Square),
                    );
                }
                let refined = self.triplane_series(i, true);
                if !refined.is_empty() {
                    p.points(
                        Points::new("triplane refined", PlotPoints::from(refined))
                            .color(TRIPLANE)
                            .radius(4.5)
                            .shape(egui_plot::MarkerShape::Diamond),
                    );
                }
                let raw: Vec<[f64; 2]> =
                    self.current.points.iter().map(|c| [c.views as f64, c.frame_tokens as f64]).collect();
                if i == TOKENS_PLOT && self.current.points.iter().any(|c| c.frame_tokens != c.tokens) {
                    p.line(Line::new("raw frames", PlotPoints::from(raw)).color(RAW_FRAMES).width(1.5));
                }
                let cur = series(self.current);
                p.line(Line::new(self.current.label.clone(), PlotPoints::from(cur.clone())).color(CURRENT).width(2.0));
                p.points(
                    Points::new(format!("{} chunks", self.current.label), PlotPoints::from(cur))
                        .color(CURRENT)
                        .radius(3.0),
                );
                if let Some((r, _)) = &self.current.refined {
                    if let Some(v) = metric(r).filter(|_| i != 3) {
                        p.points(
                            Points::new(
                                self.current
                                    .refine_scored_at
                                    .map_or("refined".into(), |at| format!("refined (scored at {at})")),
                                PlotPoints::from(vec![[r.views as f64, v]]),
                            )
                            .color(REFINE)
                            .radius(4.0)
                            .shape(egui_plot::MarkerShape::Diamond),
                        );
                    }
                }
            });
        }
    }

    /// The triplane readouts' values of the PSNR (0) and SSIM (1) plots against views: the
    /// stream's readouts, or (`refined`) the refined fields'.
    fn triplane_series(&self, plot: usize, refined: bool) -> Vec<[f64; 2]> {
        let value = |t: &DecoderPoint| match plot {
            0 => t.psnr,
            1 => t.ssim,
            _ => None,
        };
        self.current
            .triplane
            .iter()
            .filter(|t| t.refined.is_some() == refined)
            .filter_map(|t| value(t).map(|v| [t.views as f64, v]))
            .collect()
    }

    /// The refine's held-out PSNR against seconds (steps in the hover).
    fn refine_plot(&self, ui: &mut egui::Ui) {
        let curve = &self.current.refine_curve;
        if curve.is_empty() {
            return;
        }
        let last = curve[curve.len() - 1];
        let at = self.current.refine_scored_at.map_or(String::new(), |r| format!(", scored at {r}"));
        ui.label(format!("refine: held-out PSNR (dB) against seconds, {} steps so far{at}", last.step));
        let x = |p: &RefinePoint| if self.hide_timings { p.step as f64 } else { p.seconds };
        let pts: Vec<[f64; 2]> = curve.iter().map(|p| [x(p), p.psnr]).collect();
        Plot::new("refine-plot")
            .height(78.0)
            .allow_drag(false)
            .allow_zoom(false)
            .allow_scroll(false)
            .include_x(0.0)
            .x_axis_label(if self.hide_timings { "steps" } else { "seconds" })
            .show(ui, |p| {
                p.line(Line::new("refine", PlotPoints::from(pts.clone())).color(REFINE).width(2.0));
                p.points(Points::new("refine steps", PlotPoints::from(pts)).color(REFINE).radius(2.0));
            });
    }

    fn table(&self, ui: &mut egui::Ui) {
        let fmt = |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
        egui::Grid::new("chunk-table").striped(true).num_columns(3).show(ui, |ui| {
            ui.strong("");
            ui.label(egui::RichText::new(&self.current.label).strong().color(CURRENT));
            ui.label(
                egui::RichText::new(self.overlay.map_or(String::new(), |o| format!("{} (dashed)", o.label)))
                    .strong()
                    .color(OVERLAY),
            );
            ui.end_row();
            let last = |r: &RunSeries| r.points.last().copied();
            let (cur, over) = (last(self.current), self.overlay.and_then(last));
            let timing = |c: Option<ChunkStats>| {
                if self.hide_timings {
                    "hidden".into()
                } else {
                    fmt(c.map(|c| 1e3 * c.latency_s), 0)
                }
            };
            let rows: [(&str, Box<dyn Fn(Option<ChunkStats>) -> String>); 6] = [
                (
                    "views",
                    Box::new(|c: Option<ChunkStats>| {
                        c.map_or("-".into(), |c| format!("{} / {}", c.views, c.total_views))
                    }),
                ),
                ("PSNR (dB)", Box::new(move |c: Option<ChunkStats>| fmt(c.and_then(|c| c.psnr), 2))),
                ("SSIM", Box::new(move |c: Option<ChunkStats>| fmt(c.and_then(|c| c.ssim), 3))),
                ("Gaussians", Box::new(|c: Option<ChunkStats>| c.map_or("-".into(), |c| c.gaussians.to_string()))),
                ("latency (ms)", Box::new(timing)),
                (
                    "state (KiB)",
                    Box::new(move |c: Option<ChunkStats>| fmt(c.map(|c| c.state_bytes as f64 / 1024.0), 1)),
                ),
            ];
            for (name, value) in rows.iter() {
                ui.label(*name);
                ui.label(value(cur));
                ui.label(if self.overlay.is_some() { value(over) } else { String::new() });
                ui.end_row();
            }
            if let Some(c) = cur.filter(|c| c.novel_psnr.is_some()) {
                ui.label(egui::RichText::new("novel view").color(NOVEL));
                ui.label(format!("{} dB / {}", fmt(c.novel_psnr, 2), fmt(c.novel_ssim, 3)));
                ui.end_row();
            }
            if let Some(t) = self.current.triplane.last() {
                let what = match t.refined {
                    Some(steps) => format!("triplane (refined, {steps} steps)"),
                    None => format!("triplane ({} views)", t.views),
                };
                ui.label(egui::RichText::new(what).color(TRIPLANE));
                ui.label(format!("{} dB / {}", fmt(t.psnr, 2), fmt(t.ssim, 3)));
                ui.end_row();
            }
            if let Some((r, steps)) = &self.current.refined {
                let at = self.current.refine_scored_at.map_or(String::new(), |r| format!(", at {r}"));
                ui.label(format!("refined ({steps} steps{at})"));
                ui.label(format!("{} dB / {}", fmt(r.psnr, 2), fmt(r.ssim, 3)));
                ui.end_row();
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(policy: MergePolicy) -> ChunkStats {
        ChunkStats {
            chunk: 1,
            views: 4,
            total_views: 8,
            gaussians: 10,
            latency_s: 0.1,
            state_bytes: 1,
            policy,
            psnr: None,
            ssim: None,
            novel_psnr: None,
            novel_ssim: None,
            tokens: 0,
            frame_tokens: 0,
        }
    }

    #[test]
    fn run_labels_say_how_the_run_went() {
        assert_eq!(RunSeries::describe(&[], 4, false), "feed-forward");
        assert_eq!(RunSeries::describe(&[chunk(MergePolicy::Regenerate)], 4, true), "regenerate K=4");
        let mixed = [chunk(MergePolicy::PredictMerge), chunk(MergePolicy::Regenerate)];
        assert_eq!(RunSeries::describe(&mixed, 2, true), "Predict&Merge (policy changed) K=2");
    }
}
