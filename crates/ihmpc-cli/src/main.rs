//! The `ihmpc` command-line program.

fn main() -> std::process::ExitCode {
    match ihmpc_cli::cli::run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
