//! `Config::realtime`: the reader, solver and emitter threads put themselves under
//! `SCHED_FIFO` (read back from `/proc/self/task/<tid>/stat`), or — when the kernel refuses,
//! faked here with an injected error because the tests run as root — fall back to a raised
//! nice value, say so, and run on.

mod pipeline_support;

use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use facebridge::pipeline::realtime::{
    apply_os, thread_sched, SchedRequest, EPERM, FALLBACK_NICE, SCHED_FIFO,
};
use facebridge::pipeline::{
    Config, Deadline, Pipeline, PipelineError, Realtime, RealtimeStatus, Role, SchedOutcome,
    SolvedLayout,
};
use pipeline_support::*;

const LAYOUT: SolvedLayout = SolvedLayout {
    points: 4,
    vertices: 16,
};

fn tid() -> u32 {
    std::fs::read_link("/proc/thread-self")
        .ok()
        .and_then(|l| l.file_name()?.to_str()?.parse().ok())
        .unwrap_or(0)
}

fn index(role: Role) -> usize {
    match role {
        Role::Reader => 0,
        Role::Solver => 1,
        Role::Emitter => 2,
    }
}

static GRANTED_TIDS: [AtomicU32; 3] = [AtomicU32::new(0), AtomicU32::new(0), AtomicU32::new(0)];
static REFUSED_TIDS: [AtomicU32; 3] = [AtomicU32::new(0), AtomicU32::new(0), AtomicU32::new(0)];
static NORMAL_TIDS: [AtomicU32; 3] = [AtomicU32::new(0), AtomicU32::new(0), AtomicU32::new(0)];
static LOSSLESS_TIDS: [AtomicU32; 3] = [AtomicU32::new(0), AtomicU32::new(0), AtomicU32::new(0)];

fn granted_hook(role: Role) {
    GRANTED_TIDS[index(role)].store(tid(), Ordering::Release);
}
fn refused_hook(role: Role) {
    REFUSED_TIDS[index(role)].store(tid(), Ordering::Release);
}
fn normal_hook(role: Role) {
    NORMAL_TIDS[index(role)].store(tid(), Ordering::Release);
}
fn lossless_hook(role: Role) {
    LOSSLESS_TIDS[index(role)].store(tid(), Ordering::Release);
}

/// `SCHED_FIFO` refused as an unprivileged process would be; the nice fallback is real.
fn deny_fifo(r: SchedRequest) -> Result<(), i32> {
    match r {
        SchedRequest::Fifo(_) => Err(EPERM),
        nice => apply_os(nice),
    }
}

/// Runs 200 frames at 2 ms through a pipeline with `config`; returns the scheduling status and
/// the kernel's view of each thread while it ran.
fn run(
    config: Config,
    tids: &'static [AtomicU32; 3],
) -> (
    RealtimeStatus,
    Vec<facebridge::pipeline::realtime::ThreadSched>,
) {
    let frames = Arc::new(Mutex::new(Vec::new()));
    let sink = RecordSink {
        frames: frames.clone(),
        delay: None,
    };
    let p = Pipeline::spawn(
        config,
        PacedSource::new(200, Duration::from_millis(2)),
        TestDecoder { markers: 3 },
        TestSolver::new(LAYOUT, Behaviour::Fast),
        vec![Box::new(sink)],
    )
    .expect("spawn");
    let status = p.realtime();
    assert_eq!(status.emitter_thread, p.has_emitter_thread());
    // `spawn` returned after every thread reported, and each ran its hook right after (the
    // emitter only when the sinks have a thread of their own).
    let threads = if p.has_emitter_thread() { 3 } else { 2 };
    let sched: Vec<_> = tids[..threads]
        .iter()
        .map(|t| {
            let tid = t.load(Ordering::Acquire);
            assert_ne!(tid, 0, "a thread did not record its id");
            thread_sched(tid).expect("thread alive while the pipeline runs")
        })
        .collect();
    let stats = p.wait().expect("pipeline finishes");
    assert_eq!(stats.accounted(), stats.received, "{stats}");
    assert!(stats.emitted > 0, "{stats}");
    assert_eq!(frames.lock().unwrap().len() as u64, stats.emitted);
    (status, sched)
}

