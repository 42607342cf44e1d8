//! `navctl`: a thin command-line client of navd speaking the gracenav wire
//! protocol (`proto/README.md`) over Zenoh.
//!
//! - [`args`]: the command line.
//! - [`session`]: the Zenoh session and the query/reply plumbing.
//! - [`commands`]: one function per subcommand, and how results are printed.
//!
//! Exit status: 0 on success, 1 when navd refused the request, 2 for a usage
//! error, 3 when navd could not be reached.

mod args;
mod commands;
mod session;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = args::Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("navctl: cannot start the tokio runtime: {e}");
            return ExitCode::from(commands::EXIT_UNREACHABLE);
        }
    };
    match runtime.block_on(commands::run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("navctl: {e:#}");
            ExitCode::from(commands::exit_code(&e))
        }
    }
}
