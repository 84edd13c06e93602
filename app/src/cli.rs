//! The command line (clap): global flags and the subcommand (`commands`).

use clap::Parser;

pub use crate::commands::Command;

/// ttt-studio: a workbench for feed-forward 3D reconstruction.
#[derive(Parser, Debug)]
#[command(name = "ttt-studio", version, about)]
pub struct Cli {
    /// More logging (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Option<Command>,
}

impl Cli {
    /// The subcommand, `view` without one.
    pub fn into_command(self) -> Command {
        self.command.unwrap_or(Command::View(Default::default()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cli_is_well_formed() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
