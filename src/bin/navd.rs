//! `navd`: the gracenav navigation service and its offline tools.
fn main() -> std::process::ExitCode {
    gracenav::cli::main()
}
