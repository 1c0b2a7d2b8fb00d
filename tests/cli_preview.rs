//! `facebridge preview`: frames of a simulator take rendered through the bridge's replay path.
//! Same log → same bytes; the picture is a face (share of the image, light where it should be);
//! a sheet and an animation decode back to the frames and sizes asked for; bad flags name the
//! flag. Renders are small so the suite stays quick.

mod common;

use std::path::{Path, PathBuf};

use clap::Parser;
use facebridge::cli::preview::{preview, PreviewConfig};
use facebridge::cli::{Cli, CliError, Command};

use common::sim_log::sim_take;

/// `facebridge preview ARGS...` parsed and validated (the clap error text on a parse error).
fn config(args: &[&str]) -> Result<PreviewConfig, String> {
    let mut argv = vec!["facebridge", "preview"];
    argv.extend_from_slice(args);
    let cli = Cli::try_parse_from(argv).map_err(|e| e.to_string())?;
    match cli.command {
        Command::Preview(a) => a.into_config().map_err(|e| match e {
            CliError::Usage(m) => format!("usage: {m}"),
            CliError::Runtime(m) => format!("runtime: {m}"),
        }),
        other => panic!("parsed as {other:?}"),
    }
}

fn rig(name: &str) -> String {
    format!("{}/configs/rigs/{name}.toml", env!("CARGO_MANIFEST_DIR"))
}

/// A 1.5 s take (180 frames at 120 Hz) in `dir`.
fn take(dir: &Path) -> PathBuf {
    let log = dir.join("take.pcapng");
    sim_take(&log, 180);
    log
}

fn run(dir: &Path, log: &Path, name: &str, extra: &[&str]) -> (PathBuf, Vec<u8>) {
    let out = dir.join(name);
    let avatar = rig("ict");
    let mut args = vec![
        log.to_str().unwrap(),
        "--avatar",
        &avatar,
        "-o",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let c = config(&args).unwrap();
    preview(&c, true).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    (out, bytes)
}

struct Decoded {
    width: u32,
    height: u32,
    /// Animation frames (acTL), `None` for a still PNG.
    animation_frames: Option<u32>,
    /// Every frame's RGB bytes.
    frames: Vec<Vec<u8>>,
}

fn decode(bytes: &[u8]) -> Decoded {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let info = reader.info();
    let (width, height) = (info.width, info.height);
    assert_eq!(info.color_type, png::ColorType::Rgb);
    let animation_frames = info.animation_control.map(|a| a.num_frames);
    let mut frames = Vec::new();
    let n = animation_frames.unwrap_or(1);
    for _ in 0..n {
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let f = reader.next_frame(&mut buf).unwrap();
        assert_eq!((f.width, f.height), (width, height));
        buf.truncate(f.buffer_size());
        frames.push(buf);
    }
    Decoded {
        width,
        height,
        animation_frames,
        frames,
    }
}

/// Pixels that are not the background colour.
fn covered(rgb: &[u8]) -> usize {
    let bg = &rgb[..3];
    rgb.chunks_exact(3).filter(|p| *p != bg).count()
}

#[test]
fn a_frame_is_a_face_and_two_runs_write_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let log = take(dir.path());
    let (_, a) = run(
        dir.path(),
        &log,
        "a.png",
        &["--at", "0.5", "--size", "160x200"],
    );
    let (_, b) = run(
        dir.path(),
        &log,
        "b.png",
        &["--at", "0.5", "--size", "160x200"],
    );
    assert!(a == b, "two previews of one log differ");
    let d = decode(&a);
    assert_eq!((d.width, d.height), (160, 200));
    assert_eq!(d.animation_frames, None);
    let share = covered(&d.frames[0]) as f64 / (160.0 * 200.0);
    assert!(
        (0.30..0.95).contains(&share),
        "the face covers {:.0} % of the image",
        share * 100.0
    );
    // Shaded, not a silhouette: many distinct grey levels on the face.
    let mut levels: Vec<&[u8]> = d.frames[0].chunks_exact(3).collect();
    levels.sort();
    levels.dedup();
    assert!(levels.len() > 60, "{} colours", levels.len());
}

