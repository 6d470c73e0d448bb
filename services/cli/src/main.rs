//! The `aorta` binary; see the `aorta_cli` library.

fn main() -> std::process::ExitCode {
    aorta_cli::main()
}
