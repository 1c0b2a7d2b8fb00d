#!/usr/bin/env python3
"""Issue #13's scenario, measured as a user would: the bundled NatNet simulator and
`facebridge run --out jsonl:...` as two processes on loopback, then the JSON lines read back.

    cargo build --release --bins
    python3 scripts/faults_scenario.py            # NatNet 3.1 unicast, 240 Hz, 12 s, restart at 5 s

The simulator (`facebridge-sim natnet --unicast --faults --restart-every 5`) injects 10 % loss,
5 % duplicated, 5 % reordered, 2 % garbage and 2 % truncated datagrams and restarts (clients
forgotten, frame numbers from 0) after 5 s; its last lines say what it really sent: frames sent
intact and malformed datagrams sent. The script checks the four goals of #13's "Done when":

* no duplicate or backward frame at the sink within a server session (a session starts where
  the frame numbers jump back by more than 120, the client's restart rule);
* every malformed datagram counted where the user looks: the bridge's periodic statistics line
  and its final summary show `malformed` equal to the malformed datagrams the simulator sent,
  less what the kernel dropped (UDP receive-buffer errors of /proc/net/snmp during the run);
* at least 97 % of the frames sent intact reach the sink;
* after the restart, frames again within 0.5 s of the restarted server's first frame: the
  restarted server numbers frames from 0 at the restart, so the first frame number the sink
  sees in the new session over the rate is the time from the restart to the first new frame
  the bridge could deliver (the restarted server streams to the bridge only once it has
  connected again).

Standard library only; exit code 0 when every goal is met, 1 otherwise. Stdlib only so it
runs wherever the binaries do.
"""

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def udp_rcvbuf_errors():
    """The kernel's UDP receive-buffer errors so far (all sockets of the machine)."""
    try:
        lines = [l.split() for l in open("/proc/net/snmp") if l.startswith("Udp:")]
        head, vals = lines[0], lines[1]
        return int(vals[head.index("RcvbufErrors")])
    except (OSError, ValueError, IndexError):
        return 0


def sessions(frames, jump=120):
    """Splits the sink's frame numbers into server sessions (a jump back by more than `jump`)."""
    out, cur, top = [], [], None
    for n in frames:
        if top is not None and top - n > jump:
            out.append(cur)
            cur, top = [], None
        cur.append(n)
        top = n if top is None else max(top, n)
    if cur:
        out.append(cur)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin-dir", default="target/release")
    ap.add_argument("--seconds", type=float, default=12.0, help="simulator run time")
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--restart-every", type=float, default=5.0)
    ap.add_argument("--natnet-version", default="3.1")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep", help="keep the JSON lines and logs in this directory")
    a = ap.parse_args()

    sim = os.path.join(a.bin_dir, "facebridge-sim")
    bridge = os.path.join(a.bin_dir, "facebridge")
    work = a.keep or tempfile.mkdtemp(prefix="fb-scenario-")
    os.makedirs(work, exist_ok=True)
    jsonl = os.path.join(work, "frames.jsonl")
    cmd_port, data_port = free_port(), free_port()
    sim_cmd = [sim, "natnet", "--unicast", "--natnet-version", a.natnet_version,
               "--rate", str(a.rate), "--command-port", str(cmd_port),
               "--data-port", str(data_port), "--faults", "--restart-every",
               str(a.restart_every), "--seed", str(a.seed), "--duration", str(a.seconds)]
    run_cmd = [bridge, "run", "--server", f"127.0.0.1:{cmd_port}", "--local", "127.0.0.1",
               "--unicast", "--out", f"jsonl:{jsonl}", "--duration", str(a.seconds + 1.5)]
    print("simulator:", " ".join(sim_cmd))
    print("bridge:   ", " ".join(run_cmd))
    drops_before = udp_rcvbuf_errors()
    sim_p = subprocess.Popen(sim_cmd, stderr=subprocess.PIPE, text=True)
    time.sleep(0.3)
    run_p = subprocess.Popen(run_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sim_err = sim_p.communicate(timeout=a.seconds + 30)[1]
    run_out, run_err = run_p.communicate(timeout=a.seconds + 30)
    drops = udp_rcvbuf_errors() - drops_before
    for name, text in (("sim.log", sim_err), ("run.out", run_out), ("run.err", run_err)):
        with open(os.path.join(work, name), "w") as f:
            f.write(text)

    m = re.search(r"faults injected: (\d+) lost, (\d+) duplicated, (\d+) reordered, (\d+) "
                  r"garbage, (\d+) truncated, (\d+) restarts; (\d+) frames sent intact, (\d+) "
                  r"malformed datagrams sent", sim_err)
    if not m:
        sys.exit(f"no fault summary from the simulator:\n{sim_err}")
    lost, dup, reord, garbage, trunc, restarts, intact, malformed_sent = map(int, m.groups())
    final = next((l for l in run_out.splitlines() if l.startswith("final: received")), "")
    periodic = [l for l in run_err.splitlines() if "fps |" in l]

    def malformed_of(line):
        mm = re.search(r"malformed (\d+)", line)
        return int(mm.group(1)) if mm else None

    frames = [json.loads(l)["frame"] for l in open(jsonl)]
    ss = sessions(frames)
    dups = backs = 0
    for s in ss:
        seen, top = set(), None
        for n in s:
            if n in seen:
                dups += 1
            elif top is not None and n < top:
                backs += 1
            seen.add(n)
            top = n if top is None else max(top, n)
    delivered = sum(len(set(s)) for s in ss)
    recovery = [min(s[:50]) / a.rate for s in ss[1:]]

    print(f"simulator: {lost} lost, {dup} duplicated, {reord} reordered, {garbage} garbage, "
          f"{trunc} truncated, {restarts} restarts; {intact} frames sent intact, "
          f"{malformed_sent} malformed datagrams sent")
    print(f"kernel UDP receive-buffer drops during the run: {drops}")
    print(f"periodic line (last): {periodic[-1] if periodic else '(none)'}")
    print(f"final: {final}")
    print(f"sink: {len(frames)} frames in {len(ss)} sessions, {dups} duplicates, "
          f"{backs} backward")
    share = delivered / max(intact, 1)
    print(f"delivered {delivered} of {intact} intact frames ({100 * share:.1f} %)")
    print("frames again after each restart within: "
          + ", ".join(f"{r:.3f} s" for r in recovery))

    mf, mp = malformed_of(final), malformed_of(periodic[-1]) if periodic else None
    goals = [
        ("no duplicate or backward frame at the sink", dups == 0 and backs == 0),
        ("malformed counted in the final summary",
         mf is not None and mf <= malformed_sent <= mf + drops),
        ("malformed counted in the periodic line", mp is not None and mp > 0),
        (">= 97 % of intact frames delivered", share >= 0.97),
        ("a new session after every restart", len(ss) == restarts + 1),
        ("frames again within 0.5 s of each restart",
         len(recovery) == restarts and all(r <= 0.5 for r in recovery)),
    ]
    for name, ok in goals:
        print(f"{'PASS' if ok else 'FAIL'}: {name}")
    print(f"(files in {work})")
    sys.exit(0 if all(ok for _, ok in goals) else 1)


if __name__ == "__main__":
    main()
