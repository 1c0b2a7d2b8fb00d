//! The `facebridge` binary: parse the arguments, run, map the outcome to an exit code
//! (0 ok, 1 runtime error, 2 usage/config error). Everything else lives in `facebridge::cli`.

use std::process::ExitCode;

use clap::Parser;
use facebridge::cli::{run, Cli};

fn main() -> ExitCode {
    // clap prints its own usage errors and exits with 2.
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("facebridge: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
