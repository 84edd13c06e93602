//! `ttt-studio stream-plot`: the records of several `stream-bench` runs as one
//! PNG, latency, state bytes and GEMM work against frames, a line per run.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use plotters::prelude::*;

/// Plot stream-bench records (latency, state size, GFLOP against frames) as a PNG.
#[derive(clap::Args, Debug)]
pub struct StreamPlotArgs {
    /// stream-bench JSON files, one line each (named by their "memory").
    #[arg(long, num_args = 1.., required = true)]
    pub json: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Image width in pixels (the height is 2/5 of it).
    #[arg(long, default_value_t = 1500)]
    pub width: u32,
    /// Linear y axes (the default is logarithmic, so flat runs stay visible beside a growing one).
    #[arg(long)]
    pub linear: bool,
}

/// One run's series.
struct Run {
    name: String,
    /// (frame, latency ms, state MB, GFLOP).
    points: Vec<(f64, f64, f64, f64)>,
}

fn read_run(path: &PathBuf) -> Result<Run> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let doc: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not stream-bench JSON", path.display()))?;
    let Some(frames) = doc["frames"].as_array() else {
        bail!("{}: no \"frames\" array (not a stream-bench record)", path.display())
    };
    let mut points = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let get =
            |k: &str| f[k].as_f64().with_context(|| format!("{}: frames[{i}] has no number \"{k}\"", path.display()));
        points.push((get("frame")?, get("latency_ms")?, get("state_bytes")? / 1e6, get("gflop")?));
    }
    let mut name = doc["memory"].as_str().unwrap_or("run").to_string();
    if name == "fast-weights" {
        name = match doc["max_virtual_views"].as_u64() {
            Some(v) => format!("fast weights, {v} virtual views"),
            None => "fast weights, unbounded".into(),
        };
    }
    if let Some(k) = doc["k"].as_u64().filter(|_| name == "topk" || name == "window") {
        name = format!("{name} k={k}");
    }
    Ok(Run { name, points })
}

impl StreamPlotArgs {
    /// Reads the runs and draws the three panels.
    pub fn run(self) -> Result<()> {
        let runs: Vec<Run> = self.json.iter().map(read_run).collect::<Result<_>>()?;
        plotters::style::register_font("sans-serif", FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT)
            .map_err(|_| anyhow::anyhow!("the bundled font did not load"))?;
        let (w, h) = (self.width.max(600), (self.width.max(600) * 2 / 5).max(300));
        let mut buf = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.fill(&WHITE).map_err(draw_err)?;
            let panels = root.split_evenly((1, 3));
            let metrics: [(&str, fn(&(f64, f64, f64, f64)) -> f64); 3] =
                [("latency (ms)", |p| p.1), ("state (MB)", |p| p.2), ("GFLOP per frame", |p| p.3)];
            let colours = [
                RGBColor(31, 119, 180),
                RGBColor(214, 39, 40),
                RGBColor(44, 160, 44),
                RGBColor(255, 127, 14),
                RGBColor(148, 103, 189),
                RGBColor(140, 86, 75),
            ];
            for (panel, (label, metric)) in panels.iter().zip(metrics) {
                let x_max = runs.iter().flat_map(|r| r.points.iter().map(|p| p.0)).fold(1.0, f64::max);
                let values = || runs.iter().flat_map(|r| r.points.iter().map(metric));
                let y_max = values().fold(0.0, f64::max).max(1e-9);
                let y_min = values().filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min).min(y_max);
                let mut builder = ChartBuilder::on(panel);
                builder.caption(label, ("sans-serif", 22)).margin(12).x_label_area_size(36).y_label_area_size(60);
                if self.linear {
                    let mut chart = builder.build_cartesian_2d(0.0..x_max, 0.0..y_max * 1.05).map_err(draw_err)?;
                    chart.configure_mesh().x_desc("frame").label_style(("sans-serif", 14)).draw().map_err(draw_err)?;
                    draw_runs(&mut chart, &runs, metric, &colours)?;
                } else {
                    let mut chart = builder
                        .build_cartesian_2d(0.0..x_max, (y_min * 0.8..y_max * 1.25).log_scale())
                        .map_err(draw_err)?;
                    chart
                        .configure_mesh()
                        .x_desc("frame")
                        .y_desc("log scale")
                        .label_style(("sans-serif", 14))
                        .draw()
                        .map_err(draw_err)?;
                    draw_runs(&mut chart, &runs, metric, &colours)?;
                }
            }
            root.present().map_err(draw_err)?;
        }
        let img = image::RgbImage::from_raw(w, h, buf).context("plot buffer size")?;
        ttt_datasets::image_file::save_png(&img, &self.out)
            .with_context(|| format!("writing {}", self.out.display()))?;
        eprintln!("wrote {} ({} runs)", self.out.display(), runs.len());
        Ok(())
    }
}

/// Each run's line and its legend entry on one panel.
fn draw_runs<'a, X, Y>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, Cartesian2d<X, Y>>,
    runs: &[Run],
    metric: fn(&(f64, f64, f64, f64)) -> f64,
    colours: &[RGBColor],
) -> Result<()>
where
    X: plotters::coord::ranged1d::Ranged<ValueType = f64>,
    Y: plotters::coord::ranged1d::Ranged<ValueType = f64>,
{
    for (i, run) in runs.iter().enumerate() {
        let c = colours[i % colours.len()];
        // Non-positive values have no place on a log axis: they are left out of the line.
        let points = run.points.iter().map(|p| (p.0, metric(p))).filter(|p| p.1 > 0.0);
        chart
            .draw_series(LineSeries::new(points, c.stroke_width(2)))
            .map_err(draw_err)?
            .label(run.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(draw_err)?;
    Ok(())
}

fn draw_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing the plot: {e:?}")
}
