//! A serial marker device: the same seeded face performance as the NatNet simulator
//! ([`crate::sim::performance::Performance`]), sent as serial protocol v1 frames
//! (`docs/serial-protocol.md`, encoded by [`crate::wire::serial::FrameRepr::emit`]) to a serial
//! device or to a pseudo-terminal it creates, with optional seeded line faults.
//!
//! * [`SerialSim`] is the sans-IO part: frame `n`'s bytes (after fault injection) into a buffer
//!   allocated once. Marker id *i* is the performance's *i*-th marker — the order of
//!   [`Performance::marker_labels`], which is also the order the NatNet simulator streams
//!   them — so serial id *i* and the *i*-th NatNet marker drive the same feature point. The
//!   device timestamp of frame `n` is `n · 10⁶ / rate` µs (the device clock starts at 0), so the
//!   byte stream is a pure function of the seed and the arguments.
//! * [`stream`] paces frames at a fixed rate against absolute deadlines (`start + n / rate`, so
//!   the rate does not drift; plain `sleep`, since a serial line's own byte timing is far coarser
//!   than the tens of microseconds of timer slack).
//! * [`run`] is `facebridge-sim serial`.
//!
//! Faults (`--garbage P`, `--drop P`) come from a SplitMix64 seeded from the performance seed:
//! with probability `P` a burst of 1–32 random bytes (zero bytes included, so they can fake
//! delimiters) is written before a frame; each byte of a frame is left out with probability
//! `P`. Both are what a noisy or overrun UART does; the receiver must lose only the frames they
//! touch.

use std::fmt;
use std::io::{self, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args;
use serialport::{SerialPort, TTYPort};

use crate::sim::performance::{MarkerSample, Performance, PerformanceConfig, PerformanceError};
use crate::sim::performer::Performer;
use crate::sim::rng::{self, SplitMix64};
use crate::wire::serial::{FrameRepr, MarkerRecord, MAX_MARKERS, MAX_WIRE_LEN};

/// Longest garbage burst.
pub const MAX_GARBAGE: usize = 32;

/// How long `run` keeps the device open after the last frame.
pub const LINGER: Duration = Duration::from_millis(200);

/// Seed purpose of the fault generator (distinct from the performance's own draws).
const PURPOSE_FAULTS: u64 = 0x5e71a1;

/// Line faults to inject.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Faults {
    /// Probability per frame of a garbage burst before it, `0 ..= 1`.
    pub garbage: f64,
    /// Probability per byte of leaving it out, `0 ..= 1`.
    pub drop: f64,
}

/// What a [`SerialSim`] has produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SerialSimStats {
    /// Frames produced.
    pub frames: u64,
    /// Garbage bytes injected.
    pub garbage_bytes: u64,
    /// Frame bytes left out.
    pub dropped_bytes: u64,
    /// Frames not (completely) written because the line would not take them in time
    /// (nobody reading a pseudo-terminal).
    pub unsent: u64,
}

/// The sans-IO serial device: performance frames → wire bytes with faults.
pub struct SerialSim {
    performance: Performance,
    faults: Faults,
    rng: SplitMix64,
    samples: Vec<MarkerSample>,
    records: Vec<MarkerRecord>,
    wire: Vec<u8>,
    out: Vec<u8>,
    next: u64,
    stats: SerialSimStats,
}

impl fmt::Debug for SerialSim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SerialSim")
            .field("markers", &self.records.len())
            .field("faults", &self.faults)
            .field("next", &self.next)
            .finish_non_exhaustive()
    }
}

/// Why the serial simulator could not start or stopped.
#[derive(Debug)]
pub enum SerialSimError {
    /// The performance (rig, blendshapes) is not usable.
    Performance(PerformanceError),
    /// An argument is out of range.
    Config {
        /// The argument.
        field: &'static str,
        /// What was expected.
        expected: String,
    },
    /// Opening or writing the device failed.
    Io {
        /// What was being done.
        what: String,
        /// The error.
        error: io::Error,
    },
}

impl fmt::Display for SerialSimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SerialSimError::Performance(e) => write!(f, "{e}"),
            SerialSimError::Config { field, expected } => write!(f, "{field}: expected {expected}"),
            SerialSimError::Io { what, error } => write!(f, "{what}: {error}"),
        }
    }
}

impl std::error::Error for SerialSimError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SerialSimError::Performance(e) => Some(e),
            SerialSimError::Io { error, .. } => Some(error),
            SerialSimError::Config { .. } => None,
        }
    }
}

