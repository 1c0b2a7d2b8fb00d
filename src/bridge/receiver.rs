//! A local OSC receiver for the demo and the end-to-end tests: decodes the bridge's OSC
//! (docs/osc.md) with **rosc** — an independent decoder, not our encoder's mirror — reassembles
//! mesh frames from their chunks and checks that each frame is complete and in order.
//!
//! Not on the bridge's real-time path (it stands in for a renderer), so it allocates freely.
//! It binds to a loopback address given by the caller and stops by itself when asked (its
//! receive wait is bounded).

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use glam::Vec3;
use rosc::{OscPacket, OscType};

/// One frame as the receiver reassembled it.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedFrame {
    /// Source frame number.
    pub frame: u32,
    /// Avatar feature points (`P/points`).
    pub points: Vec<Vec3>,
    /// Deformed mask vertices (`P/mesh` chunks), empty in points mode.
    pub vertices: Vec<Vec3>,
    /// Bridge receive → send time carried in `P/frame` (ns).
    pub bridge_latency_ns: u64,
}

/// Receiver counters.
#[derive(Debug, Default)]
pub struct ReceiverCounters {
    /// Datagrams received.
    pub datagrams: AtomicU64,
    /// Datagrams rosc could not decode, or messages with unexpected arguments.
    pub bad: AtomicU64,
    /// Frames complete (every vertex chunk and the end message, or points in points mode).
    pub complete: AtomicU64,
    /// Frames started (`P/frame`) but not completed before the next one began.
    pub incomplete: AtomicU64,
    /// Complete frames whose number was not above the previous complete one.
    pub out_of_order: AtomicU64,
    /// Mesh descriptions received (`P/desc/end`).
    pub descriptions: AtomicU64,
}

/// Receive buffer requested (Linux caps it at `net.core.rmem_max`).
pub const RECV_BUFFER: usize = 8 * 1024 * 1024;

struct Partial {
    frame: u32,
    expect_vertices: usize,
    covered: usize,
    points: Option<Vec<Vec3>>,
    vertices: Vec<Vec3>,
    latency: u64,
}

/// A running receiver.
pub struct OscReceiver {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    counters: Arc<ReceiverCounters>,
    frames: Arc<Mutex<BTreeMap<u32, ReceivedFrame>>>,
    order: Arc<Mutex<Vec<u32>>>,
    thread: Option<JoinHandle<()>>,
}

fn blob_vec3(b: &[u8]) -> Vec<Vec3> {
    b.chunks_exact(12)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            Vec3::new(f(0), f(4), f(8))
        })
        .collect()
}

fn int(a: Option<&OscType>) -> Option<i32> {
    match a {
        Some(OscType::Int(i)) => Some(*i),
        _ => None,
    }
}

fn long(a: Option<&OscType>) -> Option<i64> {
    match a {
        Some(OscType::Long(i)) => Some(*i),
        _ => None,
    }
}

struct State {
    prefix: String,
    mesh: bool,
    keep: bool,
    partial: Option<Partial>,
    last_complete: Option<u32>,
    counters: Arc<ReceiverCounters>,
    frames: Arc<Mutex<BTreeMap<u32, ReceivedFrame>>>,
    order: Arc<Mutex<Vec<u32>>>,
}

impl State {
    fn complete(&mut self, p: Partial) {
        let c = &self.counters;
        c.complete.fetch_add(1, Ordering::Relaxed);
        if self.last_complete.is_some_and(|l| p.frame <= l) {
            c.out_of_order.fetch_add(1, Ordering::Relaxed);
        }
        self.last_complete = Some(p.frame);
        if let Ok(mut o) = self.order.lock() {
            o.push(p.frame);
        }
        if self.keep {
            if let Ok(mut f) = self.frames.lock() {
                f.insert(
                    p.frame,
                    ReceivedFrame {
                        frame: p.frame,
                        points: p.points.unwrap_or_default(),
                        vertices: p.vertices,
                        bridge_latency_ns: p.latency,
                    },
                );
            }
        }
    }

