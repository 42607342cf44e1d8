//! `simbot`: a simulated ballbot executing gracenav's policy switches over Zenoh.
fn main() -> std::process::ExitCode {
    gracenav_simbot::cli::main()
}
