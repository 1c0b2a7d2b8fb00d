//! Calibrating while bridging: `run --calibrate S`, `replay --calibrate S` and re-calibration on a
//! trigger.
//!
//! [`CalibratingSolver`] wraps a [`BridgeSolver`]. When asked to calibrate (at start, or later
//! through [`CalibrationHandle::request`]), it forwards the next S seconds of marker frames
//! (by their receive stamps, which are log time in a fixed-clock replay) to a calibrator thread.
//! That thread runs [`crate::calibrate::fit`] with the solver's actor as the template (its
//! labels, names and stable set), fits the new stabiliser and RBF there
//! ([`super::solver::ActorFitter`]), optionally saves the actor rig, and hands the fit back. The
//! solver takes it between two frames and swaps it in ([`BridgeSolver::install`]).
//!
//! * Before the first actor is known (`--calibrate` without `--actor`: the template is only a
//!   label map), frames are **withheld**: not bridged, counted as
//!   [`crate::pipeline::Stats::withheld`] and [`CalibrationCounters::withheld`]. During a
//!   re-calibration the old actor keeps bridging.
//! * A failed calibration (moving face, missing markers, too few frames) is reported as a
//!   [`CalibrationEvent::Failed`] naming the markers; a re-calibration that fails keeps the
//!   actor in use.
//!
//! # Real-time contract
//! The solver thread never blocks, locks or allocates for any of this: control requests and
//! fits arrive by `try_recv` on bounded crossbeam channels; frames leave by value (`MarkerFrame`
//! is `Copy`) with `try_send` into a bounded channel allocated at set-up (a full channel drops
//! the frame from the calibration, counted); the replaced fit goes back to the calibrator thread
//! to be freed there. The calibrator thread polls its channels (it never parks in `recv`), so
//! no send from the solver thread has a sleeping thread to wake, which would take the channel's
//! waker lock and make a system call. Pinned by `tests/calibrate_alloc.rs`.

use std::fmt;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{bounded, Receiver, Sender, TryRecvError};
use glam::Vec3;

use super::solver::{ActorFit, BridgeSolver, SolveError};
use crate::calibrate::{self, CalibrateOptions, CalibrationError, LabelledFrame};
use crate::pipeline::{MarkerFrame, SolvedFrame, SolvedLayout, Solver};
use crate::rig::ActorRig;

/// Frames the calibration channel holds (about 2 s at 240 Hz; 4 KiB each). The calibrator
/// thread drains it every millisecond or so, so it fills only if that thread is starved.
pub const FRAME_QUEUE: usize = 512;

/// How a calibrating bridge is set up.
#[derive(Debug, Clone)]
pub struct CalibrationSetup {
    /// Calibrate on the first this-many seconds of the stream before bridging (`None`: bridge
    /// with the actor at once; calibrate only on request).
    pub initial: Option<Duration>,
    /// Thresholds and the record's `source`; `utc` and `start_s` are filled in per calibration.
    pub options: CalibrateOptions,
    /// Save every successful calibration's actor rig here.
    pub out: Option<PathBuf>,
}

/// What the calibrator reports to the control side.
#[derive(Debug, Clone)]
pub enum CalibrationEvent {
    /// Collecting frames for `seconds` has begun (the performer should hold a neutral face).
    Started { seconds: f64 },
    /// A new actor was fitted and handed to the solver (it takes it at its next frame).
    Ready {
        /// The calibrated actor.
        actor: Box<ActorRig>,
        /// Where it was saved, or why saving failed.
        saved: Option<Result<PathBuf, String>>,
        /// Frames the solver could not queue for the calibration (channel full).
        dropped: u64,
    },
    /// The calibration failed; nothing changed (and nothing was saved).
    Failed {
        /// Why.
        error: String,
        /// True if it was the start-up calibration (no actor to bridge with yet).
        initial: bool,
    },
}