fn config(realtime: Option<Realtime>, hook: fn(Role)) -> Config {
    Config {
        deadline: Deadline::None,
        thread_hook: Some(hook),
        realtime,
        ..Config::default()
    }
}

#[test]
fn requested_fifo_is_in_effect_or_the_fallback_is_reported() {
    let (status, sched) = run(config(Some(Realtime::fifo(7)), granted_hook), &GRANTED_TIDS);
    assert_eq!(status.requested, Some(7));
    for (outcome, s) in status.threads.iter().zip(&sched) {
        match *outcome {
            SchedOutcome::Fifo(p) => {
                assert_eq!(p, 7);
                assert_eq!(s.policy, SCHED_FIFO, "{s:?}");
                assert_eq!(s.rt_priority, 7, "{s:?}");
            }
            // Not permitted on this machine: the fallback is what the kernel shows.
            SchedOutcome::Nice { nice, fifo_errno } => {
                assert_ne!(fifo_errno, 0);
                assert_eq!((s.policy, s.nice), (0, i32::from(nice)), "{s:?}");
            }
            SchedOutcome::Normal { .. } => assert_eq!(s.policy, 0, "{s:?}"),
            SchedOutcome::NotRequested => panic!("requested, but reported as not requested"),
        }
    }
    let line = status.to_string();
    if status.in_effect() {
        // Live: the sinks run on the solver thread, which has no emitter thread to report.
        assert!(
            line.contains("SCHED_FIFO priority 7 on the reader and solver threads"),
            "{line}"
        );
    } else {
        assert!(line.contains("instead"), "{line}");
    }
}

#[test]
fn refused_fifo_falls_back_to_nice_and_says_so() {
    let rt = Realtime {
        priority: 7,
        apply: deny_fifo,
    };
    let (status, sched) = run(config(Some(rt), refused_hook), &REFUSED_TIDS);
    assert!(!status.in_effect());
    assert_eq!(status.refused_errno(), Some(EPERM));
    for (outcome, s) in status.threads.iter().zip(&sched) {
        assert_eq!(s.policy, 0, "not real-time: {s:?}");
        match *outcome {
            SchedOutcome::Nice { nice, fifo_errno } => {
                assert_eq!((nice, fifo_errno), (FALLBACK_NICE, EPERM));
                assert_eq!(s.nice, i32::from(FALLBACK_NICE), "{s:?}");
            }
            // Raising the nice value is not permitted either (an unprivileged CI).
            SchedOutcome::Normal { fifo_errno, .. } => assert_eq!(fifo_errno, EPERM),
            other => panic!("unexpected outcome {other:?}"),
        }
    }
    let line = status.to_string();
    assert!(line.contains("SCHED_FIFO 7 not permitted"), "{line}");
    assert!(line.contains("CAP_SYS_NICE"), "{line}");
    assert!(line.contains("ulimit -r 7"), "{line}");
}

/// A lossless run gives the sinks an emitter thread (`SinkThread::Auto`): three threads, each
/// with the requested scheduling or the same reported fallback.
#[test]
fn a_lossless_run_has_three_threads_and_says_so() {
    let config = Config {
        lossless: true,
        ..config(Some(Realtime::fifo(7)), lossless_hook)
    };
    let (status, sched) = run(config, &LOSSLESS_TIDS);
    assert!(status.emitter_thread);
    assert_eq!(sched.len(), 3);
    for (outcome, s) in status.threads.iter().zip(&sched) {
        if let SchedOutcome::Fifo(p) = *outcome {
            assert_eq!((p, s.policy), (7, SCHED_FIFO), "{s:?}");
        }
    }
    let line = status.to_string();
    if status.in_effect() {
        assert!(
            line.contains("SCHED_FIFO priority 7 on the reader, solver and emitter threads"),
            "{line}"
        );
    } else {
        assert!(line.contains("instead"), "{line}");
    }
}

