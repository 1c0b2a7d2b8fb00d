//! `facebridge bench` end to end (debug build, loopback, bounded): the library call completes,
//! its JSON has every field with sane values, the SVG is written and well-formed, and bad
//! flags exit with 2 before anything runs.

use std::process::Command;
use std::time::Duration;

use facebridge::bench::{run, BenchConfig};
use facebridge::wire::osc::OscMode;
use serde_json::Value;

/// Checks that every element of `svg` is closed in order (a small well-formedness check: the
/// writer escapes text, so `<` only starts tags).
fn assert_well_formed(svg: &str) {
    assert!(svg.starts_with("<?xml"), "no XML declaration");
    let mut stack: Vec<String> = Vec::new();
    let mut rest = svg;
    while let Some(start) = rest.find('<') {
        let end = rest[start..].find('>').expect("unterminated tag") + start;
        let tag = &rest[start + 1..end];
        rest = &rest[end + 1..];
        if tag.starts_with('?') || tag.starts_with('!') {
            continue;
        }
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(
                stack.pop().as_deref(),
                Some(name.trim()),
                "mismatched </{name}>"
            );
        } else if !tag.ends_with('/') {
            let name = tag.split_whitespace().next().unwrap_or("");
            stack.push(name.to_owned());
        }
    }
    assert!(stack.is_empty(), "unclosed elements: {stack:?}");
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{} is not a number: {x}", path.join(".")))
}

fn assert_percentiles(v: &Value, what: &str) {
    let get = |k: &str| {
        v[k].as_f64()
            .unwrap_or_else(|| panic!("{what}.{k} missing: {v}"))
    };
    assert!(get("count") > 0.0, "{what}: no frames");
    let (p50, p90, p99, p999, max) = (
        get("p50_us"),
        get("p90_us"),
        get("p99_us"),
        get("p999_us"),
        get("max_us"),
    );
    assert!(p50 > 0.0, "{what}: p50 {p50}");
    assert!(
        p50 <= p90 && p90 <= p99 && p99 <= p999 && p999 <= max,
        "{what}: percentiles out of order: {v}"
    );
    // Sane on loopback, even in a debug build on a loaded machine.
    assert!(max < 5_000_000.0, "{what}: max {max} µs");
}