impl fmt::Display for CalibrationEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CalibrationEvent::Started { seconds } => {
                write!(f, "calibrating: hold a neutral face for {seconds:.1} s")
            }
            CalibrationEvent::Ready {
                actor,
                saved,
                dropped,
            } => {
                let c = actor.calibration.clone().unwrap_or_default();
                write!(
                    f,
                    "calibrated from {} frames ({:.2} s): head residual {:.2} mm RMS, largest marker spread {:.2} mm",
                    c.frames,
                    c.seconds,
                    c.head_rms * 1e3,
                    c.spread_max * 1e3
                )?;
                if *dropped > 0 {
                    write!(f, " ({dropped} frames could not be queued)")?;
                }
                match saved {
                    Some(Ok(p)) => write!(f, "; actor rig written to {}", p.display()),
                    Some(Err(e)) => write!(f, "; actor rig NOT written: {e}"),
                    None => Ok(()),
                }
            }
            CalibrationEvent::Failed { error, .. } => write!(f, "calibration failed: {error}"),
        }
    }
}

/// Counters of a calibrating solver (atomics; read from anywhere).
#[derive(Debug, Default)]
pub struct CalibrationCounters {
    /// Frames not bridged because no actor was calibrated yet.
    pub withheld: AtomicU64,
    /// Frames handed to the calibrator.
    pub collected: AtomicU64,
    /// Frames that could not be handed to it (channel full).
    pub dropped: AtomicU64,
    /// Calibrations requested (including the initial one).
    pub requested: AtomicU64,
    /// Fits swapped into the solver.
    pub installed: AtomicU64,
    /// Calibrations that failed.
    pub failed: AtomicU64,
}

/// A request from the control side.
#[derive(Debug, Clone, Copy)]
enum Control {
    Calibrate { length_ns: u64 },
}

/// Solver → calibrator. Frames travel by value (into the channel's slots, allocated at set-up):
/// boxing them would allocate per frame.
#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)]
enum ToCalibrator {
    /// A window of `seconds` begins.
    Start {
        seconds: f64,
    },
    Frame(MarkerFrame),
    /// The window is over; `start_s` after the stream's first frame.
    Done {
        start_s: f64,
        dropped: u64,
    },
    /// The solver's replaced fit, to be freed here.
    Old,
}

/// The control side of a calibrating solver.
pub struct CalibrationHandle {
    control: Sender<Control>,
    events: Receiver<CalibrationEvent>,
    counters: Arc<CalibrationCounters>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl fmt::Debug for CalibrationHandle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CalibrationHandle").finish_non_exhaustive()
    }
}

impl CalibrationHandle {
    /// Asks for a calibration over the next `seconds` of frames. `false` if a request is
    /// already queued (the solver has not seen it yet).
    pub fn request(&self, seconds: f64) -> bool {
        let length_ns = (seconds.max(0.0) * 1e9) as u64;
        self.counters.requested.fetch_add(1, Ordering::Relaxed);
        self.control
            .try_send(Control::Calibrate { length_ns })
            .is_ok()
    }

    /// What the calibrator reports (non-blocking: `try_recv`).
    pub fn events(&self) -> &Receiver<CalibrationEvent> {
        &self.events
    }

    /// The counters.
    pub fn counters(&self) -> Arc<CalibrationCounters> {
        self.counters.clone()
    }
}

impl Drop for CalibrationHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A frame the calibrating solver did not bridge, or the inner solver's error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibratingError {
    /// No actor yet: the frame belongs to the start-up calibration (withheld, not failed).
    Calibrating,
    /// The bridge solver's error.
    Solve(SolveError),
}

impl fmt::Display for CalibratingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CalibratingError::Calibrating => {
                write!(f, "calibrating the actor: frame not bridged")
            }
            CalibratingError::Solve(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for CalibratingError {}

enum Phase {
    Idle,
    /// Forwarding frames; the window started at `start_ns` (0: at the next frame).
    Collecting {
        start_ns: u64,
        length_ns: u64,
    },
}

/// The solver side (see the module documentation).
pub struct CalibratingSolver {
    inner: BridgeSolver,
    have_actor: bool,
    phase: Phase,
    first_ns: u64,
    dropped_in_window: u64,
    control: Receiver<Control>,
    to_calibrator: Sender<ToCalibrator>,
    fits: Receiver<ActorFit>,
    old: Sender<ActorFit>,
    counters: Arc<CalibrationCounters>,
}

impl fmt::Debug for CalibratingSolver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CalibratingSolver")
            .field("inner", &self.inner)
            .field("have_actor", &self.have_actor)
            .finish_non_exhaustive()
    }
}

