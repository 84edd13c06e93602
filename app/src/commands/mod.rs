//! The subcommands of `ttt-studio`: one file each, each owning its clap
//! `Args` struct and a `run`; `args` holds the argument groups and choices
//! several share, `support` the helpers (progress bar, open, score, refine).

pub mod args;
pub mod cameras;
pub mod composite;
pub mod convert;
pub mod demo_scene;
pub mod eval;
pub mod forward;
pub mod geometry;
pub mod model_card;
pub mod procedural;
pub mod ranks;
pub mod reconstruct;
pub mod refine;
pub mod render;
pub mod stream_bench;
pub mod stream_fidelity;
pub mod stream_plot;
pub mod support;
pub mod train;
pub mod view;

use clap::Subcommand;

/// A subcommand.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Open the viewer window (the default without a subcommand).
    View(view::ViewArgs),
    /// Render one camera of an opencv_cameras.json to an 8-bit RGB PNG.
    Render(render::RenderArgs),
    /// Convert a Gaussian scene between .ply (any variant in, INRIA out), .compressed.ply, .glb, .splat and .spz.
    Convert(convert::ConvertArgs),
    /// Reconstruct a posed image folder with tttLRM and write the scene (.ply, .compressed.ply, .glb, .splat or .spz).
    Reconstruct(reconstruct::ReconstructArgs),
    /// Score a reconstruction (or an existing scene) on a dataset's held-out views.
    Eval(eval::EvalArgs),
    /// Refine a scene (or the dataset's sparse points) by gradient descent against the input views.
    Refine(refine::RefineCommandArgs),
    /// Train tttLRM (procedural scenes by default) into a checkpoint folder; --resume continues it.
    Train(train::TrainArgs),
    /// Score a checkpoint folder on the procedural test set (and a real dataset) and append it to its MODEL_CARD.md.
    ModelCard(model_card::ModelCardArgs),
    /// Write a procedural scene as a posed dataset (PNG images + opencv_cameras.json).
    Procedural(procedural::ProceduralArgs),
    /// Write the cameras of any supported dataset as opencv_cameras.json (original world frame).
    Cameras(cameras::CamerasArgs),
    /// Run tttLRM on tensors in the fixtures' input layout and write the five Gaussian tensors.
    Forward(forward::ForwardArgs),
    /// Run StreamVGGT on images in the fixtures' layout: cameras, depth and point maps.
    Geometry(geometry::GeometryArgs),
    /// Stream frames through StreamVGGT under a cache policy and record each step's cost as JSON.
    StreamBench(stream_bench::StreamBenchArgs),
    /// Plot stream-bench records (latency, state size and GFLOP against frames) as one PNG.
    StreamPlot(stream_plot::StreamPlotArgs),
    /// Register and fuse a folder of overlapping frames into composite views (IncVGGT's input side).
    Composite(composite::CompositeArgs),
    /// Write the procedural demo scene as a PLY.
    DemoScene(demo_scene::DemoSceneArgs),
}

impl Command {
    /// Runs the subcommand.
    pub fn run(self) -> anyhow::Result<()> {
        match self {
            Command::View(a) => a.run(),
            Command::Render(a) => a.run(),
            Command::Convert(a) => a.run(),
            Command::Reconstruct(a) => a.run(),
            Command::Eval(a) => a.run(),
            Command::Refine(a) => a.run(),
            Command::Train(a) => a.run(),
            Command::ModelCard(a) => a.run(),
            Command::Procedural(a) => a.run(),
            Command::Cameras(a) => a.run(),
            Command::Forward(a) => a.run(),
            Command::Geometry(a) => a.run(),
            Command::DemoScene(a) => a.run(),
            Command::StreamBench(a) => a.run(),
            Command::Composite(a) => a.run(),
            Command::StreamPlot(a) => a.run(),
        }
    }
}
