//! The Blender add-on's receiver in real, headless Blender (`renderers/blender/facebridge_receive.py`):
//! `facebridge replay --fixed-clock` of a simulator take sends OSC on loopback to Blender, in mesh
//! mode and in points mode driving the `facebridge export` avatar (imported with Blender's own
//! glTF importer); the mesh Blender evaluates (after the armature) must be the bridge's OBJ of the
//! same frame. Mesh mode goes through a relay that drops `P/mesh` datagrams, so incomplete frames
//! must be dropped and counted; both modes bake the take into a .blend that a second Blender run
//! opens and evaluates at its last frame. The avatar is MediaPipe, and ICT once in mesh mode
//! (its jaw's parts and mouth socket, which only ICT has, move in Blender as in the OBJ).
//!
//! Needs `blender` (Debian `blender`, with `python3-numpy`) on PATH or in `$FACEBRIDGE_BLENDER`;
//! without it the tests say SKIPPED, unless `FACEBRIDGE_REQUIRE_BLENDER` is set (`.ci/run` sets
//! it after installing Blender), which makes a missing Blender a failure.

mod common;

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::Vec3;

use common::jsonl::{json_vec3, read_jsonl};
use common::obj::read_frame_obj;
use common::sim_log::sim_take_with;

/// Relative tolerance on the face size (the OBJ's bounding-box diagonal): f32 evaluation in
/// Blender of positions ~0.1 m, no quantisation anywhere on the way.
const TOLERANCE: f32 = 1e-5;

/// Blender with numpy, or why not (once per test binary: it starts Blender).
fn find_blender() -> Result<PathBuf, String> {
    let from_env = std::env::var_os("FACEBRIDGE_BLENDER").map(PathBuf::from);
    let found = from_env.or_else(|| {
        std::env::var_os("PATH").and_then(|p| {
            std::env::split_paths(&p)
                .map(|d| d.join("blender"))
                .find(|b| b.is_file())
        })
    });
    let Some(b) = found else {
        return Err("Blender is not installed".into());
    };
    // Debian's blender does not depend on python3-numpy; Blender's own builds bundle it.
    let out = Command::new(&b)
        .args(["-b", "--factory-startup", "--python-exit-code", "1"])
        .args(["--python-expr", "import numpy"])
        .output()
        .map_err(|e| format!("{} does not run: {e}", b.display()))?;
    if !out.status.success() {
        return Err(format!("{} has no numpy", b.display()));
    }
    Ok(b)
}

fn blender() -> Option<PathBuf> {
    static FOUND: std::sync::OnceLock<Result<PathBuf, String>> = std::sync::OnceLock::new();
    match FOUND.get_or_init(find_blender) {
        Ok(b) => Some(b.clone()),
        Err(why) => {
            let msg = format!(
                "SKIPPED: {why} (apt-get install blender python3-numpy; .ci/run does it), \
                 so the Blender add-on was not tested"
            );
            assert!(
                std::env::var_os("FACEBRIDGE_REQUIRE_BLENDER").is_none(),
                "{msg}, and FACEBRIDGE_REQUIRE_BLENDER is set"
            );
            eprintln!("{msg}");
            None
        }
    }
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("renderers/blender/facebridge_receive.py")
}

/// A child killed when dropped (a failing test leaves no Blender behind).
struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait(child: &mut Kill, limit: Duration, what: &str) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = child.0.try_wait().unwrap() {
            return s;
        }
        assert!(
            start.elapsed() < limit,
            "{what} still running after {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Starts the headless receiver on an ephemeral port; returns it, its port and its stdout lines
/// (collected by a thread).
fn start_blender(
    blender: &Path,
    script: &Path,
    args: &[String],
    user_scripts: Option<&Path>,
) -> (Kill, u16, Arc<std::sync::Mutex<Vec<String>>>) {
    let mut cmd = Command::new(blender);
    cmd.args([
        "-b",
        "--factory-startup",
        "--python-exit-code",
        "1",
        "--python",
    ])
    .arg(script)
    .arg("--")
    .args(args)
    .stdout(Stdio::piped())
    .stderr(Stdio::inherit());
    if let Some(dir) = user_scripts {
        // Installing the add-on writes into the user's Blender folders: keep them in the test's.
        cmd.env("BLENDER_USER_SCRIPTS", dir.join("scripts"))
            .env("BLENDER_USER_CONFIG", dir.join("config"));
    }
    let mut child = Kill(cmd.spawn().unwrap());
    let out = child.0.stdout.take().unwrap();
    let lines = Arc::new(std::sync::Mutex::new(Vec::new()));
    let (tx, rx) = std::sync::mpsc::channel();
    {
        let lines = lines.clone();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if let Some(p) = l.strip_prefix("facebridge_receive: listening on 127.0.0.1:") {
                    let _ = tx.send(p.trim().parse::<u16>().unwrap());
                }
                lines.lock().unwrap().push(l);
            }
        });
    }
    let port = rx
        .recv_timeout(Duration::from_secs(60))
        .unwrap_or_else(|_| panic!("Blender never listened: {:?}", lines.lock().unwrap()));
    (child, port, lines)
}