#[test]
fn a_sheet_has_its_cells_and_markers_double_them() {
    let dir = tempfile::tempdir().unwrap();
    let log = take(dir.path());
    let (_, sheet) = run(
        dir.path(),
        &log,
        "sheet.png",
        &["--sheet", "5", "--columns", "3", "--size", "64x80"],
    );
    let d = decode(&sheet);
    // 3 columns × 2 rows of 64×80 cells, 2-pixel gaps.
    assert_eq!((d.width, d.height), (3 * 64 + 2 * 2, 2 * 80 + 2));
    // Cells differ (the face moves), the sixth cell is empty (gap colour only).
    let cell = |col: u32, row: u32| -> Vec<u8> {
        let mut v = Vec::new();
        for y in row * 82..row * 82 + 80 {
            let s = ((y * d.width + col * 66) * 3) as usize;
            v.extend_from_slice(&d.frames[0][s..s + 64 * 3]);
        }
        v
    };
    assert_ne!(cell(0, 0), cell(1, 0));
    let empty = cell(2, 1);
    assert!(empty.chunks_exact(3).all(|p| p == &empty[..3]));
    assert!(covered(&cell(0, 0)) > 64 * 80 / 4);

    let (_, marked) = run(
        dir.path(),
        &log,
        "marked.png",
        &["--sheet", "2", "--size", "64x80", "--markers"],
    );
    let d = decode(&marked);
    assert_eq!((d.width, d.height), (2 * 128 + 2, 80));
}

#[test]
fn an_animation_decodes_to_its_frames() {
    let dir = tempfile::tempdir().unwrap();
    let log = take(dir.path());
    let (_, anim) = run(
        dir.path(),
        &log,
        "anim.png",
        &["--animate", "6", "--size", "48x48", "--view", "front"],
    );
    let d = decode(&anim);
    assert_eq!(d.animation_frames, Some(6));
    assert_eq!(d.frames.len(), 6);
    assert_eq!((d.width, d.height), (48, 48));
    assert!(
        d.frames.windows(2).any(|w| w[0] != w[1]),
        "the face never moved"
    );
}

#[test]
fn a_frame_number_outside_the_take_says_which_frames_there_were() {
    let dir = tempfile::tempdir().unwrap();
    let log = take(dir.path());
    let out = dir.path().join("x.png");
    let c = config(&[
        log.to_str().unwrap(),
        "--frame",
        "5000",
        "-o",
        out.to_str().unwrap(),
        "--size",
        "32x32",
    ])
    .unwrap();
    let e = preview(&c, true).unwrap_err().to_string();
    assert!(e.contains("--frame 5000") && e.contains("0 to 179"), "{e}");
    assert!(!out.exists());
    // A frame that is there.
    let c = config(&[
        log.to_str().unwrap(),
        "--frame",
        "100",
        "-o",
        out.to_str().unwrap(),
        "--size",
        "32x32",
    ])
    .unwrap();
    let s = preview(&c, true).unwrap();
    assert_eq!(s.frames[0].0, 100);
}

#[test]
fn bad_flags_name_the_flag() {
    let log = "take.pcapng";
    let cases: &[(&[&str], &str)] = &[
        (&[log, "-o", "x.png"], "--frame"),
        (
            &[log, "-o", "x.png", "--frame", "1", "--sheet", "4"],
            "--sheet",
        ),
        (&[log, "-o", "x.gif", "--frame", "1"], "--output x.gif"),
        (&[log, "-o", "x.png", "--sheet", "0"], "--sheet 0"),
        (&[log, "-o", "x.png", "--sheet", "101"], "--sheet 101"),
        (
            &[log, "-o", "x.png", "--sheet", "4", "--columns", "5"],
            "--columns 5",
        ),
        (&[log, "-o", "x.png", "--animate", "1"], "--animate 1"),
        (&[log, "-o", "x.png", "--at=-1"], "--at -1"),
        (
            &[log, "-o", "x.png", "--at", "1", "--size", "10x10"],
            "--size 10x10",
        ),
        (
            &[log, "-o", "x.png", "--at", "1", "--size", "big"],
            "--size big",
        ),
        (
            &[log, "-o", "x.png", "--at", "1", "--columns", "2"],
            "--sheet",
        ),
        (
            &[log, "-o", "x.png", "--at", "1", "--out", "y.png"],
            "--output FILE.png",
        ),
        (
            &[log, "-o", "x.png", "--at", "1", "--record", "r.pcapng"],
            "--record",
        ),
        (
            &[log, "-o", "x.png", "--at", "1", "--duration", "2"],
            "--duration",
        ),
        (
            &[log, "-o", "x.png", "--at", "1", "--view", "top"],
            "--view",
        ),
        (&["-o", "x.png", "--sheet", "4"], "--duration"),
    ];
    for (args, flag) in cases {
        let e = config(args).expect_err(&format!("{args:?} was accepted"));
        assert!(e.contains(flag), "{args:?}: {e}");
    }
}

