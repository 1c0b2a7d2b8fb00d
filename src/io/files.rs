//! File sinks: one OBJ mesh per frame (`--out obj:DIR`) or one JSON line per frame
//! (`--out jsonl:FILE`), so the bridge also works offline and tests can compare exact numbers.
//!
//! # Real-time contract
//! [`FileSink::emit`] runs on the pipeline's emitter thread and never touches the disk: it takes a
//! recycled frame buffer from a return ring, copies the solved frame into it (`copy_from_slice`,
//! no allocation) and pushes it onto a bounded SPSC ring (ringbuf, lock-free) to a dedicated
//! writer thread, which it unparks. When the writer falls behind and no buffer is free, the frame
//! is **not written and counted** ([`FileCounters::dropped`]) and `emit` returns a
//! [`SinkError`] of kind `WouldBlock`, so the pipeline counts it as a sink error too. Disk errors
//! on the writer thread are counted ([`FileCounters::errors`]), logged (first one and then every
//! 1000th) and surface as a `SinkError` on the next `emit` and on `finish`.
//!
//! Under a replay's lossless pipeline ([`FileSink::lossless`], never in a live run) `emit` waits
//! for the writer instead of dropping, so a deterministic replay writes every frame.
//!
//! # Formats
//! * **OBJ** (`frame_000123.obj` in the directory, numbered by the source frame number): the
//!   whole avatar mesh in metres, Y-up (the rig loader's frame), with the mask vertices at their
//!   deformed positions and every other vertex at its neutral position, then the triangles
//!   (1-based `f a b c`). Numbers are printed with Rust's shortest round-trip `f32` formatting, so
//!   reading a file back gives bit-identical values.
//! * **JSON lines**: one object per frame —
//!   `{"frame":N,"model_generation":G,"time":{"source_s":…,"mid_exposure_ticks":…,"transmit_ticks":…,"tick_hz":…,"recv_ns":…,"parsed_ns":…,"solve_start_ns":…,"solved_ns":…,"deformed_ns":…,"sent_ns":…},"head":{"valid":…,"rotation":[x,y,z,w],"translation":[x,y,z]},"points":{"ForeheadC":[x,y,z],…},"confidence":{"ForeheadC":c,…}}`
//!   with feature points in the solver's order, in metres in the avatar's neutral head frame,
//!   and each point's confidence in `[0, 1]` (1 measured, lower estimated for an occluded
//!   marker, 0 lost; [`crate::retarget::gaps`]);
//!   `*_ns` on the process clock ([`crate::pipeline::clock`]); a NaN or infinite number is
//!   written as `null`.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::{self, JoinHandle, Thread};
use std::time::Duration;

use glam::Vec3;
use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};

use crate::pipeline::{Sink, SinkError, SolvedFrame, SolvedLayout};

/// Frames a file sink can hold between the emitter and its writer thread.
pub const DEFAULT_QUEUE: usize = 64;

/// Counters of a file sink (atomics, readable from any thread).
#[derive(Debug, Default)]
pub struct FileCounters {
    /// Frames handed to the writer thread.
    pub queued: AtomicU64,
    /// Frames written to disk.
    pub written: AtomicU64,
    /// Frames not written because the queue was full (the writer fell behind).
    pub dropped: AtomicU64,
    /// Failed writes (file creation, write, flush).
    pub errors: AtomicU64,
}

/// Why a file sink could not be set up.
#[derive(Debug)]
pub struct FileSinkError {
    /// The file or directory.
    pub path: PathBuf,
    /// What failed.
    pub error: io::Error,
}

impl std::fmt::Display for FileSinkError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.error)
    }
}

impl std::error::Error for FileSinkError {}

/// Formats and writes one frame; runs on the writer thread (may allocate, may block).
trait FrameWriter: Send + 'static {
    fn write(&mut self, frame: &SolvedFrame) -> io::Result<()>;
    fn finish(&mut self) -> io::Result<()>;
}