/// Forwards datagrams to `to`, dropping every `drop_every`-th one that carries a `P/mesh` chunk.
struct Relay {
    port: u16,
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
}

impl Relay {
    fn start(to: u16, drop_every: u64) -> Relay {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let port = sock.local_addr().unwrap().port();
        let stop = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let (s, d) = (stop.clone(), dropped.clone());
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 65_536];
            let mut mesh = 0u64;
            while !s.load(Ordering::Relaxed) {
                let Ok(n) = sock.recv(&mut buf) else { continue };
                let dg = &buf[..n];
                if dg.windows(17).any(|w| w == b"/facebridge/mesh\0")
                    || dg.windows(19).any(|w| w == b"/facebridge/mesh16\0")
                {
                    mesh += 1;
                    if mesh % drop_every == drop_every / 2 {
                        d.fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                }
                let _ = sock.send_to(dg, ("127.0.0.1", to));
            }
        });
        Relay {
            port,
            stop,
            dropped,
        }
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

fn dumped(p: &Path) -> (serde_json::Value, Vec<Vec3>) {
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
    let v = doc["vertices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let f = |i: usize| p[i].as_f64().unwrap() as f32;
            Vec3::new(f(0), f(1), f(2))
        })
        .collect();
    (doc, v)
}

/// Waits for Blender (which must succeed) and the replay (which writes every frame's OBJ; the
/// take is 2 s long), then reads Blender's dump and the bridge's OBJ of the dumped frame:
/// (dump, its vertices, its frame number, the OBJ's vertices).
fn finish(
    mut blender: Kill,
    lines: &std::sync::Mutex<Vec<String>>,
    mut replay: Kill,
    dump: &Path,
    obj: &Path,
) -> (serde_json::Value, Vec<Vec3>, u32, Vec<Vec3>) {
    let status = wait(&mut blender, Duration::from_secs(90), "Blender");
    assert!(
        status.success(),
        "Blender failed: {:?}",
        lines.lock().unwrap()
    );
    assert!(wait(&mut replay, Duration::from_secs(60), "replay").success());
    let (doc, got) = dumped(dump);
    let frame = doc["frame"].as_u64().unwrap() as u32;
    let want = read_frame_obj(obj, frame);
    (doc, got, frame, want)
}

/// The avatar object carries the frame's head pose (the bridge's `jsonl:` head of that frame):
/// rotation as is, translation relative to the first frame's, both turned from Y-up into
/// Blender's Z-up ((x, y, z) → (x, −z, y)); the imported armature rests at the identity.
fn check_head_pose(doc: &serde_json::Value, obj: &Path, frame: u32) {
    let frames = read_jsonl(&obj.join("frames.jsonl"));
    let head = &frames[&frame]["head"];
    let q = head["rotation"].as_array().unwrap();
    let q = glam::DQuat::from_xyzw(
        q[0].as_f64().unwrap(),
        q[1].as_f64().unwrap(),
        q[2].as_f64().unwrap(),
        q[3].as_f64().unwrap(),
    );
    let t = json_vec3(&head["translation"]).as_dvec3() - json_vec3(&doc["head_origin"]).as_dvec3();
    let c = glam::DMat3::from_cols(glam::DVec3::X, -glam::DVec3::Z, glam::DVec3::Y).transpose();
    let want_r = c * glam::DMat3::from_quat(q) * c.transpose();
    let want_t = c * t;
    let m = doc["object_matrix_world"].as_array().unwrap();
    let at = |r: usize, k: usize| m[r][k].as_f64().unwrap();
    let mut worst = 0f64;
    for r in 0..3 {
        for k in 0..3 {
            worst = worst.max((at(r, k) - want_r.col(k)[r]).abs());
        }
        worst = worst.max((at(r, 3) - want_t[r]).abs());
    }
    assert!(
        q.angle_between(glam::DQuat::IDENTITY) > 1e-3,
        "the head did not turn: the check would be vacuous"
    );
    assert!(
        worst < 1e-5,
        "head pose on the object is {worst} off: {m:?}"
    );
}