#[test]
fn without_a_request_the_threads_stay_time_shared() {
    let (status, sched) = run(config(None, normal_hook), &NORMAL_TIDS);
    assert_eq!(status, RealtimeStatus::not_requested());
    assert!(sched.iter().all(|s| s.policy == 0), "{sched:?}");
}

#[test]
fn out_of_range_priority_is_rejected_naming_the_field() {
    for priority in [0u8, 100] {
        let e = Pipeline::spawn(
            config(Some(Realtime::fifo(priority)), normal_hook),
            PacedSource::new(1, Duration::from_millis(1)),
            TestDecoder { markers: 3 },
            TestSolver::new(LAYOUT, Behaviour::Fast),
            Vec::new(),
        )
        .err()
        .expect("rejected");
        assert!(
            matches!(
                e,
                PipelineError::Config {
                    field: "realtime",
                    ..
                }
            ),
            "{e}"
        );
    }
}

#[test]
fn config_key_and_run_flag_set_the_priority() {
    use facebridge::bridge::RawConfig;
    use facebridge::cli::run::RunArgs;
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("", None),
        ("[pipeline]\nrealtime = false\n", None),
        ("[pipeline]\nrealtime = true\n", Some(10)),
        ("[pipeline]\nrealtime = 42\n", Some(42)),
    ];
    for (i, (text, want)) in cases.into_iter().enumerate() {
        let path = dir.path().join(format!("c{i}.toml"));
        std::fs::write(&path, text).unwrap();
        let c = RawConfig::load(&path).unwrap().validate().unwrap();
        assert_eq!(c.realtime, want, "{text}");
        let p = facebridge::bridge::run::pipeline_config(&c);
        assert_eq!(p.realtime.map(|r| r.priority), want, "{text}");
    }
    for bad in ["[pipeline]\nrealtime = 0\n", "[pipeline]\nrealtime = 120\n"] {
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, bad).unwrap();
        let e = RawConfig::load(&path).unwrap().validate().unwrap_err();
        let text = e.to_string();
        assert!(text.contains("pipeline.realtime"), "{text}");
        assert!(text.contains("bad.toml"), "{text}");
    }
    // The flag overrides the file.
    let path = dir.path().join("c1.toml");
    let args = RunArgs {
        config: Some(path),
        realtime: Some(30),
        ..RunArgs::default()
    };
    assert_eq!(args.into_config().unwrap().realtime, Some(30));
    let args = RunArgs {
        realtime: Some(0),
        ..RunArgs::default()
    };
    let e = args.into_config().unwrap_err();
    assert!(e.to_string().contains("--realtime"), "{e}");
}

/// `[pipeline] keep_awake` and `run --keep-awake` (the flag over the file); a value that is not a
/// boolean is an error naming the file and the key.
#[test]
fn keep_awake_key_and_run_flag() {
    use facebridge::bridge::RawConfig;
    use facebridge::cli::run::RunArgs;
    let dir = tempfile::tempdir().unwrap();
    for (i, (text, want)) in [
        ("", false),
        ("[pipeline]\nkeep_awake = false\n", false),
        ("[pipeline]\nkeep_awake = true\n", true),
    ]
    .into_iter()
    .enumerate()
    {
        let path = dir.path().join(format!("k{i}.toml"));
        std::fs::write(&path, text).unwrap();
        let c = RawConfig::load(&path).unwrap().validate().unwrap();
        assert_eq!(c.keep_awake, want, "{text}");
        let args = RunArgs {
            config: Some(path),
            keep_awake: true,
            ..RunArgs::default()
        };
        assert!(args.into_config().unwrap().keep_awake, "{text}");
    }
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[pipeline]\nkeep_awake = 2\n").unwrap();
    let text = RawConfig::load(&path).unwrap_err().to_string();
    assert!(
        text.contains("bad.toml") && text.contains("keep_awake"),
        "{text}"
    );
}
