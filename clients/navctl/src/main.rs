//! `navctl`: a thin command-line client of navd speaking the gracenav wire
//! protocol (`proto/README.md`) over Zenoh.
//!
//! - [`args`]: the command line.
//! - [`session`]: the Zenoh session and the query/reply plumbing.
//! - [`commands`]: the task commands, the dispatch to the others, and how
//!   results are printed.
//! - [`watch`]: following a task live; [`progress`]: what is known of it and
//!   its progress line.
//! - [`map`]: map files on disk and on the wire.
//! - [`when`]: times on the command line (`--at`).
//! - [`errors`]: refusals and what to do about them, and exit statuses.
//!
//! Exit status: 0 on success (for `watch`, the task ended done), 1 when navd
//! refused the request or the watched task failed or was cancelled, 2 for a
//! usage error (bad arguments, a map file navctl cannot use), 3 when navd
//! could not be reached.

mod args;
mod commands;
mod errors;
mod map;
mod progress;
mod session;
mod watch;
mod when;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = args::Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("navctl: cannot start the tokio runtime: {e}");
            return ExitCode::from(errors::EXIT_UNREACHABLE);
        }
    };
    match runtime.block_on(commands::run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("navctl: {e:#}");
            ExitCode::from(errors::exit_code(&e))
        }
    }
}