#[test]
fn bench_completes_with_every_figure() {
    let config = BenchConfig {
        duration: Duration::from_secs(2),
        warmup: Duration::from_millis(500),
        rate_hz: 120.0,
        mode: OscMode::Mesh,
        load: 1,
        throughput: Some(Duration::from_secs(1)),
        keep_awake: true,
        ..BenchConfig::new()
    };
    let mut lines = Vec::new();
    let report = run(&config, &mut |l| lines.push(l.to_owned())).expect("bench runs");
    assert!(lines.iter().any(|l| l.contains("null relay")));
    // `--keep-awake`: one SCHED_IDLE spinner per CPU for every phase, said and reported.
    let cores = std::thread::available_parallelism().unwrap().get();
    assert!(
        lines.iter().any(|l| l.contains("SCHED_IDLE spinners")),
        "{lines:?}"
    );
    assert_eq!(report.run.keep_awake, Some(cores));
    assert!(report.text().contains(&format!(
        "CPUs kept awake (--keep-awake) in every phase: {cores}"
    )));
    let json: Value = serde_json::to_value(&report).unwrap();

    assert!(num(&json, &["machine", "cores"]) >= 1.0);
    assert!(!json["machine"]["cpu_model"].as_str().unwrap().is_empty());
    assert!(!json["machine"]["kernel"].as_str().unwrap().is_empty());
    assert!(json["run"]["rig"].as_str().unwrap().ends_with("ict.toml"));
    assert_eq!(json["run"]["mode"], "mesh");
    assert_eq!(num(&json, &["run", "rate_hz"]), 120.0);
    assert_eq!(num(&json, &["run", "load_threads"]), 1.0);
    assert!(num(&json, &["run", "vertices"]) > 1000.0);
    assert_eq!(num(&json, &["run", "feature_points"]), 33.0);
    assert!(json["run"]["realtime_requested"].is_null());
    assert_eq!(json["run"]["realtime_in_effect"], false);

    for phase in ["null_relay", "bridge"] {
        let p = &json[phase];
        assert!(num(p, &["frames_sent"]) > 0.0, "{phase}");
        assert!(num(p, &["frames_received"]) > 0.0, "{phase}");
        assert!(num(p, &["fps"]) > 0.0, "{phase}");
        assert!(
            p["drops"].is_u64() && p["deadline_misses"].is_u64(),
            "{phase}"
        );
        assert_percentiles(&p["end_to_end"], &format!("{phase}.end_to_end"));
        assert_eq!(p["scheduling"], "normal (not requested)", "{phase}");
        assert_eq!(p["realtime"], false, "{phase}");
        assert_percentiles(&p["internal"], &format!("{phase}.internal"));
        let roles = thread_roles(&p["threads"]);
        for role in ["reader", "solver", "receiver", "simulator"] {
            assert!(
                roles.contains(&role),
                "{phase}: no CPU for {role}: {roles:?}"
            );
        }
        // Live phases run the sinks on the solver thread by default: no emitter thread.
        assert!(!roles.contains(&"emitter"), "{phase}: {roles:?}");
        for t in p["threads"].as_array().unwrap() {
            assert!(num(t, &["cpu_us_per_frame"]) >= 0.0);
        }
        // At least most of what was sent arrived complete, or was counted by the pipeline as
        // superseded or late: a loaded machine (and, in mesh mode, the floor's 82 datagrams a
        // frame in a debug build) leaves the threads unscheduled, which is counted, never
        // silent.
        let counted = num(p, &["pipeline", "superseded"]) + num(p, &["pipeline", "late"]);
        assert!(
            num(p, &["frames_received"]) + counted >= 0.8 * num(p, &["frames_sent"]),
            "{phase}: {p}"
        );
    }
    let stages = json["bridge"]["stages"].as_array().unwrap();
    let names: Vec<&str> = stages.iter().map(|s| s["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "network in",
            "decode",
            "solve",
            "deform",
            "to sinks",
            "osc out"
        ]
    );
    for s in stages {
        let l = &s["latency"];
        assert!(num(l, &["count"]) > 0.0);
        let v: Vec<f64> = ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"]
            .iter()
            .map(|k| num(l, &[k]))
            .collect();
        assert!(v.windows(2).all(|w| w[0] <= w[1]), "{s}");
        assert!(num(s, &["ratio_to_floor", "p99"]) > 0.0);
    }
    for ratio in ["end_to_end_ratio", "internal_ratio"] {
        for k in ["p50", "p90", "p99", "p999", "max"] {
            assert!(num(&json, &[ratio, k]) > 0.0, "{ratio}.{k}");
        }
    }
    // The floor carries as many datagrams as the bridge's ICT mesh frame: 82 for the face mask
    // (tests/osc_gso.rs), 143 with the jaw's 3894 vertices, the mouth socket's 2046, the upper
    // lashes' 684 and the eye sockets' 582, which follow it by default (138 without the eye
    // sockets, 132 without the lashes too, 115 with the jaw alone).
    assert_eq!(num(&json, &["run", "floor_datagrams"]), 143.0);
    // The retiming error: 4 horizons on 2 takes, every figure a distance.
    let rows = json["retime"]["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 8, "{rows:?}");
    for r in rows {
        assert!(num(r, &["horizon_ms"]) > 0.0, "{r}");
        for k in ["hold", "predicted"] {
            let (rms, p99, max) = (
                num(r, &[k, "rms_mm"]),
                num(r, &[k, "p99_mm"]),
                num(r, &[k, "max_mm"]),
            );
            assert!(rms > 0.0 && rms <= max && p99 <= max && max < 50.0, "{r}");
        }
    }
    // Both hand-offs measured; the sinks ran on the solver thread.
    let h = &json["bridge"]["handoffs"];
    assert_percentiles(&h["to_solver"], "bridge.handoffs.to_solver");
    assert_percentiles(&h["to_sinks"], "bridge.handoffs.to_sinks");
    assert_eq!(h["emitter_thread"], false, "{h}");
    // On the solver thread the mesh sink deforms the frames itself; its split of osc out is
    // reported (means over the window), and the relay has none.
    let k = &json["bridge"]["sink"];
    assert_eq!(k["deformed_in_sink"], true, "{k}");
    assert!(num(k, &["frames"]) > 0.0, "{k}");
    let (emit, send) = (
        num(k, &["emit_us_per_frame"]),
        num(k, &["send_us_per_frame"]),
    );
    assert!(emit > 0.0 && send > 0.0 && send <= emit, "{k}");
    assert!(json["null_relay"]["sink"].is_null());
    let tp = &json["throughput"];
    assert!(num(tp, &["frames_per_second"]) > 0.0, "{tp}");
    // The lossless throughput phase gives the sinks an emitter thread (SinkThread::Auto).
    assert_eq!(tp["emitter_thread"], true, "{tp}");
    let tp_roles = thread_roles(&tp["threads"]);
    for role in ["reader", "solver", "emitter"] {
        assert!(tp_roles.contains(&role), "throughput: {tp_roles:?}");
    }
    // Lossless: back-pressure, no deadline, so no frame of the phase is superseded or late.
    // (Not a comparison of the window's two rates: frames in flight at the window's start are
    // emitted inside it, which on a loaded machine put frames/s above packets/s.)
    let counts = &tp["pipeline"];
    assert_eq!(num(counts, &["superseded"]), 0.0, "{counts}");
    assert_eq!(num(counts, &["late"]), 0.0, "{counts}");
    assert!(num(tp, &["packets_per_second"]) > 0.0, "{tp}");
    // The throughput floor: the null relay, same lossless layout, the same datagrams a frame.
    let floor = &tp["floor"];
    assert!(num(floor, &["frames_per_second"]) > 0.0, "{floor}");
    assert_eq!(
        num(floor, &["datagrams_per_frame"]),
        num(&json, &["run", "floor_datagrams"]),
        "{floor}"
    );
    assert!(num(floor, &["ratio"]) > 0.0, "{floor}");
    let floor_roles = thread_roles(&floor["threads"]);
    for role in ["reader", "solver", "emitter", "receiver"] {
        assert!(floor_roles.contains(&role), "floor: {floor_roles:?}");
    }
    assert!(json["budget"]["p99_ratio_ok"].is_boolean());
    assert!(json["budget"]["no_deadline_misses"].is_boolean());
    assert_eq!(
        num(&json, &["budget", "p99_ratio"]),
        num(&json, &["end_to_end_ratio", "p99"])
    );

    let dir = tempfile::tempdir().unwrap();
    let (jp, sp) = (dir.path().join("b.json"), dir.path().join("b.svg"));
    facebridge::cli::bench::write_outputs(&report, Some(&jp), Some(&sp)).unwrap();
    let back: Value = serde_json::from_str(&std::fs::read_to_string(&jp).unwrap()).unwrap();
    assert_eq!(back["run"], json["run"]);
    let svg = std::fs::read_to_string(&sp).unwrap();
    assert_well_formed(&svg);
    for label in [
        "bridge decode",
        "bridge end to end",
        "relay end to end",
        "deadline",
    ] {
        assert!(svg.contains(label), "plot lacks {label}");
    }
    let text = report.text();
    assert!(text.contains("null relay") && text.contains("budget"));
}

#[test]
fn bad_flags_exit_2_before_running() {
    let bin = env!("CARGO_BIN_EXE_facebridge");
    for args in [
        &["bench", "--rate", "0"][..],
        &["bench", "--duration", "1", "--warmup", "2"],
        &["bench", "--mode", "video"],
        &["bench", "--rig", "no_such_rig"],
        &["bench", "--natnet-version", "2.5"],
    ] {
        let out = Command::new(bin).args(args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        let flag = args[1];
        assert!(err.contains(flag), "{args:?}: {err}");
    }
}

/// The `thread` names of a JSON list of per-thread CPU rows.
fn thread_roles(threads: &serde_json::Value) -> Vec<&str> {
    threads
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["thread"].as_str().unwrap())
        .collect()
}
