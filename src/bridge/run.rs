//! Assembling a running bridge from a validated [`BridgeConfig`]: load the rigs, set up the
//! solver, decoder and sinks, and spawn the [`Pipeline`] on any [`PacketSource`].
//!
//! [`Bridge::start`] connects to the configured NatNet server; [`Bridge::start_with`] takes any
//! source and a function wrapping the solver (tests inject faults with it — e.g. a frame slowed
//! past its deadline — without a second code path).

use std::fmt;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use super::config::{BridgeConfig, FileOutput, TransportChoice};
use super::decoder::NatNetDecoder;
use super::serial::{self as serial_src, BridgeDecoder, SerialCounters, SerialSetupError};
use super::solver::{BridgeSolver, SetupError, SolverCounters};
use super::source::{NatNetSource, SourceCounters};
use crate::io::files::{FileCounters, FileSink, FileSinkError};
use crate::io::natnet::DriverConfig;
use crate::io::osc::{AvatarLayout, OscCounters, OscSink, OscSinkConfig};
use crate::io::serial::SerialReader;
use crate::natnet_client::{ClientConfig, Transport};
use crate::pipeline::{self, PacketSource, Pipeline, PipelineError, Sink, Solver, Stats};
use crate::rig::{ActorRig, Rig, RigError};
use crate::wire::osc::PackerConfig;

/// Why a bridge could not start. Names the file, destination or socket involved.
#[derive(Debug)]
pub enum StartError {
    /// A rig file could not be loaded.
    Rig(RigError),
    /// The two rigs do not fit together.
    Setup(SetupError),
    /// An OSC destination could not be set up.
    Osc(String),
    /// A file output could not be opened.
    File(FileSinkError),
    /// The NatNet sockets could not be opened.
    Socket(String),
    /// The pipeline refused to start.
    Pipeline(PipelineError),
    /// The serial id table or device (`run --serial`).
    Serial(SerialSetupError),
    /// The packet log of `run --record` could not be created (names the file).
    Log(String),
}

impl fmt::Display for StartError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StartError::Rig(e) => e.fmt(f),
            StartError::Setup(e) => e.fmt(f),
            StartError::Osc(e) => write!(f, "OSC: {e}"),
            StartError::File(e) => write!(f, "output {e}"),
            StartError::Socket(e) => write!(f, "NatNet: {e}"),
            StartError::Pipeline(e) => e.fmt(f),
            StartError::Serial(e) => e.fmt(f),
            StartError::Log(e) => write!(f, "packet log: {e}"),
        }
    }
}

impl std::error::Error for StartError {}

impl StartError {
    /// True for errors in what the user asked for (files, rigs, values) rather than the
    /// environment at run time.
    pub fn is_config(&self) -> bool {
        matches!(
            self,
            StartError::Rig(_)
                | StartError::Setup(_)
                | StartError::Serial(SerialSetupError::Ids(_))
        )
    }
}

/// Counters of the pieces around the pipeline.
#[derive(Debug, Default)]
pub struct BridgeCounters {
    pub solver: Arc<SolverCounters>,
    pub source: Option<Arc<SourceCounters>>,
    pub osc: Vec<Arc<OscCounters>>,
    pub files: Vec<Arc<FileCounters>>,
    /// The serial source's counters (`run --serial`).
    pub serial: Option<SerialCounters>,
}

impl fmt::Display for BridgeCounters {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let g = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
        write!(
            f,
            "gaps: {} filled feature points ({} lost) in {} frames, {} held head poses; \
             lids stopped at the avatar's closed eye in {} frames",
            g(&self.solver.held_points),
            g(&self.solver.lost_points),
            g(&self.solver.frames_with_gaps),
            g(&self.solver.pose_held),
            g(&self.solver.lid_stops)
        )?;
        if let Some(s) = &self.source {
            write!(
                f,
                "; natnet: {} connects, {} model defs, {} disconnects",
                g(&s.server_infos),
                g(&s.model_defs),
                g(&s.disconnects)
            )?;
        }
        if let Some(s) = &self.serial {
            write!(f, "; {s}")?;
        }
        for fc in &self.files {
            write!(
                f,
                "; file: {} written, {} dropped (queue full), {} errors",
                g(&fc.written),
                g(&fc.dropped),
                g(&fc.errors)
            )?;
        }
        Ok(())
    }
}

