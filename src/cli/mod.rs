//! The `facebridge` command line: one file per subcommand, ripgrep style.
//!
//! `src/main.rs` only parses [`Cli`], calls [`run`] and turns the result into an exit code with
//! [`CliError::exit_code`]. Each subcommand module owns
//!
//! * a clap `Args` struct (the raw flags, with help text that says what the flag really does),
//! * a validation step turning it into a config struct (`Args::into_config() -> Result<Config, CliError>`:
//!   every bad value becomes a [`CliError::Usage`] naming the flag and what was expected),
//! * `run(config, &Globals) -> Result<(), CliError>`.
//!
//! Adding a subcommand = one new file, one `pub mod`, one [`Command`] variant and one match arm
//! in [`run`].
//!
//! Exit codes: 0 success, 1 runtime failure (I/O, a packet that failed to decode, a lost
//! connection), 2 usage or configuration error (clap's own parse errors also exit with 2).

use std::fmt;

use clap::{Parser, Subcommand};

pub mod bench;
pub mod calibrate;
pub mod connect;
pub mod demo;
pub mod doctor;
pub mod export;
pub mod inspect;
pub mod preview;
pub mod record;
pub mod replay;
pub mod run;
pub mod score;
pub mod soak;

/// facebridge: optical motion capture (NatNet / serial) → RBF retargeting → LBS face deformation → OSC.
#[derive(Debug, Parser)]
#[command(name = "facebridge", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    /// More output: -v shows per-packet details and info logs, -vv debug logs, -vvv trace logs.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,

    /// Less output: -q shows only errors in the log, -qq silences the log. RUST_LOG, when set,
    /// overrides both flags for the log (e.g. RUST_LOG=facebridge=debug).
    #[arg(short, long, action = clap::ArgAction::Count, global = true, conflicts_with = "verbose")]
    pub quiet: u8,

    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Decode NatNet packets from raw packet files (.bin), pcap/pcapng captures or a live server and print them.
    Inspect(inspect::InspectArgs),
    /// Score the retargeting method against blendshape ground truth (mean / p95 vertex error per variant).
    Score(score::ScoreArgs),
    /// Join a live NatNet server (or read a serial device: --serial) and write every packet with its receive time to a pcapng log.
    Record(record::RecordArgs),
    /// Run the live bridge: NatNet in, retargeted and deformed avatar out over OSC and to files.
    Run(Box<run::RunArgs>),
    /// Replay a packet log or capture through the bridge (same options as run; --fixed-clock for byte-identical re-runs).
    Replay(Box<replay::ReplayArgs>),
    /// Calibrate the actor: measure the performer's neutral face from a log or a live source (NatNet / serial) and write an actor rig without a mesh (use it with run/replay --actor).
    Calibrate(Box<calibrate::CalibrateArgs>),
    /// Run simulator → bridge → OSC receiver on loopback and show live statistics (start here).
    Demo(demo::DemoArgs),
    /// Render the deformed avatar to PNG from a log or a live source: one frame, a contact sheet or an animated PNG.
    Preview(Box<preview::PreviewArgs>),
    /// Measure latency (per stage, against the null relay of this machine) and throughput of the bridge.
    Bench(Box<bench::BenchArgs>),
    /// Write the avatar as a skinned glTF 2.0 binary (.glb): one joint per feature point, the bridge's LBS weights, for points mode in any glTF engine.
    Export(export::ExportArgs),
    /// Run the bridge for a long time against the simulator under network faults and server restarts; check memory, queues and counters stay flat.
    Soak(soak::SoakArgs),
    /// Diagnose the network path to a NatNet server: interfaces, ports, handshake, where multicast or unicast frames arrive; ends with a verdict and the flags to use.
    Doctor(doctor::DoctorArgs),
}

/// Options every subcommand sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Globals {
    /// Net verbosity: `-v` count minus `-q` count.
    pub verbosity: i8,
}

impl Globals {
    pub fn from_cli(cli: &Cli) -> Globals {
        Globals {
            verbosity: (cli.verbose.min(100) as i8) - (cli.quiet.min(100) as i8),
        }
    }
}

