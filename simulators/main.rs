//! `facebridge-sim`: the bundled simulators as a program. Parses the arguments, runs the chosen
//! simulator, maps errors to exit codes (0 ok, 1 runtime error, 2 usage or configuration
//! error). The simulators themselves live in the library (`facebridge::sim`).

use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};
use facebridge::sim::natnet::{self, NatnetArgs, SimError};

/// Simulated mocap hardware for facebridge: run the bridge, its tests and demos without a rig.
#[derive(Debug, Parser)]
#[command(name = "facebridge-sim", version)]
struct Cli {
    #[command(subcommand)]
    command: Option<SimCommand>,
}

/// One subcommand per simulated device.
#[derive(Debug, Subcommand)]
enum SimCommand {
    /// Act as an OptiTrack Motive NatNet server streaming a simulated face.
    Natnet(NatnetArgs),
    /// Act as a serial marker device streaming a simulated face (pty or serial device).
    Serial(facebridge::sim::serial::SerialArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        None => {
            // No subcommand: say what there is.
            let _ = Cli::command().print_help();
            return ExitCode::SUCCESS;
        }
        Some(SimCommand::Natnet(args)) => natnet::run(&args).map(|_| ()),
        Some(SimCommand::Serial(args)) => {
            return match facebridge::sim::serial::run(&args) {
                Ok(_) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("facebridge-sim: error: {e}");
                    use facebridge::sim::serial::SerialSimError as E;
                    match e {
                        E::Config { .. } | E::Performance(_) => ExitCode::from(2),
                        E::Io { .. } => ExitCode::from(1),
                    }
                }
            };
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("facebridge-sim: error: {e}");
            match e {
                SimError::Config { .. } | SimError::Performance(_) => ExitCode::from(2),
                _ => ExitCode::from(1),
            }
        }
    }
}
