"""Soak (not a test; prints a table): the whole stack flies a long scenario for an hour.

    python benchmarks/soak.py [--scenario ce-switch-1h] [--minutes 60] [--realtime]
                              [--detect GLR,PCUSUM] [--block 1] [--out out/soak]

Real processes on 127.0.0.1, as ``hoid-fsim stack`` starts them: hub, sim (lockstep as fast as
it goes, or ``--realtime`` at 100 Hz), simulated pilot, monitor, recorder, MAVLink bridge (to a
UDP port this script reads, as a ground station would) and the browser station's server. This
process subscribes to the loop, estimate and alert keys and reports:

- samples lost: sent by the sim, not estimated by the monitor, not in the recording (must be 0);
- every scheduled change alerted exactly once: per change, the raised adaptation alerts of each
  detector whose onset lies between it and the next change, and the ground station's
  STATUSTEXTs (each id raised and settled once);
- resident memory of every process at 5 / 30 / 60 min of flight, and its growth after warm-up;
- sample -> estimate latency p50 / p99 per 5-minute block (both times taken in this process);
- the recording's size and the time ``hoid-fsim report`` and ``hoid-fsim export`` take on it.

``--minutes`` shorter than the scenario flies its first minutes (a derived scenario file in the
output folder, the later changes dropped).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def derived_scenario(name: str, minutes: float, out: Path) -> tuple[str, object]:
    """The scenario, cut to ``minutes`` of flight when shorter (a file in ``out``)."""
    from hoid_fsim.task.scenario import load_scenario

    sc = load_scenario(name)
    seconds = 60.0 * minutes
    if seconds >= sc.duration - 1e-9:
        return name, sc
    text = Path(sc.path).read_text()
    text = re.sub(r"(?m)^duration = .*$", f"duration = {seconds}", text)
    # drop the transitions / events after the end (each table up to the next one)
    blocks = re.split(r"(?m)^(?=\[\[)", text)
    keep = [blocks[0]]
    for b in blocks[1:]:
        m = re.search(r"(?m)^(M|t) = ([0-9.]+)", b)
        t = float(m.group(2)) + (sc.run_in if m and m.group(1) == "M" else 0.0) if m else 0.0
        if t < seconds - 1.0:
            keep.append(b)
    path = out / f"{Path(sc.path).stem}-{minutes:g}min.toml"
    path.write_text("".join(keep))
    return str(path), load_scenario(str(path))


class Listener:
    """This process's view of the bus: arrival times of loop samples and their estimates, and
    every alert."""

    def __init__(self, endpoint: str, station: str, n: int):
        from hoid_fsim.bus.session import open_session

        self.s = open_session("client", connect=[endpoint])
        self.t_loop = np.full(n, np.nan)
        self.t_est = np.full(n, np.nan)
        self.last_t = 0.0
        self.alerts: list[dict] = []
        self.lock = threading.Lock()
        self.subs = [
            self.s.declare_subscriber(f"hoid/{station}/loop", self._loop),
            self.s.declare_subscriber(f"hoid/{station}/loops", self._loops),
            self.s.declare_subscriber(f"hoid/{station}/estimate", self._est),
            self.s.declare_subscriber(f"hoid/{station}/alert", self._alert),
        ]

    def _loop(self, sample):
        now = time.monotonic()
        m = json.loads(sample.payload.to_bytes())
        k = m["seq"]
        if 0 <= k < self.t_loop.size:
            self.t_loop[k] = now
        self.last_t = m["t"]

    def _loops(self, sample):  # a sim with --block: several samples, each at the block's arrival
        now = time.monotonic()
        m = json.loads(sample.payload.to_bytes())
        for k in m["seqs"]:
            if 0 <= k < self.t_loop.size:
                self.t_loop[k] = now
        self.last_t = m["t"][-1]

    def _est(self, sample):
        now = time.monotonic()
        m = json.loads(sample.payload.to_bytes())
        k = m["sample"]
        if 0 <= k < self.t_est.size:
            self.t_est[k] = now

    def _alert(self, sample):
        with self.lock:
            self.alerts.append(json.loads(sample.payload.to_bytes()))

    def close(self):
        for s in self.subs:
            s.undeclare()
        self.s.close()


def ground_station(port: int, stop: threading.Event, texts: list):
    """STATUSTEXTs arriving at ``port`` (the bridge's udpout), as MAVProxy would show them."""
    from pymavlink import mavutil

    os.environ.setdefault("MAVLINK20", "1")
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    while not stop.is_set():
        m = c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if m is not None:
            texts.append((m.severity, m.text))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="ce-switch-1h")
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--realtime", action="store_true")
    ap.add_argument("--block", type=int, default=1, help="the sim's --block (samples per loop message)")
    ap.add_argument("--engine", default=None, help="CE engine (default the scenario's: JSBSim)")
    ap.add_argument("--detect", default="GLR,PCUSUM")
    ap.add_argument("--subject", type=int, default=1)
    ap.add_argument("--seed", type=int, default=301)
    ap.add_argument("--out", default="out/soak")
    a = ap.parse_args()
    sys.path.insert(0, str(HERE.parent))
    from hoid_fsim.nodes.stack import Stack, free_port, query_status, wait_port
    from hoid_fsim.task.expect import change_times

    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    (out / "bus.jsonl").unlink(missing_ok=True)
    scen, sc = derived_scenario(a.scenario, a.minutes, out)
    n = sc.n_samples
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        mav_port = s.getsockname()[1]
    web = f"127.0.0.1:{free_port()}"
    st = Stack(out, endpoint, "s1")
    stop = threading.Event()
    texts: list = []
    gs = threading.Thread(target=ground_station, args=(mav_port, stop, texts), daemon=True)
    gs.start()
    mem: list[tuple[float, dict]] = []  # (flight time, {process: MB})
    t0 = time.perf_counter()
    lst = None
    try:
        st.spawn("hub", "hub")
        if not wait_port("127.0.0.1", port):
            raise RuntimeError("hub did not start")
        lst = Listener(endpoint, "s1", n)
        st.spawn("monitor", "monitor", "--detect", a.detect)
        st.spawn("recorder", "recorder", "--station", "s1", "--out", str(out))
        st.spawn(
            "pilot", "pilot", scen, "--station", "s1", "--seed", str(a.seed), "--subject", str(a.subject)
        )
        st.spawn("bridge", "bridge", "--station", "s1", "--mavlink", f"udpout:127.0.0.1:{mav_port}")
        st.spawn("station", "station", "--listen", web)
        sim_args = [
            scen,
            "--station",
            "s1",
            "--wait-for",
            "pilot,monitor,recorder,bridge",
            "--wait-timeout",
            "120",
        ]
        if a.engine:
            sim_args += ["--engine", a.engine]
        if a.realtime:
            sim_args += ["--realtime"]
        if a.block != 1:
            sim_args += ["--block", str(a.block)]
        sim = st.spawn("sim", "sim", *sim_args)
        print(f"soak: {sc.name}, {n} samples ({a.minutes:g} min of flight), "
              f"{'realtime' if a.realtime else 'lockstep'}; logs in {out / 'logs'}", flush=True)  # fmt: skip
        next_print = 0.0
        while sim.poll() is None:
            time.sleep(2.0)
            ft = lst.last_t
            mem.append((ft, {k: rss_mb(p.pid) for k, p in st.procs.items()} | {"soak": rss_mb(os.getpid())}))
            if ft >= next_print:
                rss = " ".join(f"{k} {v:.0f}" for k, v in mem[-1][1].items())
                print(f"  flight {ft / 60:5.1f} min, wall {time.perf_counter() - t0:6.0f} s, RSS [MB] {rss}",
                      flush=True)  # fmt: skip
                next_print += 300.0
        sim_out = sim.stdout.read() if sim.stdout else ""
        sim_stats = json.loads(sim_out.strip().splitlines()[-1])
        status = None
        for _ in range(150):  # the monitor drains its queue
            status = query_status(endpoint, "s1")
            if status and status.get("last_seq") == sim_stats["samples"] - 1:
                break
            time.sleep(0.2)
        time.sleep(1.0)  # the bridge and the recorder receive the last messages
        wall = time.perf_counter() - t0
    finally:
        codes = st.shutdown()
        stop.set()
        if lst is not None:
            lst.close()
    report(a, sc, out, sim_stats, status, lst, mem, texts, codes, wall, change_times(sc))
    return 0