/// What a running bridge exposes besides the pipeline.
pub struct Bridge {
    /// The running pipeline (stats, stopper, events).
    pub pipeline: Pipeline,
    /// Counters of solver, source and sinks.
    pub counters: BridgeCounters,
    /// Feature-point names, in the order of the solved frames' points.
    pub fp_names: Vec<String>,
    /// Avatar mesh vertex ids of the solved frames' vertices.
    pub mask: Vec<u32>,
}

/// Pieces set up from the config before a source exists.
struct Parts {
    decoder: BridgeDecoder,
    /// The serial decoder's unmapped-marker counter, when the source is serial.
    serial_unmapped: Option<Arc<std::sync::atomic::AtomicU64>>,
    solver: BridgeSolver,
    sinks: Vec<Box<dyn Sink + Send>>,
    counters: BridgeCounters,
    fp_names: Vec<String>,
    mask: Vec<u32>,
}

/// The actor (a mesh rig or a calibrated actor rig without a mesh, [`ActorRig::load`]) and the
/// avatar of `config`; one load when both are the same mesh rig file.
pub fn load_rigs(config: &BridgeConfig) -> Result<(ActorRig, Rig), StartError> {
    if config.avatar == config.actor {
        let avatar = Rig::load(&config.avatar).map_err(StartError::Rig)?;
        return Ok((ActorRig::from_rig(&avatar), avatar));
    }
    let actor = ActorRig::load(&config.actor).map_err(StartError::Rig)?;
    let avatar = Rig::load(&config.avatar).map_err(StartError::Rig)?;
    Ok((actor, avatar))
}

/// Whether the bridge's one `mesh` destination deforms the frames itself, into its datagrams
/// ([`OscSinkConfig::deform`]), instead of the solver: on the live path, where the sinks run on
/// the solver thread right after each solve, so deforming there costs the frame nothing extra
/// and saves writing the vertices once and copying them again. Only when nothing else reads the vertices (one `mesh`
/// destination, not retimed; no OBJ output; not [`BridgeConfig::always_deform`]). With an
/// emitter thread (lossless replays, the bench's throughput phase) the solver deforms, so the
/// two threads share the work.
pub fn sink_deforms(config: &BridgeConfig, emitter_thread: bool) -> bool {
    let mesh =
        |d: &&crate::bridge::config::OscDestination| d.mode == crate::wire::osc::OscMode::Mesh;
    !emitter_thread
        && !config.always_deform
        && !config.files.iter().any(|f| matches!(f, FileOutput::Obj(_)))
        && config.osc.iter().filter(mesh).count() == 1
        && config.osc.iter().filter(mesh).all(|d| d.retime.is_none())
}

