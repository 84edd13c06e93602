//! The `ttt-studio` binary: the viewer window, or a headless command.

use std::process::ExitCode;
use std::sync::Arc;

use clap::Parser;
use ttt_studio::cli::{Cli, Command};
use ttt_studio::{commands, pipeline_commands, refine_commands, train_command, StudioApp, StudioOptions};

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.verbose);
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn init_logging(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(format!("{default},wgpu_core=warn,wgpu_hal=warn,naga=warn"))
    });
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command.unwrap_or(Command::View { file: None, play: false }) {
        Command::View { file, play } => view(file, play),
        Command::Render { scene, cameras, frame, width, height, background, sh_degree, backend, out } => {
            commands::render(&commands::RenderArgs { scene, cameras, frame, width, height, background, sh_degree, backend, out })
        }
        Command::Convert { input, output } => commands::convert(&input, &output),
        Command::Reconstruct { model, out } => pipeline_commands::reconstruct_command(&model, &out),
        Command::Eval { model, scene, json, renders } => pipeline_commands::eval_command(&model, scene.as_deref(), &json, renders.as_deref()),
        Command::Refine { input, scene, from_points, sh_degree, refine, resolution, json, out } => {
            refine_commands::refine_command(&refine_commands::RefineCommand {
                input: &input,
                scene: scene.as_deref(),
                from_points,
                sh_degree,
                refine: &refine,
                resolution,
                json: json.as_deref(),
                out: &out,
            })
        }
        Command::Train { out, resume, steps, config, data, input_views, target_views, schedule, save_every, seed, lr, total_steps, point_loss } => {
            train_command::train_command(&train_command::TrainCommand { out, resume, steps, config, data, input_views, target_views, schedule, save_every, seed, lr, total_steps, point_loss })
        }
        Command::ModelCard { dir, scenes, refine, real } => {
            let dir = dir.unwrap_or_else(ttt_studio::bundled::checkpoint_dir);
            train_command::model_card_command(&dir, scenes, refine, real.as_deref())
        }
        Command::Procedural { out, seed, index, views, resolution } => train_command::procedural_command(&out, seed, index, views, resolution),
        Command::Cameras { input, out } => pipeline_commands::cameras_command(&input, &out),
        Command::DemoScene { out, count } => commands::demo_scene(&out, count),
        Command::Forward { checkpoint, config, inputs, out, schedule, ns_precision } => {
            commands::forward(&commands::ForwardArgs { checkpoint, config, inputs, out, schedule, ns_precision })
        }
    }
}

fn view(file: Option<std::path::PathBuf>, play: bool) -> anyhow::Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("ttt-studio")
            .with_inner_size([1280.0, 800.0])
            .with_drag_and_drop(true),
        renderer: eframe::Renderer::Wgpu,
        wgpu_options: wgpu_configuration(),
        ..Default::default()
    };
    let opts = StudioOptions { open: file, play, ..Default::default() };
    eframe::run_native("ttt-studio", options, Box::new(|cc| Ok(Box::new(StudioApp::new(cc, opts)))))
        .map_err(|e| anyhow::anyhow!("could not open the window: {e}"))
}

/// egui's wgpu setup, asking the device for the renderer's features and the
/// adapter's buffer limits so million-splat scenes fit.
fn wgpu_configuration() -> egui_wgpu::WgpuConfiguration {
    let mut setup = egui_wgpu::WgpuSetupCreateNew::without_display_handle();
    setup.device_descriptor = Arc::new(|adapter| {
        let base = wgpu::Limits { max_texture_dimension_2d: 8192, ..wgpu::Limits::default() };
        wgpu::DeviceDescriptor {
            label: Some("ttt-studio"),
            required_features: ttt_render::gpu::wanted_features(adapter),
            required_limits: ttt_render::gpu::wanted_limits(adapter, base),
            ..Default::default()
        }
    });
    egui_wgpu::WgpuConfiguration { wgpu_setup: egui_wgpu::WgpuSetup::CreateNew(setup), ..Default::default() }
}
