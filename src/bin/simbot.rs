//! `simbot`: a simulated ballbot executing gracenav's policy switches over
//! Zenoh ([`gracenav::simbot`]). A binary of this package, so that the
//! multi-process tests start it as `CARGO_BIN_EXE_simbot`.
fn main() -> std::process::ExitCode {
    gracenav::simbot::cli::main()
}