#[test]
fn the_command_line_exits_2_on_a_bad_flag_and_writes_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let log = take(dir.path());
    let out = dir.path().join("cli.png");
    let bin = env!("CARGO_BIN_EXE_facebridge");
    let o = std::process::Command::new(bin)
        .args(["preview", log.to_str().unwrap(), "--sheet", "0", "-o"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--sheet 0"));
    let o = std::process::Command::new(bin)
        .args([
            "preview",
            log.to_str().unwrap(),
            "--at",
            "1",
            "--size",
            "40x40",
            "-o",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(decode(&std::fs::read(&out).unwrap()).width, 40);
    assert!(String::from_utf8_lossy(&o.stdout).contains("wrote"));
}

#[test]
fn a_live_source_gives_a_frame_and_a_sheet() {
    use facebridge::sim::natnet::{SimConfig, SimServer, Transport};
    let sim = SimServer::spawn(SimConfig {
        rate_hz: 120.0,
        transport: Transport::Unicast,
        ..SimConfig::default()
    })
    .unwrap();
    let server = sim.command_addr().to_string();
    let dir = tempfile::tempdir().unwrap();
    let one = dir.path().join("live.png");
    let live = |extra: &[&str], out: &Path| {
        let mut args = vec![
            "--server",
            &server,
            "--local",
            "127.0.0.1",
            "--unicast",
            "--size",
            "40x48",
            "-o",
        ];
        let out = out.to_str().unwrap().to_string();
        args.push(&out);
        args.extend_from_slice(extra);
        let c = config(&args).unwrap();
        preview(&c, true).unwrap()
    };
    let s = live(&["--at", "0.2"], &one);
    assert_eq!(s.frames.len(), 1);
    assert!(s.frames[0].1 >= 200_000_000, "{:?}", s.frames);
    let d = decode(&std::fs::read(&one).unwrap());
    assert_eq!((d.width, d.height), (40, 48));
    let sheet = dir.path().join("live-sheet.png");
    let s = live(
        &["--sheet", "3", "--columns", "3", "--duration", "0.6"],
        &sheet,
    );
    assert_eq!(s.frames.len(), 3);
    let d = decode(&std::fs::read(&sheet).unwrap());
    assert_eq!((d.width, d.height), (3 * 40 + 2 * 2, 48));
    sim.stop().unwrap();
}

#[test]
fn back_faces_are_marked_only_where_the_surface_is_seen_from_behind() {
    let dir = tempfile::tempdir().unwrap();
    let log = take(dir.path());
    let args = ["--at", "0.5", "--size", "200x200", "--view", "front"];
    let (_, lit) = run(dir.path(), &log, "lit.png", &args);
    let mut marked_args = args.to_vec();
    marked_args.push("--back-faces");
    let (_, marked) = run(dir.path(), &log, "marked.png", &marked_args);
    let (lit, marked) = (decode(&lit), decode(&marked));
    let red: &[u8] = &[150, 24, 24];
    let mut changed = 0;
    for (a, b) in lit.frames[0]
        .chunks_exact(3)
        .zip(marked.frames[0].chunks_exact(3))
    {
        if a != b {
            assert_eq!(
                b, red,
                "a pixel changed to something else than the back-face colour"
            );
            changed += 1;
        }
    }
    let face = covered(&lit.frames[0]);
    eprintln!("{changed} of {face} face pixels seen from behind");
    assert!(changed > 0);
    assert!(changed * 50 < face, "{changed} of {face}");
}
