//! `facebridge preview`: pictures of what the bridge makes — the deformed avatar rendered to PNG
//! by the software rasteriser in [`crate::render`].
//!
//! * **Source.** A packet log (`facebridge preview LOG ...`) is played through the bridge's own
//!   replay path ([`super::replay::replay_with`]) with `replay --fixed-clock --speed max`
//!   semantics: every decoded frame is solved, in order, stamped with log time, so two previews
//!   of one log write the same bytes. Without a LOG the same connection flags as `run` and
//!   `record` (`--server ...`, `--serial ...`) read a live source.
//! * **What.** One frame (`--frame N`, the source's frame number, or `--at S`, the first frame
//!   at least S seconds after the first solved frame), a contact sheet (`--sheet N`: N frames
//!   evenly spaced over the take in a grid, each labelled with its frame number and time) or an
//!   animated PNG (`--animate N`: N frames evenly spaced, played back at the take's speed).
//!   For a live source, `--sheet`/`--animate` cover `--duration` seconds from the first frame.
//! * **How.** `--size WxH` of one face panel, `--view`, `--projection`, `--shading`;
//!   `--markers` adds a panel beside each face with the actor's markers brought back to its
//!   neutral head frame (orange; grey: the actor's neutral face, lines from neutral to now).
//!
//! Frames are taken on the solver thread by [`Capture`], a [`Solver`] around the bridge's that
//! copies the chosen frames into buffers allocated at set-up (no allocation, no lock per frame)
//! and hands them over a bounded channel; rendering happens on the main thread afterwards.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use crossbeam_channel::{bounded, Receiver, Sender};
use glam::Vec3;

use super::replay::{replay_with, ReplayArgs};
use super::run::{install_signal_handler, interrupted, RunArgs};
use super::{CliError, Globals};
use crate::bridge::run::pipeline_config;
use crate::bridge::{Bridge, BridgeConfig, BridgeSolver};
use crate::pipeline::{MarkerFrame, SolvedFrame, Solver};
use crate::render::{
    draw_text, png, text_width, Camera, Image, Projection, RenderOptions, Renderer, Rgb, Shading,
    View, GLYPH_H,
};
use crate::rig::Rig;

/// Largest `--sheet`.
pub const MAX_SHEET: u32 = 100;
/// Largest `--animate`.
pub const MAX_ANIMATE: u32 = 600;
/// Smallest and largest panel side of `--size`.
pub const MIN_SIDE: u32 = 16;
pub const MAX_SIDE: u32 = 4096;

/// `--view`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ViewArg {
    /// Straight at the face.
    Front,
    /// Three-quarter view from the subject's left.
    Left,
    /// Three-quarter view from the subject's right.
    Right,
}

/// `--projection`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ProjectionArg {
    Orthographic,
    Perspective,
}

/// `--shading`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ShadingArg {
    /// Gouraud: vertex normals, interpolated light.
    Smooth,
    /// One light value per triangle.
    Flat,
}

/// Raw flags of `facebridge preview`.
#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("what").required(true).multiple(false)
    .args(["frame", "at", "sheet", "animate"])))]
pub struct PreviewArgs {
    /// A packet log to render from (as `facebridge replay --fixed-clock --speed max` plays it);
    /// without it, the live source of the connection flags (as `facebridge run`).
    #[arg(value_name = "LOG")]
    pub log: Option<PathBuf>,

    /// The PNG file to write (an animated PNG with --animate).
    #[arg(long, short = 'o', value_name = "FILE.png")]
    pub output: PathBuf,

    /// Render the frame with this frame number (NatNet frame number; serial frame counter).
    #[arg(long, value_name = "N")]
    pub frame: Option<u32>,

    /// Render the first frame at least this many seconds after the first solved frame.
    #[arg(long, value_name = "SECONDS")]
    pub at: Option<f64>,

    /// A contact sheet of N frames evenly spaced over the take (1-100), labelled with frame
    /// number and time.
    #[arg(long, value_name = "N")]
    pub sheet: Option<u32>,

    /// Columns of the contact sheet (default: about square).
    #[arg(long, value_name = "C")]
    pub columns: Option<u32>,

    /// An animated PNG of N frames evenly spaced over the take (2-600), looping, at the take's
    /// speed.
    #[arg(long, value_name = "N")]
    pub animate: Option<u32>,

