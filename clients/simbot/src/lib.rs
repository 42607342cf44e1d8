//! simbot's command line. The simulated ballbot itself is
//! [`gracenav::simbot`], so that `navd demo` can run it too; this crate
//! re-exports it for the tests and adds the `simbot` binary's CLI.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod cli;

pub use gracenav::simbot::*;