/// Largest distance between two meshes, and the face size (bounding-box diagonal of `b`).
fn compare(a: &[Vec3], b: &[Vec3]) -> (f32, f32) {
    assert_eq!(a.len(), b.len(), "vertex counts differ");
    let worst = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x - *y).length())
        .fold(0f32, f32::max);
    let (lo, hi) = b.iter().fold(
        (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    (worst, (hi - lo).length())
}

/// The avatar of these tests: MediaPipe's 468-vertex face (ICT actor → MediaPipe avatar), so
/// every frame's OBJ is small and Blender imports it in a blink; `tests/export_gltf.rs` checks
/// the ICT export (and the validator all three shipped rigs).
const AVATAR: &str = "mediapipe";

/// Complete frames Blender waits for on ICT before it dumps (`ict_mesh_mode_in_blender_turns_the_jaw`):
/// the take opens the jaw from about frame 70 to 140 (jawOpen 0.2–0.6).
const ICT_FRAMES: u32 = 110;

fn avatar_rig(avatar: &str) -> PathBuf {
    facebridge::bridge::config::shipped_rig(avatar)
}

/// The avatar's rest mesh (what "the face moved" is measured against).
fn rest_mesh(avatar: &str) -> Vec<Vec3> {
    facebridge::rig::Rig::load(&avatar_rig(avatar))
        .unwrap()
        .mesh
        .positions
}

/// 2 s of the simulator's performance with a 4 s loop (so the expressions change fast) and head
/// motion (which must not leak into the dumped, head-frame vertices).
fn take(dir: &Path) -> PathBuf {
    let log = dir.join("take.pcapng");
    sim_take_with(&log, 240, |c| {
        c.performance.loop_seconds = 4.0;
        c.performance.head_motion = true;
    });
    log
}

/// `facebridge export --avatar AVATAR` into `dir`.
fn export(dir: &Path, avatar: &str) -> PathBuf {
    let glb = dir.join("avatar.glb");
    let out = Command::new(env!("CARGO_BIN_EXE_facebridge"))
        .args(["export", "--avatar", avatar, "--out"])
        .arg(&glb)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    glb
}

/// `facebridge replay` of `log` at recorded speed to 127.0.0.1:`port` in `mode`, every frame's OBJ
/// into `obj`.
fn start_replay(log: &Path, port: u16, mode: &str, obj: &Path, avatar: &str) -> Kill {
    Kill(
        Command::new(env!("CARGO_BIN_EXE_facebridge"))
            .arg("replay")
            .arg(log)
            .args(["--speed", "1", "--fixed-clock", "-q", "--avatar"])
            .arg(avatar_rig(avatar))
            .arg("--osc")
            .arg(format!("127.0.0.1:{port}={mode}"))
            .arg("--out")
            .arg(format!("obj:{}", obj.display()))
            .arg("--out")
            .arg(format!("jsonl:{}", obj.join("frames.jsonl").display()))
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

/// One mode end to end on [`AVATAR`] ([`run_avatar`]).
fn run_mode(blender: &Path, mode: &str, frames: u32, drop_every: Option<u64>) {
    run_avatar(blender, AVATAR, mode, frames, drop_every);
}

/// One mode end to end: replay onto `avatar` → (relay →) Blender, then the dump against the OBJ
/// of its frame, then the baked .blend against the same OBJ. Returns the frame and its OBJ.
fn run_avatar(
    blender: &Path,
    avatar: &str,
    mode: &str,
    frames: u32,
    drop_every: Option<u64>,
) -> (u32, Vec<Vec3>) {
    let dir = tempfile::tempdir().unwrap();
    let log = take(dir.path());
    let glb = export(dir.path(), avatar);
    let dump = dir.path().join("dump.json");
    let blend = dir.path().join("take.blend");
    // mesh16 decodes within half a quantisation step, at most the face's size / (4 × 32767)
    // (docs/osc.md: the step is half the mask's largest extent over 32767).
    let tolerance = |size: f32| {
        TOLERANCE * size
            + if mode == "mesh16" {
                size / (4.0 * 32767.0)
            } else {
                0.0
            }
    };
    let (child, port, lines) = start_blender(
        blender,
        &script(),
        &[
            "--port".into(),
            "0".into(),
            "--timeout".into(),
            "60".into(),
            "--frames".into(),
            frames.to_string(),
            "--avatar".into(),
            glb.display().to_string(),
            "--dump-vertices".into(),
            dump.display().to_string(),
            "--save".into(),
            blend.display().to_string(),
        ],
        None,
    );
    let relay = drop_every.map(|d| Relay::start(port, d));
    let to = relay.as_ref().map_or(port, |r| r.port);
    let obj = dir.path().join("obj");
    let replay = start_replay(&log, to, mode, &obj, avatar);
    let (doc, got, frame, want) = finish(child, &lines, replay, &dump, &obj);
    let (worst, size) = compare(&got, &want);
    let (moved, _) = compare(&want, &rest_mesh(avatar));
    eprintln!(
        "{mode}: frame {frame}, Blender vs bridge OBJ {worst:.3e} m (face {size:.3} m, \
         moved {moved:.4} m from rest), stats {}",
        doc["stats"]
    );
    assert_eq!(doc["mode"], mode);
    assert!(
        moved > 1e-3,
        "the compared frame barely moved ({moved} m): the check would be vacuous"
    );
    assert!(
        worst <= tolerance(size),
        "{mode}: Blender's mesh is {worst} m off the bridge's OBJ of frame {frame} \
         (tolerance {} m)",
        tolerance(size)
    );
    assert!(doc["stats"]["complete"].as_u64().unwrap() >= frames as u64);
    assert_eq!(doc["stats"]["malformed"].as_u64(), Some(0));
    check_head_pose(&doc, &obj, frame);
    if let Some(r) = &relay {
        let dropped = r.dropped.load(Ordering::Relaxed);
        assert!(dropped > 0);
        let incomplete = doc["stats"]["incomplete"].as_u64().unwrap();
        assert!(
            incomplete >= 1,
            "the relay dropped {dropped} mesh chunks but no frame was dropped as incomplete"
        );
    }
    drop(relay);

    // The baked take, opened by a fresh Blender at its last frame, shows the same mesh.
    let baked = dir.path().join("baked.json");
    let mut check = Kill(
        Command::new(blender)
            .arg("-b")
            .arg(&blend)
            .args(["--python-exit-code", "1", "--python"])
            .arg(script())
            .args(["--", "--baked", "--dump-vertices"])
            .arg(&baked)
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    assert!(wait(&mut check, Duration::from_secs(60), "Blender (baked)").success());
    let (bdoc, bgot) = dumped(&baked);
    let (worst, _) = compare(&bgot, &want);
    assert!(
        worst <= tolerance(size),
        "{mode}: the baked take's last frame (scene frame {}) is {worst} m off frame {frame}",
        bdoc["scene_frame"]
    );
    (frame, want)
}

#[test]
fn mesh_mode_in_blender_matches_the_bridges_obj_and_drops_incomplete_frames() {
    let Some(b) = blender() else { return };
    run_mode(&b, "mesh", 60, Some(150));
}

/// The compact mode: the add-on decodes `P/mesh16` offsets with the description's rest positions
/// and step, drops frames with a lost chunk, and matches the OBJ within the quantisation bound.
#[test]
fn mesh16_mode_in_blender_matches_the_bridges_obj_within_its_step() {
    let Some(b) = blender() else { return };
    run_mode(&b, "mesh16", 60, Some(80));
}

/// ICT in mesh mode: the add-on places every deformed vertex by the ids `P/desc/mask` sends —
/// ICT's lower teeth, gums and tongue, which turn with the jaw, and its mouth socket, which
/// follows the lips and the jaw (docs/method.md §3), as well as the mask — exactly as the
/// bridge's OBJ, at a frame where the jaw is open.
#[test]
fn ict_mesh_mode_in_blender_turns_the_jaw() {
    let Some(b) = blender() else { return };
    let (frame, want) = run_avatar(&b, "ict", "mesh", ICT_FRAMES, None);
    let rest = rest_mesh("ict");
    // A lower tooth (19247-21450) and a vertex of the socket's floor behind the lower lip.
    for v in [20300usize, 11248] {
        let moved = want[v].distance(rest[v]);
        eprintln!("ict frame {frame}: vertex {v} moved {:.2} mm", moved * 1e3);
        assert!(
            moved > 2e-3,
            "vertex {v} moved {moved} m at frame {frame}: the jaw is not open there"
        );
    }
}

#[test]
fn points_mode_drives_the_exported_avatar_in_blender_like_the_bridges_obj() {
    let Some(b) = blender() else { return };
    run_mode(&b, "points", 60, None);
}

#[test]
fn the_add_on_zip_installs_receives_through_its_operators_and_bakes_the_take() {
    let Some(b) = blender() else { return };
    let dir = tempfile::tempdir().unwrap();
    let zip = dir.path().join("facebridge_blender.zip");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new("python3")
        .arg(root.join("renderers/blender/build_zip.py"))
        .arg(&zip)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let glb = export(dir.path(), AVATAR);
    let log = take(dir.path());
    let report = dir.path().join("report.json");
    let frames = 60u32;
    let (child, port, lines) = start_blender(
        &b,
        &root.join("tests/blender/addon_check.py"),
        &[
            zip.display().to_string(),
            glb.display().to_string(),
            frames.to_string(),
            report.display().to_string(),
        ],
        Some(dir.path()),
    );
    let obj = dir.path().join("obj");
    let replay = start_replay(&log, port, "points", &obj, AVATAR);
    let (doc, got, frame, want) = finish(child, &lines, replay, &report, &obj);
    assert_eq!(doc["mode"], "points");
    assert!(doc["stats"]["complete"].as_u64().unwrap() >= frames as u64);
    assert!(doc["recorded"].as_u64().unwrap() >= frames as u64);
    // 33 bones × location x, y, z, keyed (plus the head's object keys).
    assert!(doc["fcurves"].as_u64().unwrap() >= 99, "{}", doc["fcurves"]);
    let (worst, size) = compare(&got, &want);
    assert!(
        worst <= TOLERANCE * size,
        "the add-on's baked take ends {worst} m off the bridge's frame {frame}"
    );
}

/// Blender slower than the stream: the add-on's receiver polled `latest_only` (what its timer does
/// when not recording) only after the whole take has arrived decodes just each face's two newest
/// frames — the newest shown is the take's last — and counts every other frame as skipped,
/// instead of working through a backlog seconds deep (seen in Blender's GUI on this 2-core
/// machine: 69 of 2,137 mesh frames shown in 10 s, 5.1 s behind).
#[test]
fn a_live_view_behind_the_stream_shows_the_newest_frame_and_counts_the_rest_skipped() {
    let Some(b) = blender() else { return };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // Few enough mesh frames for the receiver's socket buffer (4 × 82 datagrams).
    for (mode, frames) in [("points", 120u64), ("mesh", 4)] {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("take.pcapng");
        sim_take_with(&log, frames, |c| c.performance.loop_seconds = 4.0);
        let go = dir.path().join("go");
        let report = dir.path().join("report.json");
        let (mut child, port, lines) = start_blender(
            &b,
            &root.join("tests/blender/latest_check.py"),
            &[
                root.join("renderers/blender").display().to_string(),
                go.display().to_string(),
                report.display().to_string(),
            ],
            None,
        );
        let obj = dir.path().join("obj");
        let mut replay = start_replay(&log, port, mode, &obj, AVATAR);
        assert!(wait(&mut replay, Duration::from_secs(60), "replay").success());
        std::fs::write(&go, b"").unwrap();
        let status = wait(&mut child, Duration::from_secs(60), "Blender");
        assert!(
            status.success(),
            "Blender failed: {:?}",
            lines.lock().unwrap()
        );
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        let sent = read_jsonl(&obj.join("frames.jsonl"));
        let last = *sent.keys().max().unwrap();
        let shown: Vec<u32> = doc["shown"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_u64().unwrap() as u32)
            .collect();
        let stats = &doc["stats"];
        assert_eq!(doc["mode"], mode);
        assert_eq!(shown.len(), 2, "{mode}: {doc}");
        assert_eq!(*shown.last().unwrap(), last, "{mode}: {doc}");
        assert_eq!(
            stats["skipped"].as_u64().unwrap() as usize,
            sent.len() - 2,
            "{mode}: {} frames sent, {doc}",
            sent.len()
        );
        assert_eq!(stats["incomplete"], 0, "{mode}: {doc}");
        assert_eq!(stats["no_description"], 0, "{mode}: {doc}");
    }
}
