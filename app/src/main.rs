//! The `ttt-studio` binary: the viewer window, or a headless command.

use std::process::ExitCode;

use clap::Parser;
use ttt_studio::cli::Cli;
use ttt_studio::commands::ranks::Reported;

fn main() -> ExitCode {
    ttt_kernels::malloc::retain_freed_memory();
    ttt_model::threads::fix_thread_counts();
    let cli = Cli::parse();
    init_logging(cli.verbose);
    match cli.into_command().run() {
        Ok(()) => ExitCode::SUCCESS,
        // A distributed rank prints its own error before the ranks part (see `Ranks::agree`).
        Err(e) if e.is::<Reported>() => ExitCode::FAILURE,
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