    /// Size of one face panel, WIDTHxHEIGHT pixels (16-4096 each; default 640x640 for a frame,
    /// 256x256 per sheet cell, 320x320 for an animation).
    #[arg(long, value_name = "WxH")]
    pub size: Option<String>,

    /// Also draw the actor's markers in a panel beside each face (in the actor's neutral head
    /// frame, over its neutral feature points).
    #[arg(long)]
    pub markers: bool,

    /// Camera direction.
    #[arg(long, value_name = "VIEW", default_value = "left")]
    pub view: ViewArg,

    /// Camera projection.
    #[arg(long, value_name = "KIND", default_value = "perspective")]
    pub projection: ProjectionArg,

    /// Shading.
    #[arg(long, value_name = "KIND", default_value = "smooth")]
    pub shading: ShadingArg,

    /// Draw triangles seen from behind in dark red instead of lighting them: a fold (a triangle
    /// the deformation turned over) shows as a red patch in the skin. The inside of the mouth
    /// seen through parted lips is seen from behind too.
    #[arg(long)]
    pub back_faces: bool,

    /// Which packets of a log holding both NatNet and serial packets to use (as replay).
    #[arg(long, value_name = "CHANNEL", requires = "log")]
    pub channel: Option<super::replay::ChannelArg>,

    #[command(flatten)]
    pub bridge: RunArgs,
}

/// What to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Selection {
    /// The frame with this number.
    Frame(u32),
    /// The first frame at or after this time (ns after the first solved frame).
    At(u64),
    /// A sheet of `count` frames in `columns` columns.
    Sheet { count: u32, columns: u32 },
    /// An animation of `count` frames.
    Animate { count: u32 },
}

impl Selection {
    /// How many frames are captured.
    pub fn count(&self) -> usize {
        match *self {
            Selection::Frame(_) | Selection::At(_) => 1,
            Selection::Sheet { count, .. } | Selection::Animate { count } => count as usize,
        }
    }
}

/// Where the frames come from.
#[derive(Debug, Clone)]
pub enum PreviewSource {
    Log(Box<super::replay::ReplayConfig>),
    Live(Box<BridgeConfig>),
}

/// Validated `facebridge preview` settings.
#[derive(Debug, Clone)]
pub struct PreviewConfig {
    pub source: PreviewSource,
    pub selection: Selection,
    pub output: PathBuf,
    /// One face panel.
    pub width: u32,
    pub height: u32,
    pub markers: bool,
    pub view: View,
    pub projection: Projection,
    pub shading: Shading,
    /// `--back-faces`: the colour of triangles seen from behind.
    pub back_face: Option<Rgb>,
}

impl PreviewConfig {
    fn bridge(&self) -> &BridgeConfig {
        match &self.source {
            PreviewSource::Log(r) => &r.bridge,
            PreviewSource::Live(b) => b,
        }
    }
}

/// Parses `--size WxH`.
pub fn parse_size(s: &str) -> Result<(u32, u32), CliError> {
    let bad = || {
        CliError::usage(format!(
            "--size {s}: expected WIDTHxHEIGHT in pixels, each {MIN_SIDE} to {MAX_SIDE} (e.g. 640x480)"
        ))
    };
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if !(MIN_SIDE..=MAX_SIDE).contains(&w) || !(MIN_SIDE..=MAX_SIDE).contains(&h) {
        return Err(bad());
    }
    Ok((w, h))
}