impl SerialSim {
    /// A device playing `performance` from frame 0. Fails when the performance has more markers
    /// than a serial frame carries.
    pub fn new(performance: Performance, faults: Faults) -> Result<Self, SerialSimError> {
        let n = performance.marker_count();
        if n > MAX_MARKERS {
            return Err(SerialSimError::Config {
                field: "rig",
                expected: format!("at most {MAX_MARKERS} markers, not {n}"),
            });
        }
        for (field, p) in [("--garbage", faults.garbage), ("--drop", faults.drop)] {
            if !(0.0..=1.0).contains(&p) {
                return Err(SerialSimError::Config {
                    field,
                    expected: format!("a probability in 0 ..= 1, not {p}"),
                });
            }
        }
        let seed = rng::hash(performance.config().seed, PURPOSE_FAULTS, 0, 0);
        Ok(SerialSim {
            performance,
            faults,
            rng: SplitMix64::new(seed),
            samples: vec![MarkerSample::default(); n],
            records: vec![MarkerRecord::default(); n],
            wire: vec![0; MAX_WIRE_LEN],
            out: Vec::with_capacity(MAX_WIRE_LEN + MAX_GARBAGE),
            next: 0,
            stats: SerialSimStats::default(),
        })
    }

    /// The performance played (ground truth for tests).
    pub fn performance(&self) -> &Performance {
        &self.performance
    }

    /// Index of the frame [`SerialSim::next_bytes`] produces next.
    pub fn next_index(&self) -> u64 {
        self.next
    }

    /// Counters so far.
    pub fn stats(&self) -> SerialSimStats {
        self.stats
    }

    /// The marker records of frame `index` as sent before faults (id = performance order;
    /// occluded markers carry position 0 and confidence 0, visible ones confidence 255).
    pub fn records_into(&mut self, index: u64, out: &mut [MarkerRecord]) {
        self.performance.sample_into(index, &mut self.samples);
        for (i, (r, s)) in out.iter_mut().zip(&self.samples).enumerate() {
            *r = MarkerRecord {
                // `new` checked the count against MAX_MARKERS (128), so `i` fits.
                id: i as u16,
                occluded: s.occluded,
                confidence: if s.occluded { 0 } else { 255 },
                position: if s.occluded {
                    [0.0; 3]
                } else {
                    s.position.to_array()
                },
            };
        }
    }

    /// Device timestamp of frame `index`, µs.
    pub fn timestamp_us(&self, index: u64) -> u64 {
        (index as f64 * 1e6 / self.performance.config().rate_hz).round() as u64
    }

    /// The bytes of the next frame as they go on the line, faults included. No allocation after
    /// [`SerialSim::new`].
    pub fn next_bytes(&mut self) -> &[u8] {
        let index = self.next;
        self.next += 1;
        let mut records = std::mem::take(&mut self.records);
        self.records_into(index, &mut records);
        let frame = FrameRepr {
            sequence: index as u32,
            timestamp_us: self.timestamp_us(index),
            markers: &records,
        };
        // The buffer holds MAX_WIRE_LEN and `new` checked the marker count, so this cannot fail.
        let n = frame.emit(&mut self.wire).unwrap_or(0);
        self.records = records;
        self.stats.frames += 1;
        self.out.clear();
        if self.faults.garbage > 0.0 && self.rng.next_f64() < self.faults.garbage {
            let len = 1 + (self.rng.next_u64() % MAX_GARBAGE as u64) as usize;
            for _ in 0..len {
                self.out.push(self.rng.next_u64() as u8);
            }
            self.stats.garbage_bytes += len as u64;
        }
        for &b in &self.wire[..n] {
            if self.faults.drop > 0.0 && self.rng.next_f64() < self.faults.drop {
                self.stats.dropped_bytes += 1;
            } else {
                self.out.push(b);
            }
        }
        &self.out
    }
}

