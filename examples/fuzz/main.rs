//! `facebridge-fuzz`: a fuzz campaign on stable Rust over the sans-IO parsers (NatNet packets and
//! model definitions, the NatNet client, the bridge's decoder, serial byte streams, pcapng logs).
//! See `harness.rs` for the targets and `fuzz/README.md` for the campaign that was run.
//!
//! ```sh
//! cargo run --release --example fuzz -- --cases 10000000 --threads 2
//! cargo run --release --example fuzz -- --target serial --seed 7 --case 123456   # reproduce one
//! ```
//!
//! Case `i` of target `t` under seed `s` is deterministic; a panic or a violated property is
//! printed with `--target t --seed s --case i`, which replays exactly that input. Exit code 1
//! when anything was found.

mod harness;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use harness::{run_case, Corpus, Target};

struct Args {
    cases: u64,
    seed: u64,
    threads: usize,
    targets: Vec<Target>,
    case: Option<u64>,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        cases: 1_000_000,
        seed: 1,
        threads: 1,
        targets: Target::ALL.to_vec(),
        case: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag}: expected a value"));
        let num = |v: String, f: &str| v.parse::<u64>().map_err(|e| format!("{f} {v}: {e}"));
        match flag.as_str() {
            "--cases" => a.cases = num(value()?, "--cases")?,
            "--seed" => a.seed = num(value()?, "--seed")?,
            "--threads" => a.threads = num(value()?, "--threads")?.clamp(1, 64) as usize,
            "--case" => a.case = Some(num(value()?, "--case")?),
            "--target" => {
                let v = value()?;
                a.targets = if v == "all" {
                    Target::ALL.to_vec()
                } else {
                    vec![Target::from_name(&v).ok_or(format!(
                        "--target {v}: expected all, natnet, client, decoder, serial or pcapng"
                    ))?]
                };
            }
            "-h" | "--help" => {
                println!(
                    "usage: fuzz [--cases N (1000000)] [--seed S (1)] [--threads T (1)] \
                     [--target all|natnet|client|decoder|serial|pcapng] [--case I (replay one)]"
                );
                std::process::exit(0);
            }
            other => return Err(format!("unknown flag {other}")),
        }
    }
    Ok(a)
}

fn main() {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("fuzz: {e}");
            std::process::exit(2);
        }
    };
    let corpus = Corpus::load();
    // Panics are caught per case and reported with their case id; keep the default hook quiet.
    std::panic::set_hook(Box::new(|_| {}));
    if let Some(case) = args.case {
        let t = args.targets[0];
        let r = catch_unwind(AssertUnwindSafe(|| run_case(t, args.seed, case, &corpus)));
        match r {
            Ok(Ok(())) => println!("{} case {case}: ok", t.name()),
            Ok(Err(f)) => println!("{} case {case}: {}", t.name(), f.what),
            Err(p) => println!("{} case {case}: panic: {}", t.name(), panic_text(&*p)),
        }
        return;
    }
    let next = AtomicU64::new(0);
    let findings: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let per_target: Vec<AtomicU64> = Target::ALL.iter().map(|_| AtomicU64::new(0)).collect();
    let start = Instant::now();
    const BATCH: u64 = 4096;
    std::thread::scope(|s| {
        for _ in 0..args.threads {
            s.spawn(|| loop {
                let first = next.fetch_add(BATCH, Ordering::Relaxed);
                if first >= args.cases {
                    break;
                }
                let last = (first + BATCH).min(args.cases);
                for i in first..last {
                    let t = args.targets[(i % args.targets.len() as u64) as usize];
                    let case = i / args.targets.len() as u64;
                    let r =
                        catch_unwind(AssertUnwindSafe(|| run_case(t, args.seed, case, &corpus)));
                    per_target[t as usize].fetch_add(1, Ordering::Relaxed);
                    let what = match r {
                        Ok(Ok(())) => continue,
                        Ok(Err(f)) => f.what,
                        Err(p) => format!("panic: {}", panic_text(&*p)),
                    };
                    let line = format!(
                        "--target {} --seed {} --case {case}: {what}",
                        t.name(),
                        args.seed
                    );
                    let mut f = findings.lock().unwrap_or_else(|e| e.into_inner());
                    if f.len() < 100 {
                        eprintln!("finding: {line}");
                        f.push(line);
                    }
                }
                if first / BATCH % 256 == 0 {
                    let done = last;
                    let secs = start.elapsed().as_secs_f64();
                    eprintln!(
                        "{done} cases in {secs:.0} s ({:.0}/s)",
                        done as f64 / secs.max(1e-9)
                    );
                }
            });
        }
    });
    let secs = start.elapsed().as_secs_f64();
    let f = findings.into_inner().unwrap_or_else(|e| e.into_inner());
    print!(
        "{} cases in {secs:.1} s ({:.0}/s, {} threads, seed {}):",
        args.cases,
        args.cases as f64 / secs,
        args.threads,
        args.seed
    );
    for (t, n) in Target::ALL.iter().zip(&per_target) {
        print!(" {} {}", t.name(), n.load(Ordering::Relaxed));
    }
    println!("; {} findings", f.len());
    for l in &f {
        println!("  {l}");
    }
    if !f.is_empty() {
        std::process::exit(1);
    }
}

fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "(non-string panic payload)".to_string()
    }
}