impl PreviewArgs {
    /// Checks the flags; every error names the flag and what was expected.
    pub fn into_config(self) -> Result<PreviewConfig, CliError> {
        let ext_ok = self
            .output
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("png"));
        if !ext_ok {
            return Err(CliError::usage(format!(
                "--output {}: expected a .png file (--animate writes an animated PNG)",
                self.output.display()
            )));
        }
        let selection = if let Some(n) = self.frame {
            Selection::Frame(n)
        } else if let Some(s) = self.at {
            if !(s.is_finite() && s >= 0.0) {
                return Err(CliError::usage(format!(
                    "--at {s}: expected seconds (>= 0) after the first solved frame"
                )));
            }
            Selection::At((s * 1e9).round() as u64)
        } else if let Some(n) = self.sheet {
            if !(1..=MAX_SHEET).contains(&n) {
                return Err(CliError::usage(format!(
                    "--sheet {n}: expected 1 to {MAX_SHEET} frames"
                )));
            }
            let columns = match self.columns {
                Some(c) if (1..=n).contains(&c) => c,
                Some(c) => {
                    return Err(CliError::usage(format!(
                        "--columns {c}: expected 1 to {n} (the --sheet count)"
                    )))
                }
                None => (1..=n).find(|c| c * c >= n).unwrap_or(n),
            };
            Selection::Sheet { count: n, columns }
        } else if let Some(n) = self.animate {
            if !(2..=MAX_ANIMATE).contains(&n) {
                return Err(CliError::usage(format!(
                    "--animate {n}: expected 2 to {MAX_ANIMATE} frames"
                )));
            }
            Selection::Animate { count: n }
        } else {
            return Err(CliError::usage(
                "expected one of --frame N, --at SECONDS, --sheet N, --animate N",
            ));
        };
        if let (Some(c), false) = (self.columns, matches!(selection, Selection::Sheet { .. })) {
            return Err(CliError::usage(format!(
                "--columns {c}: only with --sheet N"
            )));
        }
        let (width, height) = match &self.size {
            Some(s) => parse_size(s)?,
            None => match selection {
                Selection::Frame(_) | Selection::At(_) => (640, 640),
                Selection::Sheet { .. } => (256, 256),
                Selection::Animate { .. } => (320, 320),
            },
        };
        if self.bridge.record.is_some() {
            return Err(CliError::usage(
                "--record: only for `facebridge run` (preview renders frames; record with run or record)",
            ));
        }
        if let Some(bad) = self.bridge.out.iter().find(|o| {
            Path::new(o)
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("png"))
        }) {
            return Err(CliError::usage(format!(
                "--out {bad}: --out adds the bridge's file outputs (obj:DIR, jsonl:FILE); the picture goes to --output FILE.png"
            )));
        }
        let spans_take = matches!(
            selection,
            Selection::Sheet { .. } | Selection::Animate { .. }
        );
        let source = match self.log {
            Some(log) => {
                if self.bridge.duration.is_some() {
                    return Err(CliError::usage(
                        "--duration: a preview of a log covers the whole take (--duration is for a live source)",
                    ));
                }
                let replay = ReplayArgs {
                    log,
                    speed: "max".into(),
                    looped: false,
                    from: None,
                    to: None,
                    fixed_clock: true,
                    log_command_port: crate::io::record::LOG_COMMAND_PORT,
                    log_data_port: crate::io::record::LOG_DATA_PORT,
                    channel: self.channel,
                    bridge: self.bridge,
                };
                let mut replay = replay.into_config()?;
                // The capture renders the deformed mask, whatever the outputs.
                replay.bridge.always_deform = true;
                PreviewSource::Log(Box::new(replay))
            }
            None => {
                if spans_take && self.bridge.duration.is_none() {
                    return Err(CliError::usage(format!(
                        "--{}: a live source needs --duration SECONDS (the span the frames are spread over)",
                        if self.sheet.is_some() { "sheet" } else { "animate" }
                    )));
                }
                let mut bridge = self.bridge.into_config()?;
                bridge.always_deform = true;
                PreviewSource::Live(Box::new(bridge))
            }
        };
        Ok(PreviewConfig {
            source,
            selection,
            output: self.output,
            width,
            height,
            markers: self.markers,
            view: match self.view {
                ViewArg::Front => View::Front,
                ViewArg::Left => View::Left,
                ViewArg::Right => View::Right,
            },
            projection: match self.projection {
                ProjectionArg::Orthographic => Projection::Orthographic,
                ProjectionArg::Perspective => Projection::Perspective,
            },
            shading: match self.shading {
                ShadingArg::Smooth => Shading::Smooth,
                ShadingArg::Flat => Shading::Flat,
            },
            back_face: self.back_faces.then_some(BACK_FACE),
        })
    }
}

/// One captured frame.
#[derive(Debug, Clone)]
pub struct Captured {
    /// Position in the selection (sheet cell, animation frame).
    pub slot: usize,
    /// The source's frame number.
    pub frame: u32,
    /// Nanoseconds after the first solved frame.
    pub t_ns: u64,
    /// Deformed mask vertices (the solved frame's `vertices`).
    pub vertices: Vec<Vec3>,
    /// The actor's markers per feature point in its neutral head frame; NaN when not seen.
    pub markers: Vec<Vec3>,
}