/// Writes frames from `sim` to `out` at `rate_hz` until `stop` is set, `until` passes or
/// `frames` frames were produced. A write that times out (nobody draining a pty) counts the
/// frame as unsent and goes on; other write errors end the stream.
pub fn stream<W: Write>(
    sim: &mut SerialSim,
    out: &mut W,
    rate_hz: f64,
    until: Option<Instant>,
    frames: Option<u64>,
    stop: &AtomicBool,
) -> io::Result<SerialSimStats> {
    let mut start = Instant::now();
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut n: u32 = 0;
    loop {
        if stop.load(Ordering::Relaxed)
            || until.is_some_and(|u| Instant::now() >= u)
            || frames.is_some_and(|f| sim.next_index() >= f)
        {
            return Ok(sim.stats());
        }
        let due = start + period * n;
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        } else if now - due > Duration::from_secs(1) {
            // Far behind (suspended, stalled line): restart the schedule instead of bursting.
            start = now;
            n = 0;
        }
        n = n.wrapping_add(1);
        let bytes = sim.next_bytes();
        match out.write_all(bytes) {
            Ok(()) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
                ) =>
            {
                sim.stats.unsent += 1;
            }
            Err(e) => return Err(e),
        }
    }
}

/// Arguments of `facebridge-sim serial`.
#[derive(Debug, Clone, Args)]
#[command(
    about = "Act as a serial marker device streaming a simulated face",
    long_about = "Act as a serial marker device: stream the same ICT-FaceKit face performance as \
`facebridge-sim natnet` (same seed, same markers in the same order: serial marker id n is the \
n-th marker the NatNet simulator streams) as serial protocol v1 frames (COBS, 0x00-delimited, \
CRC-32C; docs/serial-protocol.md). Without --device it creates a pseudo-terminal and prints the \
path to open (e.g. `facebridge run --serial PATH`) on the first line of stdout. Optional seeded \
line faults: garbage bursts between frames and dropped bytes."
)]
pub struct SerialArgs {
    /// Write to this existing serial device instead of creating a pseudo-terminal.
    #[arg(long, value_name = "PATH", conflicts_with = "link")]
    pub device: Option<String>,
    /// Also make a symlink at PATH to the pseudo-terminal (a stable path for configs; replaced
    /// if it is a symlink, removed on exit).
    #[arg(long, value_name = "PATH")]
    pub link: Option<PathBuf>,
    /// Line rate in baud for --device (pseudo-terminals ignore it).
    #[arg(long, value_name = "N", default_value_t = 921_600)]
    pub baud: u32,
    /// Frame rate in Hz (a 33-marker frame is 553 bytes: 240 Hz needs 1.33 Mbaud on a real line).
    #[arg(long, value_name = "HZ", default_value_t = 240.0)]
    pub rate: f64,
    /// Seed of the performance and of the fault injection.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// Whose face performs: `rig` (the rig's own face) or `warp:SEED` (another person: the
    /// rig's face with width, height and depth changed by up to ±15 % and a few 1 cm bumps,
    /// seeded; expressions warped alike, the blendshape weights — the truth — unchanged).
    #[arg(long, value_name = "rig|warp:SEED", default_value = "rig")]
    pub performer: Performer,
    /// Add small rigid head rotations and translations.
    #[arg(long)]
    pub head_motion: bool,
    /// Gaussian marker noise, sigma per axis in millimetres.
    #[arg(long, value_name = "MM", default_value_t = 0.0)]
    pub noise_mm: f32,
    /// Fraction of frames each marker is occluded (0 – 0.25), in dropout runs of up to 0.2 s.
    #[arg(long, value_name = "FRACTION", default_value_t = 0.0)]
    pub occlusion: f32,
    /// Seconds after which the performance repeats.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub loop_seconds: f64,
    /// Hold a neutral face for the first S seconds (head motion, noise and occlusions go on),
    /// then fade the expressions in over 0.5 s: a take to calibrate the actor from.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    pub neutral_s: f64,
    /// Probability per frame of a burst of 1-32 random bytes before it.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub garbage: f64,
    /// Probability per byte of dropping it.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub drop: f64,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    pub frames: Option<u64>,
    /// Rig file whose feature points carry the markers [default: configs/rigs/ict.toml].
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Blendshape file (.fbbs) for the rig's mesh [default: assets/ict_facekit/expressions.fbbs].
    #[arg(long, value_name = "FILE")]
    pub blendshapes: Option<PathBuf>,
}