/// `pipeline` tells the sinks about a replay's lossless / fixed-clock mode (file sinks wait
/// instead of dropping; OSC `sent_unix_ns` from the log's clock).
fn parts(config: &BridgeConfig, pipeline: &pipeline::Config) -> Result<Parts, StartError> {
    let (actor, avatar) = load_rigs(config)?;
    // Points-only outputs (the renderer skins): no clustering, no LBS. mesh16 (its sink
    // blends the offsets from the feature points): the weights, but no LBS on the solver.
    let mut solver = match config.needs_deformer() {
        true => BridgeSolver::with_actor(&actor, &avatar, config.solver),
        false => BridgeSolver::points_only(&actor, &avatar, config.solver),
    }
    .map_err(StartError::Setup)?;
    solver.set_deform(config.needs_vertices());
    let (decoder, serial_unmapped) = match &config.serial {
        None => (
            BridgeDecoder::NatNet(NatNetDecoder::for_actor(
                &actor,
                config.natnet.decoder.clone(),
            )),
            None,
        ),
        Some(s) => {
            let d = serial_src::decoder(&actor, s).map_err(StartError::Serial)?;
            let unmapped = d.unmapped();
            (BridgeDecoder::Serial(d), Some(unmapped))
        }
    };
    let layout = solver.layout();
    let fp_names = solver.fp_names().to_vec();
    let mask = solver.mask().to_vec();
    let mut counters = BridgeCounters {
        solver: solver.counters(),
        ..BridgeCounters::default()
    };
    let mut sinks: Vec<Box<dyn Sink + Send>> = Vec::new();
    let avatar_layout = Arc::new(AvatarLayout {
        feature_points: fp_names.clone(),
        vertex_count: u32::try_from(avatar.mesh.positions.len()).unwrap_or(u32::MAX),
        mask: mask.clone(),
        rest: {
            let neutral = solver.avatar_neutral_mesh();
            mask.iter()
                .map(|&i| neutral.get(i as usize).copied().unwrap_or(glam::Vec3::ZERO))
                .collect()
        },
        fp_neutral: solver.avatar_neutral().to_vec(),
        offsets: Some(Arc::new(solver.moving_offsets())),
        jaw: solver.jaw(),
        lbs: Some(solver.deformer()),
    });
    // With an emitter thread (lossless replays, the bench's throughput phase) the solver
    // blends the mesh16 offsets and the emitter only quantises and sends them: blended in the
    // sink, the emitter did ~85 µs of a frame's work while the solver waited (docs/latency.md).
    // On the solver thread the sink's fused blend + quantisation is cheaper.
    let emitter_thread = pipeline.sink_thread.emitter_thread(pipeline.lossless);
    let blend_for = |d: &crate::bridge::config::OscDestination| {
        d.mode == crate::wire::osc::OscMode::Mesh16 && d.retime.is_none()
    };
    if emitter_thread && config.osc.iter().any(blend_for) {
        // Offsets over other displacements than the feature points' stay the sink's to blend.
        let _ = solver.set_offsets(avatar_layout.offsets.clone());
    }
    let deform_in_sink = sink_deforms(config, emitter_thread);
    if deform_in_sink {
        // The one `mesh` destination deforms each frame straight into its datagrams: the
        // solver skips the LBS.
        solver.set_deform(false);
    }
    for d in &config.osc {
        let mut c = OscSinkConfig::new(d.address, d.mode);
        c.clock = pipeline.clock;
        c.gso = config.osc_gso;
        c.retime = d.retime;
        c.deform = deform_in_sink && d.mode == crate::wire::osc::OscMode::Mesh;
        c.packer = PackerConfig {
            prefix: config.osc_prefix.clone(),
            max_datagram: config.osc_max_datagram,
            mode: d.mode,
            ..PackerConfig::default()
        };
        let sink = OscSink::new(c, avatar_layout.clone())
            .map_err(|e| StartError::Osc(format!("{} ({}): {e}", d.address, d.mode)))?;
        counters.osc.push(sink.counters());
        sinks.push(Box::new(sink));
    }
    for f in &config.files {
        let sink = match f {
            FileOutput::Obj(dir) => FileSink::obj(
                dir,
                solver.avatar_neutral_mesh(),
                &mask,
                &avatar.mesh.triangles,
                layout,
                config.file_queue,
            ),
            FileOutput::Jsonl(file) => FileSink::jsonl(file, &fp_names, layout, config.file_queue),
        }
        .map_err(StartError::File)?
        .lossless(pipeline.lossless);
        counters.files.push(sink.counters());
        sinks.push(Box::new(sink));
    }
    Ok(Parts {
        decoder,
        serial_unmapped,
        solver,
        sinks,
        counters,
        fp_names,
        mask,
    })
}

/// The pipeline settings a config implies.
pub fn pipeline_config(config: &BridgeConfig) -> pipeline::Config {
    pipeline::Config {
        deadline: config.deadline,
        stats_interval: config.stats_interval,
        realtime: config.realtime.map(pipeline::Realtime::fifo),
        // Only sources that can poll use it (live NatNet, recorded or not); serial and
        // replayed logs keep their order as they come.
        reorder_window: pipeline::LIVE_REORDER_WINDOW,
        ..pipeline::Config::default()
    }
}

/// The NatNet driver settings a config implies.
pub fn driver_config(config: &BridgeConfig) -> DriverConfig {
    let n = &config.natnet;
    let transport = match n.transport {
        TransportChoice::Multicast { group, data_port } => {
            Transport::Multicast { group, data_port }
        }
        TransportChoice::Unicast => Transport::Unicast,
    };
    let mut client = ClientConfig::new(n.server, transport);
    client.fallback_version = n.decoder.fallback_version;
    DriverConfig::new(client, n.local)
}

impl Bridge {
    /// Sets everything up and connects to the configured NatNet server, or opens the serial
    /// device when the config has one.
    pub fn start(config: &BridgeConfig) -> Result<Bridge, StartError> {
        if config.serial.is_some() {
            return Self::start_serial_with(config, pipeline_config(config), |s| s);
        }
        let p = parts(config, &pipeline_config(config))?;
        let source = NatNetSource::connect(driver_config(config))
            .map_err(|e| StartError::Socket(e.to_string()))?;
        let source_counters = source.counters();
        let mut b = Self::spawn(p, pipeline_config(config), source, |s| s)?;
        b.counters.source = Some(source_counters);
        Ok(b)
    }