/// Where a sheet or animation ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpanEnd {
    /// At this `recv_ns` (a log's last packet under the fixed clock).
    At(u64),
    /// This many ns after the first solved frame (a live source's `--duration`).
    After(u64),
}

/// What the capture saw (readable while it runs).
#[derive(Debug, Default)]
pub struct CaptureState {
    /// Frames captured so far.
    pub captured: AtomicU64,
    /// Frames solved.
    pub solved: AtomicU64,
    /// Lowest and highest frame number solved (`u64::MAX`/0 before the first).
    pub first_frame: AtomicU64,
    pub last_frame: AtomicU64,
    /// ns from the first to the latest solved frame.
    pub last_t_ns: AtomicU64,
    /// The avatar vertex ids of [`Captured::vertices`] (the solver's mask: the face mask and
    /// what follows it), set once when the solver is wrapped.
    pub mask: std::sync::OnceLock<Vec<u32>>,
}

/// A [`Solver`] around the bridge's that copies the selected frames out (see module docs).
pub struct Capture<S> {
    inner: S,
    selection: Selection,
    end: SpanEnd,
    /// Times (recv_ns) at which the next frames are due; filled at the first frame.
    targets: Vec<u64>,
    next: usize,
    start_ns: Option<u64>,
    pool: Vec<Captured>,
    tx: Sender<Captured>,
    state: Arc<CaptureState>,
}

impl CaptureState {
    fn new() -> CaptureState {
        CaptureState {
            first_frame: AtomicU64::new(u64::MAX),
            ..CaptureState::default()
        }
    }
}

/// The channel end and counters a [`Capture`] reports to.
pub fn capture_channel(
    selection: Selection,
) -> (Sender<Captured>, Receiver<Captured>, Arc<CaptureState>) {
    let (tx, rx) = bounded(selection.count());
    (tx, rx, Arc::new(CaptureState::new()))
}

impl<S: Solver> Capture<S> {
    /// Wraps `inner`; buffers for every selected frame are allocated here (set-up). `tx` must
    /// have room for the selection's count (see [`capture_channel`]).
    pub fn new(
        inner: S,
        selection: Selection,
        end: SpanEnd,
        tx: Sender<Captured>,
        state: Arc<CaptureState>,
    ) -> Capture<S> {
        let n = selection.count();
        let layout = inner.layout();
        let pool = (0..n)
            .rev()
            .map(|slot| Captured {
                slot,
                frame: 0,
                t_ns: 0,
                vertices: vec![Vec3::ZERO; layout.vertices],
                markers: vec![Vec3::NAN; layout.points],
            })
            .collect();
        Capture {
            inner,
            selection,
            end,
            targets: Vec::with_capacity(n),
            next: 0,
            start_ns: None,
            pool,
            tx,
            state,
        }
    }

    fn take(&mut self, input: &MarkerFrame, out: &SolvedFrame, t_ns: u64) {
        let Some(mut c) = self.pool.pop() else { return };
        c.frame = out.frame;
        c.t_ns = t_ns;
        c.vertices.copy_from_slice(&out.vertices);
        c.markers.fill(Vec3::NAN);
        let inverse = out.head.rotation.inverse();
        for m in input.markers() {
            let slot = usize::from(m.slot);
            let p = Vec3::from_array(m.position);
            if m.valid && slot < c.markers.len() && p.is_finite() {
                c.markers[slot] = inverse * (p - out.head.translation);
            }
        }
        // Capacity is the selection's count and at most that many are sent: never full.
        let _ = self.tx.try_send(c);
        self.state.captured.fetch_add(1, Ordering::Relaxed);
    }
}

impl<S: Solver> Solver for Capture<S> {
    type Error = S::Error;

    fn layout(&self) -> crate::pipeline::SolvedLayout {
        self.inner.layout()
    }

    fn offsets_len(&self) -> usize {
        self.inner.offsets_len()
    }

