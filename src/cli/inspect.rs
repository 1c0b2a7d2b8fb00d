//! `facebridge inspect`: print the NatNet packets in raw packet files and captures.
//!
//! A user's first tool at a real rig: point it at what Wireshark or tcpdump recorded (or at single
//! `.bin` datagrams) and see what Motive sent. A packet that cannot be read is reported with where
//! it failed and inspection continues; the exit code is 1 if anything failed.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;

use super::{CliError, Globals};
use crate::io::capture::{detect_format, read_raw, CaptureEvent, CaptureReader, FileFormat};

/// Raw flags of `facebridge inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Files to read: pcap or pcapng captures (recognised by their magic number) or raw packet
    /// files holding exactly one NatNet UDP payload each (anything else, typically `.bin`).
    #[arg(required = true, value_name = "FILE")]
    pub files: Vec<PathBuf>,

    /// UDP ports that carry NatNet in captures (source or destination); datagrams on other ports
    /// are counted and skipped. Repeat or comma-separate. Default: 1510 (command) and 1511 (data).
    #[arg(long = "port", value_name = "PORT", value_delimiter = ',', default_values_t = [1510u16, 1511u16])]
    pub ports: Vec<u16>,
}

/// Validated configuration of `facebridge inspect`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InspectConfig {
    pub files: Vec<PathBuf>,
    pub ports: Vec<u16>,
}

impl InspectArgs {
    /// Checks the flags.
    pub fn into_config(self) -> Result<InspectConfig, CliError> {
        if self.ports.contains(&0) {
            return Err(CliError::usage(
                "--port: 0 is not a UDP port NatNet can use (expected 1..=65535)",
            ));
        }
        Ok(InspectConfig {
            files: self.files,
            ports: self.ports,
        })
    }
}

/// Counts across all inputs, for the summary and the exit code.
#[derive(Debug, Default)]
struct Tally {
    packets: usize,
    failed: usize,
    skipped_ports: usize,
}

/// Runs `facebridge inspect`.
pub fn run(config: InspectConfig, globals: Globals) -> Result<(), CliError> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut tally = Tally::default();
    let written = config
        .files
        .iter()
        .try_for_each(|path| inspect_file(&config, globals, path, &mut out, &mut tally))
        .and_then(|()| out.flush());
    match written {
        Ok(()) => {}
        // `facebridge inspect x.pcapng | head`: the reader has seen enough; that is not a failure.
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
        Err(e) => return Err(CliError::runtime(format!("writing output: {e}"))),
    }
    if globals.verbosity >= 0 {
        eprintln!(
            "facebridge inspect: {} packets, {} failed, {} on other ports skipped",
            tally.packets, tally.failed, tally.skipped_ports
        );
    }
    if tally.failed > 0 {
        return Err(CliError::runtime(format!(
            "{} of {} packets could not be read",
            tally.failed, tally.packets
        )));
    }
    Ok(())
}

fn inspect_file(
    config: &InspectConfig,
    _globals: Globals,
    path: &std::path::Path,
    out: &mut impl Write,
    tally: &mut Tally,
) -> std::io::Result<()> {
    let name = path.display();
    let mut magic = [0u8; 4];
    let format = match std::fs::File::open(path).and_then(|mut f| {
        use std::io::Read;
        let n = f.read(&mut magic)?;
        Ok(detect_format(&magic[..n]))
    }) {
        Ok(f) => f,
        Err(e) => {
            tally.failed += 1;
            writeln!(out, "{name}: error: cannot read: {e}")?;
            return Ok(());
        }
    };
    if format == FileFormat::Raw {
        match read_raw(path) {
            Ok(bytes) => {
                tally.packets += 1;
                writeln!(out, "{name}: {}", header_summary(&bytes))?;
            }
            Err(e) => {
                tally.failed += 1;
                writeln!(out, "error: {e}")?;
            }
        }
        return Ok(());
    }
    let mut reader = match CaptureReader::open(path) {
        Ok(r) => r,
        Err(e) => {
            tally.failed += 1;
            writeln!(out, "error: {e}")?;
            return Ok(());
        }
    };
    while let Some(event) = reader.next_event() {
        match event {
            Ok(CaptureEvent::Datagram(d)) => {
                let ours =
                    config.ports.contains(&d.src.port()) || config.ports.contains(&d.dst.port());
                if !ours {
                    tally.skipped_ports += 1;
                    continue;
                }
                tally.packets += 1;
                writeln!(
                    out,
                    "{name} #{} {:.6} {} -> {} {}",
                    d.index,
                    d.timestamp.as_secs_f64(),
                    d.src,
                    d.dst,
                    header_summary(&d.payload)
                )?;
            }
            Ok(CaptureEvent::Incomplete(inc)) => {
                tally.failed += 1;
                writeln!(
                    out,
                    "{name} #{} error: IPv4 datagram {} -> {} id {:#06x} incomplete: {} ({} fragments, {} bytes received)",
                    inc.first_index,
                    inc.key.src,
                    inc.key.dst,
                    inc.key.identification,
                    inc.reason,
                    inc.fragments,
                    inc.received_bytes
                )?;
            }
            Ok(CaptureEvent::Malformed(m)) => {
                tally.failed += 1;
                writeln!(out, "{name} #{} error: {}", m.index, m.error)?;
            }
            Err(e) => {
                tally.failed += 1;
                writeln!(out, "error: {e}")?;
            }
        }
    }
    Ok(())
}

/// The 4-byte NatNet header every message starts with: message id and payload length (u16 LE).
fn header_summary(bytes: &[u8]) -> String {
    match bytes {
        [a, b, c, d, rest @ ..] => {
            let id = u16::from_le_bytes([*a, *b]);
            let len = u16::from_le_bytes([*c, *d]);
            format!(
                "{} bytes, NatNet message id {id}, {len} payload bytes declared, {} present",
                bytes.len(),
                rest.len()
            )
        }
        _ => format!("{} bytes, too short for a NatNet header", bytes.len()),
    }
}