/// Wraps `solver` for calibration; its actor is the template. With `setup.initial`, frames
/// are withheld until that first calibration succeeded.
pub fn calibrating(
    solver: BridgeSolver,
    setup: CalibrationSetup,
) -> (CalibratingSolver, CalibrationHandle) {
    let (control_tx, control_rx) = bounded(4);
    let (frames_tx, frames_rx) = bounded(FRAME_QUEUE);
    let (fits_tx, fits_rx) = bounded(2);
    let (old_tx, old_rx) = bounded(4);
    let (events_tx, events_rx) = bounded(64);
    let counters = Arc::new(CalibrationCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let template = solver.actor().clone();
    let fitter = solver.fitter();
    let initial = setup.initial.is_some();
    let worker = Calibrator {
        template,
        fitter,
        setup: setup.clone(),
        frames: frames_rx,
        fits: fits_tx,
        old: old_rx,
        events: events_tx,
        counters: counters.clone(),
        stop: stop.clone(),
        have_actor: !initial,
    };
    let thread = std::thread::Builder::new()
        .name("calibrator".into())
        .spawn(move || worker.run())
        .ok();
    let handle = CalibrationHandle {
        control: control_tx,
        events: events_rx,
        counters: counters.clone(),
        stop,
        thread,
    };
    if let Some(d) = setup.initial {
        handle.request(d.as_secs_f64());
    }
    let solver = CalibratingSolver {
        inner: solver,
        have_actor: !initial,
        phase: Phase::Idle,
        first_ns: 0,
        dropped_in_window: 0,
        control: control_rx,
        to_calibrator: frames_tx,
        fits: fits_rx,
        old: old_tx,
        counters,
    };
    (solver, handle)
}

impl CalibratingSolver {
    /// The wrapped solver.
    pub fn inner(&self) -> &BridgeSolver {
        &self.inner
    }
}

impl Solver for CalibratingSolver {
    type Error = CalibratingError;

    fn layout(&self) -> SolvedLayout {
        self.inner.layout()
    }

    fn offsets_len(&self) -> usize {
        self.inner.offsets_len()
    }

    fn solve_into(
        &mut self,
        input: &MarkerFrame,
        out: &mut SolvedFrame,
    ) -> Result<(), CalibratingError> {
        let c = &self.counters;
        if self.first_ns == 0 {
            self.first_ns = input.recv_ns.max(1);
        }
        // A new fit, between two frames.
        if let Ok(mut fit) = self.fits.try_recv() {
            if self.inner.install(&mut fit) {
                self.have_actor = true;
                c.installed.fetch_add(1, Ordering::Relaxed);
            }
            // The replaced fit is freed on the calibrator thread; if its queue were full it
            // would be freed here (never with the capacities above: one fit per window).
            let _ = self.old.try_send(fit);
            let _ = self.to_calibrator.try_send(ToCalibrator::Old);
        }
        if let Phase::Idle = self.phase {
            if let Ok(Control::Calibrate { length_ns }) = self.control.try_recv() {
                self.phase = Phase::Collecting {
                    start_ns: 0,
                    length_ns,
                };
                self.dropped_in_window = 0;
            }
        }
        if let Phase::Collecting {
            start_ns,
            length_ns,
        } = &mut self.phase
        {
            if *start_ns == 0 {
                *start_ns = input.recv_ns.max(1);
                let seconds = *length_ns as f64 / 1e9;
                let _ = self.to_calibrator.try_send(ToCalibrator::Start { seconds });
            }
            if input.recv_ns.saturating_sub(*start_ns) < *length_ns {
                match self.to_calibrator.try_send(ToCalibrator::Frame(*input)) {
                    Ok(()) => c.collected.fetch_add(1, Ordering::Relaxed),
                    Err(_) => {
                        self.dropped_in_window += 1;
                        c.dropped.fetch_add(1, Ordering::Relaxed)
                    }
                };
            } else {
                let done = ToCalibrator::Done {
                    start_s: start_ns.saturating_sub(self.first_ns) as f64 / 1e9,
                    dropped: self.dropped_in_window,
                };
                // If the queue is full, the window ends at a later frame instead.
                if self.to_calibrator.try_send(done).is_ok() {
                    self.phase = Phase::Idle;
                }
            }
        }
        if !self.have_actor {
            c.withheld.fetch_add(1, Ordering::Relaxed);
            return Err(CalibratingError::Calibrating);
        }
        self.inner
            .solve_into(input, out)
            .map_err(CalibratingError::Solve)
    }

    fn withheld(&self, error: &CalibratingError) -> bool {
        matches!(error, CalibratingError::Calibrating)
    }
}

/// The calibrator thread.
struct Calibrator {
    template: ActorRig,
    fitter: super::solver::ActorFitter,
    setup: CalibrationSetup,
    frames: Receiver<ToCalibrator>,
    fits: Sender<ActorFit>,
    old: Receiver<ActorFit>,
    events: Sender<CalibrationEvent>,
    counters: Arc<CalibrationCounters>,
    stop: Arc<AtomicBool>,
    have_actor: bool,
}

impl Calibrator {
    fn run(mut self) {
        let n = self.template.fp_count();
        let mut window: Vec<LabelledFrame> = Vec::new();
        while !self.stop.load(Ordering::Relaxed) {
            while self.old.try_recv().is_ok() {}
            match self.frames.try_recv() {
                Ok(ToCalibrator::Start { seconds }) => {
                    window.clear();
                    let _ = self.events.try_send(CalibrationEvent::Started { seconds });
                }
                Ok(ToCalibrator::Frame(f)) => window.push(labelled(&f, n)),
                Ok(ToCalibrator::Done { start_s, dropped }) => {
                    let frames = std::mem::take(&mut window);
                    self.finish(&frames, start_s, dropped);
                }
                Ok(ToCalibrator::Old) => {}
                Err(TryRecvError::Empty) => std::thread::sleep(Duration::from_millis(1)),
                Err(TryRecvError::Disconnected) => break,
            }
        }
    }

    fn finish(&mut self, frames: &[LabelledFrame], start_s: f64, dropped: u64) {
        let opts = CalibrateOptions {
            utc: calibrate::utc_now(),
            start_s,
            ..self.setup.options.clone()
        };
        let initial = !self.have_actor;
        let result = calibrate::fit(&self.template, frames, &opts)
            .map_err(|e: CalibrationError| e.to_string())
            .and_then(|actor| {
                self.fitter
                    .fit(&actor)
                    .map(|fit| (actor, fit))
                    .map_err(|e| e.to_string())
            });
        match result {
            Ok((mut actor, fit)) => {
                let saved = self.setup.out.as_ref().map(|p| {
                    actor.file = p.clone();
                    actor
                        .save(p)
                        .map(|()| p.clone())
                        .map_err(|e| format!("{}: {e}", p.display()))
                });
                if self.fits.try_send(fit).is_ok() {
                    self.have_actor = true;
                }
                let _ = self.events.try_send(CalibrationEvent::Ready {
                    actor: Box::new(actor),
                    saved,
                    dropped,
                });
            }
            Err(error) => {
                self.counters.failed.fetch_add(1, Ordering::Relaxed);
                let _ = self
                    .events
                    .try_send(CalibrationEvent::Failed { error, initial });
            }
        }
    }
}

/// A decoded marker frame as a [`LabelledFrame`]: positions in feature-point order (the
/// decoder's slots; NaN = not seen), time = its receive stamp. Also for callers that calibrate
/// outside the pipeline (`facebridge calibrate`).
pub fn labelled(f: &MarkerFrame, n: usize) -> LabelledFrame {
    let mut points = vec![Vec3::NAN; n];
    for m in f.markers() {
        let slot = usize::from(m.slot);
        let p = Vec3::from_array(m.position);
        if m.valid && slot < n && p.is_finite() {
            points[slot] = p;
        }
    }
    LabelledFrame {
        time_s: f.recv_ns as f64 / 1e9,
        points,
    }
}
