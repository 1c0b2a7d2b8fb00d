//! The bridge's per-frame work on one thread, without sockets or thread hand-offs: NatNet decode
//! (bridge decoder on a simulator frame), solve (ICT → ICT: stabilise, RBF, LBS over the face
//! mask) and OSC mesh encode, separately and together. `1 / decode+solve+encode` is the
//! single-core throughput bound that `facebridge bench`'s throughput phase approaches from
//! below (it adds the ring hand-offs and the UDP sends); docs/latency.md compares them.

use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use facebridge::bridge::{BridgeSolver, DecoderConfig, NatNetDecoder, SolverOptions};
use facebridge::io::osc::frame_data;
use facebridge::pipeline::{
    clock, FrameDecoder, MarkerFrame, PacketKind, Received, SolvedFrame, Solver,
};
use facebridge::rig::Rig;
use facebridge::sim::natnet::{ServerConfig, SimConfig};
use facebridge::wire::osc::{FramePacker, OscMode, PackerConfig};

fn rx(len: usize, kind: PacketKind) -> Received {
    Received {
        len,
        recv_ns: clock::now_ns(),
        kind,
    }
}

fn bench(c: &mut Criterion) {
    let rig_path = facebridge::bridge::config::shipped_rig("ict");
    let rig = Rig::load(&rig_path).expect("shipped ICT rig");
    let sim = SimConfig {
        rate_hz: 360.0,
        rig: Some(rig_path),
        ..SimConfig::default()
    };
    let performance = sim.load_performance().expect("ICT performance");
    let mut core = facebridge::sim::natnet::ServerCore::new(ServerConfig::default(), performance)
        .expect("simulator core");
    let mut decoder = NatNetDecoder::new(&rig, DecoderConfig::default());
    let mut mf = MarkerFrame::default();
    for control in [
        core.server_info_bytes().to_vec(),
        core.model_def_bytes().to_vec(),
    ] {
        decoder
            .decode(&control, &rx(control.len(), PacketKind::Command), &mut mf)
            .expect("control packets decode");
    }
    let mut buf = vec![0u8; 65_536];
    core.prepare_frame(100, 1, 1);
    let n = core.emit_frame(2, &mut buf).expect("frame emits");
    let packet = buf[..n].to_vec();
    let mut solver = BridgeSolver::new(&rig, &rig, SolverOptions::default()).expect("solver");
    let mut solved = SolvedFrame::new(solver.layout());
    let names: Vec<&str> = solver.fp_names().iter().map(String::as_str).collect();
    let mut packer = FramePacker::new(
        PackerConfig {
            mode: OscMode::Mesh,
            ..PackerConfig::default()
        },
        &names,
    )
    .expect("packer");
    let r = rx(packet.len(), PacketKind::Data);
    decoder.decode(&packet, &r, &mut mf).expect("frame decodes");
    solver.solve_into(&mf, &mut solved).expect("frame solves");

    let mut g = c.benchmark_group("frame_path");
    g.measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(30)
        .throughput(Throughput::Elements(1));
    g.bench_function("decode/natnet3.0_ict", |b| {
        b.iter(|| decoder.decode(std::hint::black_box(&packet), &r, &mut mf))
    });
    g.bench_function("solve/ict_to_ict", |b| {
        b.iter(|| solver.solve_into(std::hint::black_box(&mf), &mut solved))
    });
    let mut bytes = 0usize;
    g.bench_function("encode/osc_mesh_1472", |b| {
        b.iter(|| packer.pack_frame(&frame_data(&solved, 0), &mut |d| bytes += d.len()))
    });
    g.bench_function("decode+solve+encode/ict_mesh", |b| {
        b.iter(|| {
            let _ = decoder.decode(std::hint::black_box(&packet), &r, &mut mf);
            let _ = solver.solve_into(&mf, &mut solved);
            packer.pack_frame(&frame_data(&solved, 0), &mut |d| bytes += d.len())
        })
    });
    g.finish();
    std::hint::black_box(bytes);
}

criterion_group!(benches, bench);
criterion_main!(benches);
