//! The `aorta` command, built inside the integration package for its tests.

fn main() -> std::process::ExitCode {
    aorta_cli::main()
}