    fn solve_into(&mut self, input: &MarkerFrame, out: &mut SolvedFrame) -> Result<(), S::Error> {
        self.inner.solve_into(input, out)?;
        let start = *self.start_ns.get_or_insert(out.recv_ns);
        let t = out.recv_ns.saturating_sub(start);
        let s = &self.state;
        s.solved.fetch_add(1, Ordering::Relaxed);
        s.first_frame
            .fetch_min(u64::from(out.frame), Ordering::Relaxed);
        s.last_frame
            .fetch_max(u64::from(out.frame), Ordering::Relaxed);
        s.last_t_ns.store(t, Ordering::Relaxed);
        match self.selection {
            Selection::Frame(n) => {
                if out.frame == n && self.next == 0 {
                    self.next = 1;
                    self.take(input, out, t);
                }
            }
            Selection::At(at) => {
                if t >= at && self.next == 0 {
                    self.next = 1;
                    self.take(input, out, t);
                }
            }
            Selection::Sheet { count, .. } | Selection::Animate { count } => {
                if self.targets.is_empty() {
                    let span = match self.end {
                        SpanEnd::At(end) => end.saturating_sub(start),
                        SpanEnd::After(span) => span,
                    };
                    let n = u128::from(count);
                    for k in 0..n {
                        // Within the reserved capacity: no allocation.
                        self.targets.push(start + (u128::from(span) * k / n) as u64);
                    }
                }
                while self.next < self.targets.len() && out.recv_ns >= self.targets[self.next] {
                    self.next += 1;
                    self.take(input, out, t);
                }
            }
        }
        Ok(())
    }
}

/// The avatar (and actor) as the renderer needs them, and the cameras, set up once.
pub struct Scene {
    neutral: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    mask: Vec<u32>,
    camera: Camera,
    options: RenderOptions,
    /// `--markers`: the actor's neutral feature points and the camera framing them.
    actor: Option<(Vec<Vec3>, Camera)>,
    width: u32,
    height: u32,
}

/// Colours of the marker panel.
const MARKER: Rgb = [255, 150, 40];
/// `--back-faces`.
const BACK_FACE: Rgb = [150, 24, 24];
const NEUTRAL: Rgb = [120, 126, 134];
const LABEL: Rgb = [235, 235, 235];
const GAP: Rgb = [20, 22, 26];

impl Scene {
    /// Loads what the config's rigs give; names the rig file when it cannot.
    pub fn new(config: &PreviewConfig) -> Result<Scene, CliError> {
        let bridge = config.bridge();
        let avatar = Rig::load(&bridge.avatar).map_err(|e| CliError::usage(e.to_string()))?;
        // Framed on the feature points (brows to chin, temple to temple) with room around
        // them: the face fills the picture, the scalp and neck are cut.
        let face = avatar.fp_positions();
        let (w, h) = (config.width, config.height);
        let camera = Camera::framing(
            &face,
            &avatar.mesh.positions,
            config.view,
            config.projection,
            w,
            h,
            0.3,
        )
        .map_err(|e| CliError::usage(format!("avatar rig {}: {e}", bridge.avatar.display())))?;
        let actor = if config.markers {
            let actor = Rig::load(&bridge.actor).map_err(|e| CliError::usage(e.to_string()))?;
            let fps = actor.fp_positions();
            let cam = Camera::framing(
                &fps,
                &fps,
                View::Front,
                Projection::Orthographic,
                w,
                h,
                0.12,
            )
            .map_err(|e| CliError::usage(format!("actor rig {}: {e}", bridge.actor.display())))?;
            Some((fps, cam))
        } else {
            None
        };
        Ok(Scene {
            neutral: avatar.mesh.positions,
            triangles: avatar.mesh.triangles,
            // Replaced by the solver's (the mask and its followers) once it is set up.
            mask: avatar.mask,
            camera,
            options: RenderOptions {
                shading: config.shading,
                back_face: config.back_face,
                ..RenderOptions::default()
            },
            actor,
            width: w,
            height: h,
        })
    }

    /// Width of one cell (face panel, plus the marker panel with `--markers`).
    pub fn cell_width(&self) -> u32 {
        if self.actor.is_some() {
            self.width * 2
        } else {
            self.width
        }
    }

