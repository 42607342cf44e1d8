//! The `navd` command line: one subcommand per stage or job, each a thin
//! layer that reads files, calls the core and prints what it returns.

mod palette;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// gracenav's navigation service and offline tools.
#[derive(Debug, Parser)]
#[command(name = "navd", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Build (or load) and verify the motion policy palette.
    Palette(palette::Args),
}

/// Parse the arguments and run the subcommand; errors go to stderr.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Palette(args) => palette::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("navd: {e:#}");
            ExitCode::FAILURE
        }
    }
}
