//! The standalone `fresh-events` command line tool; all logic lives in `fresh_events::cli`.

fn main() -> std::process::ExitCode {
    fresh_events::cli::main_with_args(std::env::args_os())
}