    /// Renders one captured frame into a cell image with its label.
    pub fn render(&self, renderer: &mut Renderer, positions: &mut [Vec3], c: &Captured) -> Image {
        positions.copy_from_slice(&self.neutral);
        for (&v, &p) in self.mask.iter().zip(&c.vertices) {
            positions[v as usize] = p;
        }
        let mut face = Image::new(self.width, self.height, self.options.background);
        renderer.render_into(
            &self.camera,
            positions,
            &self.triangles,
            &self.options,
            &mut face,
        );
        let mut cell = Image::new(self.cell_width(), self.height, self.options.background);
        cell.blit(&face, 0, 0);
        if let Some((neutral, cam)) = &self.actor {
            let mut panel = Image::new(self.width, self.height, [28, 31, 36]);
            let r = i64::from((self.width.min(self.height) / 110).max(1));
            let px = |p: Vec3| {
                cam.project(p)
                    .map(|(x, y, _)| (x.round() as i64, y.round() as i64))
            };
            for (n, m) in neutral.iter().zip(&c.markers) {
                if let (Some(a), Some(b)) = (px(*n), px(*m)) {
                    panel.line(a.0, a.1, b.0, b.1, NEUTRAL);
                }
            }
            for n in neutral {
                if let Some((x, y)) = px(*n) {
                    panel.fill_disc(x, y, r, NEUTRAL);
                }
            }
            for m in &c.markers {
                if let Some((x, y)) = px(*m) {
                    panel.fill_disc(x, y, r + 1, MARKER);
                }
            }
            cell.blit(&panel, i64::from(self.width), 0);
        }
        let scale = if self.height >= 400 {
            3
        } else if self.height >= 160 {
            2
        } else {
            1
        };
        let label = format!("#{}  {:.2} S", c.frame, c.t_ns as f64 / 1e9);
        let pad = i64::from(scale * 3);
        let y = i64::from(self.height) - i64::from(GLYPH_H * scale) - pad;
        let _ = text_width(&label, scale);
        draw_text(&mut cell, pad, y, scale, &label, LABEL);
        cell
    }
}

/// The frames laid out as the selection asks, encoded.
pub fn compose(
    scene: &Scene,
    selection: Selection,
    frames: &[Captured],
) -> Result<Vec<u8>, CliError> {
    let mut renderer = Renderer::new();
    let mut positions = scene.neutral.clone();
    let cells: Vec<Image> = frames
        .iter()
        .map(|c| scene.render(&mut renderer, &mut positions, c))
        .collect();
    let encoded = match selection {
        Selection::Frame(_) | Selection::At(_) => png::encode_png(&cells[0]),
        Selection::Sheet { columns, .. } => {
            let n = cells.len() as u32;
            let cols = columns.min(n).max(1);
            let rows = n.div_ceil(cols);
            let gap = 2;
            let (cw, ch) = (scene.cell_width(), scene.height);
            let mut sheet = Image::new(
                cols * cw + (cols - 1) * gap,
                rows * ch + (rows - 1) * gap,
                GAP,
            );
            for (i, cell) in cells.iter().enumerate() {
                let (col, row) = (i as u32 % cols, i as u32 / cols);
                sheet.blit(
                    cell,
                    i64::from(col * (cw + gap)),
                    i64::from(row * (ch + gap)),
                );
            }
            png::encode_png(&sheet)
        }
        Selection::Animate { .. } => {
            // Shown for the time between captured frames (the take's own speed).
            let span = frames.last().map_or(0, |l| l.t_ns) - frames.first().map_or(0, |f| f.t_ns);
            let steps = (frames.len().max(2) - 1) as u64;
            let ms = (span / steps / 1_000_000).clamp(1, u64::from(u16::MAX));
            png::encode_apng(&cells, ms as u16, 1000)
        }
    };
    encoded.map_err(|e| CliError::runtime(e.to_string()))
}

/// What a preview did.
#[derive(Debug)]
pub struct PreviewSummary {
    /// The captured frames (in selection order).
    pub frames: Vec<(u32, u64)>,
    /// Frames solved.
    pub solved: u64,
    /// Bytes written.
    pub bytes: usize,
}