/// Copies `src` into `dst` without allocating (equal layouts, checked by the caller).
fn copy_frame(dst: &mut SolvedFrame, src: &SolvedFrame) {
    dst.frame = src.frame;
    dst.model_generation = src.model_generation;
    dst.source_time = src.source_time;
    dst.recv_ns = src.recv_ns;
    dst.parsed_ns = src.parsed_ns;
    dst.solve_start_ns = src.solve_start_ns;
    dst.solved_ns = src.solved_ns;
    dst.deformed_ns = src.deformed_ns;
    dst.sent_ns = src.sent_ns;
    dst.head = src.head;
    dst.points.copy_from_slice(&src.points);
    for (d, c) in dst.confidence.iter_mut().zip(&src.confidence) {
        *d = *c;
    }
    dst.vertices.copy_from_slice(&src.vertices);
}

struct Shared {
    stop: AtomicBool,
    counters: Arc<FileCounters>,
}

/// A sink that hands frames to a writer thread (see module docs).
pub struct FileSink {
    full: HeapProd<SolvedFrame>,
    free: HeapCons<SolvedFrame>,
    shared: Arc<Shared>,
    writer: Option<JoinHandle<()>>,
    writer_thread: Thread,
    errors_seen: u64,
    layout: SolvedLayout,
    what: PathBuf,
    lossless: bool,
}