    /// Sets everything up on `source`, with the solver wrapped by `wrap` and the pipeline
    /// settings `pipeline` (see [`pipeline_config`]).
    pub fn start_with<S, V, W>(
        config: &BridgeConfig,
        pipeline: pipeline::Config,
        source: S,
        wrap: W,
    ) -> Result<Bridge, StartError>
    where
        S: PacketSource + Send + 'static,
        V: Solver + Send + 'static,
        W: FnOnce(BridgeSolver) -> V,
    {
        Self::spawn(parts(config, &pipeline)?, pipeline, source, wrap)
    }

    /// [`Bridge::start_with`] with a live NatNet source from the config.
    pub fn start_natnet_with<V, W>(
        config: &BridgeConfig,
        pipeline: pipeline::Config,
        wrap: W,
    ) -> Result<Bridge, StartError>
    where
        V: Solver + Send + 'static,
        W: FnOnce(BridgeSolver) -> V,
    {
        let p = parts(config, &pipeline)?;
        let source = NatNetSource::connect(driver_config(config))
            .map_err(|e| StartError::Socket(e.to_string()))?;
        let source_counters = source.counters();
        let mut b = Self::spawn(p, pipeline, source, wrap)?;
        b.counters.source = Some(source_counters);
        Ok(b)
    }

    /// [`Bridge::start_with`] on the config's serial device (`[serial]`, `--serial`): opens it
    /// now (a missing device is an error naming it; later losses are retried by the reader).
    pub fn start_serial_with<V, W>(
        config: &BridgeConfig,
        pipeline: pipeline::Config,
        wrap: W,
    ) -> Result<Bridge, StartError>
    where
        V: Solver + Send + 'static,
        W: FnOnce(BridgeSolver) -> V,
    {
        Self::start_serial_source_with(config, pipeline, Ok, wrap)
    }

    /// [`Bridge::start_serial_with`] with the opened serial reader wrapped by `wrap_source`
    /// before the pipeline takes it — `run --serial --record` puts a
    /// [`crate::io::record::Recording`] around it. The device is opened first, so a missing
    /// device is reported before `wrap_source` runs (no empty log is left behind); the serial
    /// counters in [`BridgeCounters::serial`] are the reader's, whatever the wrapper.
    pub fn start_serial_source_with<S, F, V, W>(
        config: &BridgeConfig,
        pipeline: pipeline::Config,
        wrap_source: F,
        wrap: W,
    ) -> Result<Bridge, StartError>
    where
        S: PacketSource + Send + 'static,
        F: FnOnce(SerialReader) -> Result<S, StartError>,
        V: Solver + Send + 'static,
        W: FnOnce(BridgeSolver) -> V,
    {
        let Some(settings) = &config.serial else {
            return Err(StartError::Serial(SerialSetupError::Ids(
                "no serial device configured (serial.device / --serial)".into(),
            )));
        };
        let mut p = parts(config, &pipeline)?;
        let reader = serial_src::open(settings).map_err(StartError::Serial)?;
        let unmapped = p.serial_unmapped.take().unwrap_or_default();
        let link = reader.stats();
        let source = wrap_source(reader)?;
        let mut b = Self::spawn(p, pipeline, source, wrap)?;
        b.counters.serial = Some(SerialCounters { link, unmapped });
        Ok(b)
    }

    fn spawn<S, V, W>(
        p: Parts,
        pipeline: pipeline::Config,
        source: S,
        wrap: W,
    ) -> Result<Bridge, StartError>
    where
        S: PacketSource + Send + 'static,
        V: Solver + Send + 'static,
        W: FnOnce(BridgeSolver) -> V,
    {
        let pipeline = Pipeline::spawn(pipeline, source, p.decoder, wrap(p.solver), p.sinks)
            .map_err(StartError::Pipeline)?;
        Ok(Bridge {
            pipeline,
            counters: p.counters,
            fp_names: p.fp_names,
            mask: p.mask,
        })
    }

    /// Stops every thread and returns the final statistics.
    pub fn stop(self) -> Result<Stats, PipelineError> {
        self.pipeline.stop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The final counters line says how often the lids were stopped, beside the gaps.
    #[test]
    fn counters_line_names_the_lid_stops() {
        let c = BridgeCounters::default();
        c.solver.lid_stops.store(65, Ordering::Relaxed);
        c.solver.pose_held.store(2, Ordering::Relaxed);
        let s = c.to_string();
        assert!(s.contains("2 held head poses"), "{s}");
        assert!(
            s.contains("lids stopped at the avatar's closed eye in 65 frames"),
            "{s}"
        );
    }
}