/// Why nothing (or not everything) was captured, for the error message.
fn missing(config: &PreviewConfig, state: &CaptureState) -> String {
    let solved = state.solved.load(Ordering::Relaxed);
    if solved == 0 {
        return "no frame was solved (no face in the source, or no head pose)".into();
    }
    let (a, b) = (
        state.first_frame.load(Ordering::Relaxed),
        state.last_frame.load(Ordering::Relaxed),
    );
    let t = state.last_t_ns.load(Ordering::Relaxed) as f64 / 1e9;
    match config.selection {
        Selection::Frame(n) => format!("--frame {n}: the solved frames were numbered {a} to {b}"),
        Selection::At(at) => format!(
            "--at {}: the take ends {t:.3} s after its first solved frame",
            at as f64 / 1e9
        ),
        _ => format!("{solved} frames solved ({a} to {b}, {t:.3} s)"),
    }
}

/// Renders the preview: captures the frames from the source, renders, writes `output`.
pub fn preview(config: &PreviewConfig, quiet: bool) -> Result<PreviewSummary, CliError> {
    let mut scene = Scene::new(config)?;
    let selection = config.selection;
    let want = selection.count() as u64;
    let (tx, rx, state) = capture_channel(selection);
    let done = || state.captured.load(Ordering::Relaxed) >= want;
    let solved = match &config.source {
        PreviewSource::Log(replay) => {
            let summary = replay_with(replay, quiet, &done, |s, log| {
                let _ = state.mask.set(s.inner().mask().to_vec());
                Capture::new(
                    s,
                    selection,
                    SpanEnd::At(log.duration_ns()),
                    tx,
                    state.clone(),
                )
            })?;
            if let Some(d) = summary.damaged {
                tracing::warn!("{d}");
            }
            summary.stats.emitted
        }
        PreviewSource::Live(bridge) => {
            let end = SpanEnd::After(bridge.duration.map_or(0, |d| d.as_nanos() as u64));
            let wrap = |s: BridgeSolver| {
                let _ = state.mask.set(s.mask().to_vec());
                Capture::new(s, selection, end, tx, state.clone())
            };
            let pipeline = pipeline_config(bridge);
            let started = if bridge.serial.is_some() {
                Bridge::start_serial_with(bridge, pipeline, wrap)
            } else {
                Bridge::start_natnet_with(bridge, pipeline, wrap)
            };
            let b = started.map_err(CliError::from)?;
            install_signal_handler();
            // The span plus time to connect; a single frame waits until it comes or Ctrl-C.
            let limit = bridge.duration.map(|d| d + Duration::from_secs(10));
            let started = Instant::now();
            while !done()
                && !interrupted()
                && !b.pipeline.is_finished()
                && limit.is_none_or(|l| started.elapsed() < l)
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            let stats = b.stop().map_err(|e| CliError::runtime(e.to_string()))?;
            stats.emitted
        }
    };
    let mut frames: Vec<Captured> = rx.try_iter().collect();
    frames.sort_by_key(|c| c.slot);
    if frames.is_empty() {
        return Err(CliError::runtime(format!(
            "nothing to render: {}",
            missing(config, &state)
        )));
    }
    if (frames.len() as u64) < want {
        tracing::warn!(
            "{} of {want} frames captured: {}",
            frames.len(),
            missing(config, &state)
        );
    }
    if let Some(mask) = state.mask.get() {
        scene.mask.clone_from(mask);
    }
    let bytes = compose(&scene, selection, &frames)?;
    std::fs::write(&config.output, &bytes)
        .map_err(|e| CliError::runtime(format!("{}: {e}", config.output.display())))?;
    Ok(PreviewSummary {
        frames: frames.iter().map(|c| (c.frame, c.t_ns)).collect(),
        solved,
        bytes: bytes.len(),
    })
}

/// Runs `facebridge preview`.
pub fn run(config: PreviewConfig, globals: Globals) -> Result<(), CliError> {
    install_signal_handler();
    let s = preview(&config, globals.verbosity < 0)?;
    let what = match s.frames.as_slice() {
        [(f, t)] => format!("frame {f} ({:.3} s)", *t as f64 / 1e9),
        many => format!(
            "{} frames ({} to {})",
            many.len(),
            many.first().map_or(0, |f| f.0),
            many.last().map_or(0, |f| f.0)
        ),
    };
    println!(
        "wrote {} ({} bytes): {what}; {} frames solved",
        config.output.display(),
        s.bytes,
        s.solved
    );
    Ok(())
}