/// What went wrong, and therefore which exit code to use.
#[derive(Debug)]
pub enum CliError {
    /// Bad flags or configuration (exit code 2): the message names the flag, file or key and
    /// what was expected.
    Usage(String),
    /// A failure while running (exit code 1).
    Runtime(String),
}

impl CliError {
    /// 2 for usage/config errors, 1 for runtime failures.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Usage(_) => 2,
            CliError::Runtime(_) => 1,
        }
    }

    pub fn usage(msg: impl Into<String>) -> Self {
        CliError::Usage(msg.into())
    }

    pub fn runtime(msg: impl Into<String>) -> Self {
        CliError::Runtime(msg.into())
    }
}

/// A bridge that did not start: a usage error when what the user asked for is wrong (files,
/// rigs, values), a runtime failure otherwise (sockets, devices).
impl From<crate::bridge::run::StartError> for CliError {
    fn from(e: crate::bridge::run::StartError) -> Self {
        if e.is_config() {
            CliError::usage(e.to_string())
        } else {
            CliError::runtime(e.to_string())
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Usage(m) => write!(f, "{m}"),
            CliError::Runtime(m) => write!(f, "{m}"),
        }
    }
}

impl std::error::Error for CliError {}

/// Installs the `tracing` subscriber: log lines go to stderr (stdout is for command output);
/// the level comes from `RUST_LOG` if set, else from `-v`/`-q` (default: warnings).
pub fn init_logging(globals: Globals) {
    use tracing_subscriber::EnvFilter;
    let default = match globals.verbosity {
        i8::MIN..=-2 => "off",
        -1 => "error",
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    // A second initialisation (tests calling run twice) is harmless: keep the first.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<(), CliError> {
    let globals = Globals::from_cli(&cli);
    init_logging(globals);
    if let Command::Run(_) | Command::Replay(_) = cli.command {
        // Before any thread exists, so SIGUSR1 (re-calibrate) is blocked in all of them.
        let _ = calibrate::recalibration_requests();
    }
    match cli.command {
        Command::Inspect(args) => inspect::run(args.into_config()?, globals),
        Command::Score(args) => score::run(args.into_config()?, globals),
        Command::Record(args) => record::run(args.into_config()?, globals),
        Command::Run(args) => {
            let record = args.record.clone();
            run::run_with((*args).into_config()?, record, globals)
        }
        Command::Replay(args) => replay::run((*args).into_config()?, globals),
        Command::Calibrate(args) => calibrate::run((*args).into_config()?, globals),
        Command::Demo(args) => demo::run(args.into_config()?, globals),
        Command::Bench(args) => bench::run((*args).into_config()?, globals),
        Command::Export(args) => export::run(args.into_config()?, globals),
        Command::Soak(args) => soak::run(args.into_config()?, globals),
        Command::Doctor(args) => doctor::run(args.into_config()?, globals),
        Command::Preview(args) => preview::run((*args).into_config()?, globals),
    }
}

/// Resolves a rig flag (`--avatar`, …): a path as given when it ends in `.toml` or names a
/// folder, else the name of a shipped rig (ict, mediapipe, lee_perry_smith); a usage error naming
/// the flag otherwise. (Whether a given path can be read is the rig loader's error, which names
/// the file.)
pub(crate) fn rig_flag(flag: &str, value: &str) -> Result<std::path::PathBuf, CliError> {
    crate::bridge::config::rig_ref(value).map_err(|e| CliError::usage(format!("{flag}: {e}")))
}

/// Parses a `--natnet-version X.Y` flag: `None` when absent, a usage error naming the flag when the
/// text is not a version or the version is outside what the decoder supports (2.5 to 4.x).
pub(crate) fn natnet_version_flag(
    flag: Option<&str>,
) -> Result<Option<crate::wire::natnet::Version>, CliError> {
    let Some(s) = flag else { return Ok(None) };
    let v: crate::wire::natnet::Version = s
        .parse()
        .map_err(|e| CliError::usage(format!("--natnet-version: {e}")))?;
    if !v.is_supported() {
        return Err(CliError::usage(format!(
            "--natnet-version {v}: supported versions are 2.5 to 4.x"
        )));
    }
    Ok(Some(v))
}