    fn message(&mut self, addr: &str, args: &[OscType]) -> Option<()> {
        let rest = addr.strip_prefix(self.prefix.as_str())?;
        match rest {
            "/frame" => {
                if self.partial.take().is_some() {
                    self.counters.incomplete.fetch_add(1, Ordering::Relaxed);
                }
                let frame = int(args.first())? as u32;
                let recv = long(args.get(6))?;
                let sent = long(args.get(10))?;
                let n = int(args.last())?;
                self.partial = Some(Partial {
                    frame,
                    expect_vertices: usize::try_from(n).ok()?,
                    covered: 0,
                    points: None,
                    vertices: vec![Vec3::NAN; usize::try_from(n).ok()?],
                    latency: u64::try_from(sent - recv).unwrap_or(0),
                });
            }
            "/points" => {
                let frame = int(args.first())? as u32;
                let n = usize::try_from(int(args.get(1))?).ok()?;
                let Some(OscType::Blob(b)) = args.get(2) else {
                    return None;
                };
                let pts = blob_vec3(b);
                if pts.len() != n {
                    return None;
                }
                let mut p = self.partial.take()?;
                if p.frame != frame {
                    self.counters.incomplete.fetch_add(1, Ordering::Relaxed);
                    return Some(());
                }
                p.points = Some(pts);
                if self.mesh {
                    self.partial = Some(p);
                } else {
                    self.complete(p);
                }
            }
            "/mesh" => {
                let frame = int(args.first())? as u32;
                let off = usize::try_from(int(args.get(1))?).ok()?;
                let n = usize::try_from(int(args.get(2))?).ok()?;
                let Some(OscType::Blob(b)) = args.get(3) else {
                    return None;
                };
                let v = blob_vec3(b);
                let p = self.partial.as_mut()?;
                if p.frame != frame || v.len() != n {
                    return None;
                }
                p.vertices.get_mut(off..off + n)?.copy_from_slice(&v);
                p.covered += n;
            }
            "/mesh/end" => {
                let frame = int(args.first())? as u32;
                let total = usize::try_from(int(args.get(1))?).ok()?;
                let p = self.partial.take()?;
                if p.frame == frame
                    && total == p.expect_vertices
                    && p.covered == total
                    && p.points.is_some()
                {
                    self.complete(p);
                } else {
                    self.counters.incomplete.fetch_add(1, Ordering::Relaxed);
                }
            }
            "/desc/end" => {
                self.counters.descriptions.fetch_add(1, Ordering::Relaxed);
            }
            _ => {}
        }
        Some(())
    }

    fn packet(&mut self, p: &OscPacket) {
        match p {
            OscPacket::Message(m) => {
                if self.message(&m.addr, &m.args).is_none() {
                    self.counters.bad.fetch_add(1, Ordering::Relaxed);
                }
            }
            OscPacket::Bundle(b) => {
                for c in &b.content {
                    self.packet(c);
                }
            }
        }
    }
}

impl OscReceiver {
    /// Binds `bind` (use `127.0.0.1:0`) and starts receiving. `mesh`: the destination's mode is
    /// `mesh` (frames complete at `P/mesh/end`) rather than `points`. `keep`: store every
    /// complete frame for [`OscReceiver::frames`] (tests).
    pub fn spawn(
        bind: SocketAddr,
        prefix: &str,
        mesh: bool,
        keep: bool,
    ) -> std::io::Result<OscReceiver> {
        // A mesh frame is ~80 datagrams (113 KB for ICT's 9409 mask vertices): ask for a
        // receive buffer of many frames so a busy machine's scheduling gaps do not drop chunks.
        let s = socket2::Socket::new(
            socket2::Domain::for_address(bind),
            socket2::Type::DGRAM,
            Some(socket2::Protocol::UDP),
        )?;
        let _ = s.set_recv_buffer_size(RECV_BUFFER);
        s.bind(&bind.into())?;
        let socket: UdpSocket = s.into();
        socket.set_read_timeout(Some(Duration::from_millis(50)))?;
        let addr = socket.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(ReceiverCounters::default());
        let frames = Arc::new(Mutex::new(BTreeMap::new()));
        let order = Arc::new(Mutex::new(Vec::new()));
        let mut state = State {
            prefix: prefix.to_string(),
            mesh,
            keep,
            partial: None,
            last_complete: None,
            counters: counters.clone(),
            frames: frames.clone(),
            order: order.clone(),
        };
        let st = stop.clone();
        let thread = std::thread::Builder::new()
            .name("facebridge-osc-rx".into())
            .spawn(move || {
                let mut buf = vec![0u8; 65_536];
                while !st.load(Ordering::Relaxed) {
                    let Ok(n) = socket.recv(&mut buf) else {
                        continue;
                    };
                    state.counters.datagrams.fetch_add(1, Ordering::Relaxed);
                    match rosc::decoder::decode_udp(&buf[..n]) {
                        Ok((_, p)) => state.packet(&p),
                        Err(_) => {
                            state.counters.bad.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            })?;
        Ok(OscReceiver {
            addr,
            stop,
            counters,
            frames,
            order,
            thread: Some(thread),
        })
    }

    /// The address to send to.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The counters.
    pub fn counters(&self) -> Arc<ReceiverCounters> {
        self.counters.clone()
    }

    /// Stops the thread and returns the complete frames kept (frame number → frame) and the
    /// order in which complete frames arrived.
    pub fn stop(mut self) -> (BTreeMap<u32, ReceivedFrame>, Vec<u32>) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let f = std::mem::take(&mut *self.frames.lock().unwrap_or_else(|e| e.into_inner()));
        let o = std::mem::take(&mut *self.order.lock().unwrap_or_else(|e| e.into_inner()));
        (f, o)
    }
}

impl Drop for OscReceiver {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