impl FileSink {
    fn spawn<W: FrameWriter>(
        what: PathBuf,
        layout: SolvedLayout,
        queue: usize,
        mut w: W,
    ) -> Result<FileSink, FileSinkError> {
        let queue = queue.max(1);
        let (full, mut full_rx) = HeapRb::<SolvedFrame>::new(queue).split();
        let (mut free_tx, free) = HeapRb::<SolvedFrame>::new(queue).split();
        for _ in 0..queue {
            let _ = free_tx.try_push(SolvedFrame::new(layout));
        }
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            counters: Arc::new(FileCounters::default()),
        });
        let sh = shared.clone();
        let name = what.display().to_string();
        let writer = thread::Builder::new()
            .name("facebridge-file".into())
            .spawn(move || {
                let c = &sh.counters;
                let fail = |e: io::Error| {
                    let n = c.errors.fetch_add(1, Ordering::AcqRel);
                    if n % 1000 == 0 {
                        tracing::error!("writing {name}: {e} ({} errors so far)", n + 1);
                    }
                };
                loop {
                    // Read the flag before draining: a frame pushed before `stop` was set is
                    // always seen by the drain that follows.
                    let stopping = sh.stop.load(Ordering::Acquire);
                    let mut any = false;
                    while let Some(f) = full_rx.try_pop() {
                        any = true;
                        match w.write(&f) {
                            Ok(()) => {
                                c.written.fetch_add(1, Ordering::AcqRel);
                            }
                            Err(e) => fail(e),
                        }
                        let _ = free_tx.try_push(f);
                    }
                    if stopping {
                        break;
                    }
                    if !any {
                        thread::park_timeout(Duration::from_millis(20));
                    }
                }
                if let Err(e) = w.finish() {
                    fail(e);
                }
            })
            .map_err(|error| FileSinkError {
                path: what.clone(),
                error,
            })?;
        Ok(FileSink {
            full,
            free,
            writer_thread: writer.thread().clone(),
            writer: Some(writer),
            shared,
            errors_seen: 0,
            layout,
            what,
            lossless: false,
        })
    }

    /// A sink writing `DIR/frame_NNNNNN.obj` per frame: the full avatar mesh (`neutral`, every
    /// vertex) with the `mask` vertices replaced by the frame's deformed ones, and `triangles`.
    /// Creates the directory if needed.
    pub fn obj(
        dir: &Path,
        neutral: &[Vec3],
        mask: &[u32],
        triangles: &[[u32; 3]],
        layout: SolvedLayout,
        queue: usize,
    ) -> Result<FileSink, FileSinkError> {
        let err = |error| FileSinkError {
            path: dir.to_path_buf(),
            error,
        };
        if mask.len() != layout.vertices || mask.iter().any(|&v| v as usize >= neutral.len()) {
            return Err(err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "the mask does not match the avatar mesh or the solver's layout",
            )));
        }
        std::fs::create_dir_all(dir).map_err(err)?;
        let w = ObjWriter {
            dir: dir.to_path_buf(),
            mesh: neutral.to_vec(),
            mask: mask.to_vec(),
            faces: render_faces(triangles),
            text: String::new(),
        };
        FileSink::spawn(dir.to_path_buf(), layout, queue, w)
    }

    /// A sink writing one JSON line per frame to `file` (created or truncated); `names` are the
    /// feature-point names in the solver's order.
    pub fn jsonl(
        file: &Path,
        names: &[String],
        layout: SolvedLayout,
        queue: usize,
    ) -> Result<FileSink, FileSinkError> {
        let err = |error| FileSinkError {
            path: file.to_path_buf(),
            error,
        };
        if names.len() != layout.points {
            return Err(err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "feature-point names do not match the solver's layout",
            )));
        }
        if let Some(parent) = file.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(err)?;
        }
        let out = BufWriter::new(File::create(file).map_err(err)?);
        let w = JsonlWriter {
            out,
            keys: names
                .iter()
                .map(|n| serde_json::to_string(n).unwrap_or_else(|_| "\"?\"".into()))
                .collect(),
            line: String::new(),
        };
        FileSink::spawn(file.to_path_buf(), layout, queue, w)
    }

    /// Lossless mode (a replay's lossless pipeline, never a live run): when no buffer is free,
    /// `emit` waits for the writer thread (yield, then 50 µs sleeps) instead of dropping the
    /// frame, so every frame is written. It still drops and counts if the writer thread ended.
    pub fn lossless(mut self, on: bool) -> FileSink {
        self.lossless = on;
        self
    }

    fn wait_for_buffer(&mut self) -> Option<SolvedFrame> {
        let mut spins = 0u32;
        loop {
            if let Some(b) = self.free.try_pop() {
                return Some(b);
            }
            if !self.lossless || self.writer.as_ref().is_none_or(|w| w.is_finished()) {
                return None;
            }
            self.writer_thread.unpark();
            spins += 1;
            if spins < 64 {
                thread::yield_now();
            } else {
                thread::sleep(Duration::from_micros(50));
            }
        }
    }

    /// The sink's counters.
    pub fn counters(&self) -> Arc<FileCounters> {
        self.shared.counters.clone()
    }

    /// The file or directory written to.
    pub fn path(&self) -> &Path {
        &self.what
    }

    fn new_errors(&mut self) -> u64 {
        let now = self.shared.counters.errors.load(Ordering::Acquire);
        let new = now - self.errors_seen;
        self.errors_seen = now;
        new
    }

    fn stop_writer(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(h) = self.writer.take() {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

impl Sink for FileSink {
    fn emit(&mut self, frame: &SolvedFrame) -> Result<(), SinkError> {
        let new_errors = self.new_errors();
        let c = &self.shared.counters;
        if frame.layout() != self.layout {
            c.errors.fetch_add(1, Ordering::AcqRel);
            self.errors_seen += 1;
            return Err(SinkError {
                kind: io::ErrorKind::InvalidInput,
                failures: 1,
            });
        }
        let buffer = self.wait_for_buffer();
        let c = &self.shared.counters;
        let queued = match buffer {
            Some(mut buf) => {
                copy_frame(&mut buf, frame);
                // Cannot fail: there are as many buffers as ring slots.
                let _ = self.full.try_push(buf);
                c.queued.fetch_add(1, Ordering::AcqRel);
                self.writer_thread.unpark();
                true
            }
            None => {
                c.dropped.fetch_add(1, Ordering::AcqRel);
                false
            }
        };
        if !queued {
            return Err(SinkError {
                kind: io::ErrorKind::WouldBlock,
                failures: 1 + u32::try_from(new_errors).unwrap_or(u32::MAX - 1),
            });
        }
        if new_errors > 0 {
            return Err(SinkError {
                kind: io::ErrorKind::Other,
                failures: u32::try_from(new_errors).unwrap_or(u32::MAX),
            });
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        self.stop_writer();
        match self.new_errors() {
            0 => Ok(()),
            n => Err(SinkError {
                kind: io::ErrorKind::Other,
                failures: u32::try_from(n).unwrap_or(u32::MAX),
            }),
        }
    }
}

impl Drop for FileSink {
    fn drop(&mut self) {
        self.stop_writer();
    }
}

fn render_faces(triangles: &[[u32; 3]]) -> String {
    let mut s = String::with_capacity(triangles.len() * 24);
    for t in triangles {
        let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s
}

/// The OBJ file name of a frame.
pub fn obj_file_name(frame: u32) -> String {
    format!("frame_{frame:06}.obj")
}

struct ObjWriter {
    dir: PathBuf,
    mesh: Vec<Vec3>,
    mask: Vec<u32>,
    faces: String,
    text: String,
}

impl FrameWriter for ObjWriter {
    fn write(&mut self, frame: &SolvedFrame) -> io::Result<()> {
        for (&v, p) in self.mask.iter().zip(&frame.vertices) {
            self.mesh[v as usize] = *p;
        }
        self.text.clear();
        let _ = writeln!(
            self.text,
            "# facebridge frame {} (metres, Y-up)",
            frame.frame
        );
        for p in &self.mesh {
            let _ = writeln!(self.text, "v {} {} {}", p.x, p.y, p.z);
        }
        let path = self.dir.join(obj_file_name(frame.frame));
        let mut f = File::create(&path)?;
        f.write_all(self.text.as_bytes())?;
        f.write_all(self.faces.as_bytes())?;
        Ok(())
    }

    fn finish(&mut self) -> io::Result<()> {
        Ok(())
    }
}

struct JsonlWriter {
    out: BufWriter<File>,
    keys: Vec<String>,
    line: String,
}

struct Num(f64);

impl std::fmt::Display for Num {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_finite() {
            write!(f, "{}", self.0)
        } else {
            f.write_str("null")
        }
    }
}

struct F(f32);

impl std::fmt::Display for F {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_finite() {
            write!(f, "{}", self.0)
        } else {
            f.write_str("null")
        }
    }
}

fn v3(s: &mut String, v: Vec3) {
    let _ = write!(s, "[{},{},{}]", F(v.x), F(v.y), F(v.z));
}

impl FrameWriter for JsonlWriter {
    fn write(&mut self, fr: &SolvedFrame) -> io::Result<()> {
        let s = &mut self.line;
        s.clear();
        let t = &fr.source_time;
        let _ = write!(
            s,
            "{{\"frame\":{},\"model_generation\":{},\"time\":{{\"source_s\":{},\"mid_exposure_ticks\":{},\
             \"transmit_ticks\":{},\"tick_hz\":{},\"recv_ns\":{},\"parsed_ns\":{},\"solve_start_ns\":{},\
             \"solved_ns\":{},\"deformed_ns\":{},\"sent_ns\":{}}},\"head\":{{\"valid\":{},\"rotation\":[{},{},{},{}],\
             \"translation\":",
            fr.frame,
            fr.model_generation,
            Num(t.timestamp_s),
            t.mid_exposure_ticks,
            t.transmit_ticks,
            t.tick_hz,
            fr.recv_ns,
            fr.parsed_ns,
            fr.solve_start_ns,
            fr.solved_ns,
            fr.deformed_ns,
            fr.sent_ns,
            fr.head.valid,
            F(fr.head.rotation.x),
            F(fr.head.rotation.y),
            F(fr.head.rotation.z),
            F(fr.head.rotation.w),
        );
        v3(s, fr.head.translation);
        s.push_str("},\"points\":{");
        for (i, (k, p)) in self.keys.iter().zip(&fr.points).enumerate() {
            if i > 0 {
                s.push(',');
            }
            s.push_str(k);
            s.push(':');
            v3(s, *p);
        }
        s.push_str("},\"confidence\":{");
        for (i, (k, c)) in self.keys.iter().zip(&fr.confidence).enumerate() {
            if i > 0 {
                s.push(',');
            }
            s.push_str(k);
            let _ = write!(s, ":{}", F(*c));
        }
        s.push_str("}}\n");
        self.out.write_all(s.as_bytes())
    }

    fn finish(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(n: u32, layout: SolvedLayout) -> SolvedFrame {
        let mut f = SolvedFrame::new(layout);
        f.frame = n;
        for (i, p) in f.points.iter_mut().enumerate() {
            *p = Vec3::new(i as f32 * 0.1, n as f32 / 3.0, -0.25);
        }
        for (i, p) in f.vertices.iter_mut().enumerate() {
            *p = Vec3::new(1.0 + i as f32, n as f32 * 0.001, 0.5);
        }
        if let Some(c) = f.confidence.get_mut(1) {
            *c = 0.25 * n as f32;
        }
        f
    }

    #[test]
    fn jsonl_round_trips_exact_numbers() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("sub/out.jsonl");
        let layout = SolvedLayout {
            points: 2,
            vertices: 1,
        };
        let names = vec!["A".to_string(), "B\"q".to_string()];
        let mut sink = FileSink::jsonl(&file, &names, layout, 4).unwrap();
        for n in 0..3 {
            let mut f = frame(n, layout);
            if n == 1 {
                f.points[0].x = f32::NAN;
            }
            // The queue holds 4: with the writer possibly slow, either queued or counted.
            match sink.emit(&f) {
                Ok(()) => {}
                Err(e) => assert_eq!(e.kind, io::ErrorKind::WouldBlock),
            }
        }
        sink.finish().unwrap();
        let c = sink.counters();
        let written = c.written.load(Ordering::Acquire);
        assert_eq!(written + c.dropped.load(Ordering::Acquire), 3);
        let text = std::fs::read_to_string(&file).unwrap();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len() as u64, written);
        for l in &lines {
            let n = l["frame"].as_u64().unwrap() as u32;
            let want = frame(n, layout);
            let b = &l["points"]["B\"q"];
            assert_eq!(b[1].as_f64().unwrap() as f32, want.points[1].y);
            if n == 1 {
                assert!(l["points"]["A"][0].is_null());
            } else {
                assert_eq!(l["points"]["A"][0].as_f64().unwrap() as f32, 0.0);
            }
            assert_eq!(l["head"]["rotation"][3].as_f64().unwrap(), 1.0);
            assert!(l["time"]["source_s"].is_null());
            assert_eq!(l["confidence"]["A"].as_f64().unwrap(), 1.0);
            assert_eq!(
                l["confidence"]["B\"q"].as_f64().unwrap() as f32,
                0.25 * n as f32
            );
        }
    }

    #[test]
    fn obj_writes_full_mesh_with_deformed_mask() {
        let dir = tempfile::tempdir().unwrap();
        let neutral = vec![Vec3::ZERO, Vec3::X, Vec3::Y];
        let layout = SolvedLayout {
            points: 1,
            vertices: 1,
        };
        let mut sink = FileSink::obj(dir.path(), &neutral, &[2], &[[0, 1, 2]], layout, 8).unwrap();
        sink.emit(&frame(7, layout)).unwrap();
        sink.finish().unwrap();
        let text = std::fs::read_to_string(dir.path().join("frame_000007.obj")).unwrap();
        let mesh = crate::rig::Mesh::parse_obj(&text).unwrap();
        assert_eq!(mesh.positions[0], Vec3::ZERO);
        assert_eq!(mesh.positions[1], Vec3::X);
        assert_eq!(mesh.positions[2], frame(7, layout).vertices[0]);
        assert_eq!(mesh.triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn full_queue_is_counted() {
        let dir = tempfile::tempdir().unwrap();
        let layout = SolvedLayout {
            points: 1,
            vertices: 0,
        };
        let names = vec!["A".to_string()];
        let mut sink = FileSink::jsonl(&dir.path().join("x.jsonl"), &names, layout, 1).unwrap();
        let mut errors = 0;
        for n in 0..200 {
            if sink.emit(&frame(n, layout)).is_err() {
                errors += 1;
            }
        }
        sink.finish().unwrap();
        let c = sink.counters();
        assert_eq!(c.dropped.load(Ordering::Acquire), errors);
        assert_eq!(
            c.written.load(Ordering::Acquire) + c.dropped.load(Ordering::Acquire),
            200
        );
    }

    #[test]
    fn bad_paths_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let blocker = dir.path().join("file");
        std::fs::write(&blocker, b"x").unwrap();
        let layout = SolvedLayout {
            points: 1,
            vertices: 0,
        };
        let e = FileSink::jsonl(&blocker.join("a.jsonl"), &["A".into()], layout, 4)
            .err()
            .unwrap();
        assert!(e.to_string().contains("file"), "{e}");
    }
}