def report(a, sc, out, sim_stats, status, lst, mem, texts, codes, wall, changes) -> None:
    n_sent = int(sim_stats["samples"])
    est_rx = int(np.isfinite(lst.t_est[:n_sent]).sum())
    rec_rows = sum(1 for _ in open(out / "recording.csv")) - 1 if (out / "recording.csv").exists() else -1
    print(f"\nsoak {sc.name}: {n_sent} samples in {wall:.0f} s wall "
          f"({n_sent * sc.dt / wall:.1f}x realtime), exit codes {codes}")  # fmt: skip
    print(f"samples lost: monitor accepted {status['accepted']} of {n_sent} (missing {status['missing']}, "
          f"rejected {sum(status['rejected'].values())}); estimates received here {est_rx}; "
          f"recording rows {rec_rows}")  # fmt: skip
    # alerts per change
    raised = [m for m in lst.alerts if m.get("kind") == "adaptation" and m.get("state", "raised") == "raised"]
    settled = [m for m in lst.alerts if m.get("kind") == "adaptation" and m.get("state") == "settled"]
    c = np.array(changes)
    for det in sorted({m["detector"] for m in raised} | set(a.detect.split(","))):
        td = np.array([m["t_d"] for m in raised if m["detector"] == det])
        per = [int(np.sum((td > x) & (td <= y))) for x, y in zip(c, np.r_[c[1:], np.inf])]
        before = int(np.sum(td <= c[0])) if c.size else td.size
        once = sum(1 for k in per if k == 1)
        print(f"  {det:8s}: {td.size} raised, {len([m for m in settled if m['detector'] == det])} settled; "
              f"changes alerted exactly once {once}/{c.size}, none {per.count(0)}, more than once "
              f"{sum(1 for k in per if k > 1)}; before the first change {before}")  # fmt: skip
    ids = [m["id"] for m in raised]
    print(f"  alert ids unique: {len(ids) == len(set(ids))}; ground station STATUSTEXT: "
          f"{sum(1 for s, t in texts if 'settled' not in t and 'adaptation' in t)} raised, "
          f"{sum(1 for s, t in texts if 'settled' in t)} settled, {len(texts)} in all "
          f"({sorted({t.split(': ', 1)[-1][:30] for s, t in texts if 'adaptation' not in t})})")  # fmt: skip
    # memory
    minutes = sc.duration / 60.0
    # after a 5 min warm-up (shorter flights: a twelfth), at half time and at the end
    warm = 5.0 if minutes >= 10 else round(minutes / 12, 1)
    marks = [5, 30, 60] if minutes >= 60 else [warm, round(minutes / 2, 1), round(minutes, 1)]
    procs = list(mem[-1][1]) if mem else []
    print(f"resident memory [MB] at {' / '.join(f'{m:g} min' for m in marks)} of flight; "
          f"growth from the first mark to the last:")  # fmt: skip
    for p in procs:
        vals = []
        live = [(ft, v[p]) for ft, v in mem if np.isfinite(v.get(p, np.nan))]  # while it ran
        for m in marks:
            k = int(np.argmin([abs(ft - 60 * m) for ft, _ in live])) if live else -1
            vals.append(live[k][1] if live else float("nan"))
        g = 100.0 * (vals[-1] - vals[0]) / vals[0] if vals and vals[0] > 0 else float("nan")
        print(f"  {p:9s} " + " / ".join(f"{v:7.1f}" for v in vals) + f"   {g:+6.1f} %")
    # latency per 5-minute block
    lat = (lst.t_est[:n_sent] - lst.t_loop[:n_sent]) * 1e3
    blk = int(round(300.0 / sc.dt))
    print("sample -> estimate latency [ms] per 5-minute block (p50 / p99):")
    rows = []
    for b in range(0, n_sent, blk):
        x = lat[b : b + blk]
        x = x[np.isfinite(x)]
        if x.size:
            rows.append(f"{b * sc.dt / 60:4.0f}-{min(n_sent, b + blk) * sc.dt / 60:.0f} min "
                        f"{np.percentile(x, 50):6.2f} / {np.percentile(x, 99):6.2f}")  # fmt: skip
    print("  " + "\n  ".join(rows))
    size = (out / "bus.jsonl").stat().st_size / 1e6
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "report", str(out / "bus.jsonl"), "--out",
                        str(out / "report"), "--json"], capture_output=True, text=True)  # fmt: skip
    t_rep = time.perf_counter() - t
    t = time.perf_counter()
    r2 = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "export", str(out), "--mat",
                         str(out / "soak.mat")], capture_output=True, text=True)  # fmt: skip
    t_exp = time.perf_counter() - t
    print(f"recording: bus.jsonl {size:.0f} MB; hoid-fsim report {t_rep:.1f} s (exit {r.returncode}), "
          f"export --mat {t_exp:.1f} s (exit {r2.returncode})")  # fmt: skip
    if r.returncode or r2.returncode:
        print((r.stderr + r2.stderr)[-800:])


if __name__ == "__main__":
    raise SystemExit(main())