impl SerialArgs {
    /// The performance these arguments describe, and the faults.
    pub fn to_sim(&self) -> Result<SerialSim, SerialSimError> {
        if !(self.rate.is_finite() && self.rate > 0.0 && self.rate <= 10_000.0) {
            return Err(SerialSimError::Config {
                field: "--rate",
                expected: format!("a rate in (0, 10000] Hz, not {}", self.rate),
            });
        }
        if let Some(d) = self.duration {
            if !(d.is_finite() && d > 0.0) {
                return Err(SerialSimError::Config {
                    field: "--duration",
                    expected: format!("a positive number of seconds, not {d}"),
                });
            }
        }
        let config = PerformanceConfig {
            seed: self.seed,
            performer: self.performer,
            rate_hz: self.rate,
            head_motion: self.head_motion,
            noise_mm: self.noise_mm,
            occlusion: self.occlusion,
            loop_seconds: self.loop_seconds,
            neutral_s: self.neutral_s,
            ..PerformanceConfig::default()
        };
        let rig = self
            .rig
            .clone()
            .unwrap_or_else(crate::sim::performance::default_rig_path);
        let shapes = self
            .blendshapes
            .clone()
            .unwrap_or_else(crate::sim::performance::default_blendshapes_path);
        let performance =
            Performance::load(&rig, &shapes, config).map_err(SerialSimError::Performance)?;
        SerialSim::new(
            performance,
            Faults {
                garbage: self.garbage,
                drop: self.drop,
            },
        )
    }
}

/// Removes the `--link` symlink when the simulator ends (also on an error return).
struct LinkGuard(Option<PathBuf>);

impl Drop for LinkGuard {
    fn drop(&mut self) {
        if let Some(p) = &self.0 {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Runs `facebridge-sim serial` until `--duration`/`--frames` or Ctrl-C. Prints the device path
/// on stdout (first line) and a summary on stderr.
pub fn run(args: &SerialArgs) -> Result<SerialSimStats, SerialSimError> {
    let mut sim = args.to_sim()?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    // A second handler (in a test process) is harmless to refuse.
    let _ = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed));
    let io_err = |what: String| move |error| SerialSimError::Io { what, error };
    // Short write timeout: a frame the line cannot take within a period is dropped, not queued.
    let write_timeout = Duration::from_secs_f64((1.0 / args.rate).clamp(0.002, 0.1));
    let mut _link = LinkGuard(None);
    // Keep the pty slave open for the whole run: then the master never sees a hang-up while no
    // reader has the device open, and a reader can come and go.
    let _slave;
    let (mut port, path) = match &args.device {
        Some(path) => {
            let port = serialport::new(path.as_str(), args.baud)
                .timeout(write_timeout)
                .open_native()
                .map_err(|e| SerialSimError::Io {
                    what: format!("open serial device {path} at {} baud", args.baud),
                    error: e.into(),
                })?;
            _slave = None;
            (port, path.clone())
        }
        None => {
            let (mut master, slave) = TTYPort::pair().map_err(|e| SerialSimError::Io {
                what: "create a pseudo-terminal".into(),
                error: e.into(),
            })?;
            master
                .set_timeout(write_timeout)
                .map_err(|e| SerialSimError::Io {
                    what: "set the pseudo-terminal timeout".into(),
                    error: e.into(),
                })?;
            let name = slave.name().unwrap_or_default();
            _slave = Some(slave);
            let shown = if let Some(link) = &args.link {
                if link.is_symlink() {
                    std::fs::remove_file(link)
                        .map_err(io_err(format!("replace symlink {}", link.display())))?;
                }
                std::os::unix::fs::symlink(&name, link)
                    .map_err(io_err(format!("make symlink {} -> {name}", link.display())))?;
                _link = LinkGuard(Some(link.clone()));
                link.display().to_string()
            } else {
                name.clone()
            };
            (master, shown)
        }
    };
    println!("{path}");
    let _ = io::stdout().flush();
    eprintln!(
        "facebridge-sim: serial device on {path}, {} markers at {} Hz, seed {}, garbage {} drop {}",
        sim.performance().marker_count(),
        args.rate,
        args.seed,
        args.garbage,
        args.drop
    );
    let started = Instant::now();
    let until = args.duration.map(|d| started + Duration::from_secs_f64(d));
    let stats = stream(&mut sim, &mut port, args.rate, until, args.frames, &stop)
        .map_err(io_err(format!("write to {path}")))?;
    // Closing the device hangs the line up, and a hang-up discards what the reader has not read
    // yet (serialport reports POLLHUP before reading): give it a moment to take the last frames.
    std::thread::sleep(LINGER);
    eprintln!(
        "facebridge-sim: {} frames in {:.1} s ({} unsent, {} garbage bytes, {} dropped bytes)",
        stats.frames,
        started.elapsed().as_secs_f64(),
        stats.unsent,
        stats.garbage_bytes,
        stats.dropped_bytes
    );
    Ok(stats)
}
