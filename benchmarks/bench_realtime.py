"""Realtime loop jitter with a human display running (issue #8): hub, monitor, recorder, the
display node (SDL dummy video driver, 60 fps, stick at 100 Hz) and the sim in ``--realtime``
as separate processes on this machine. Prints the tick period's percentiles and a histogram of
its deviation from 10 ms, for: the loop alone (sim + hub), with the display and the other
nodes, and the same with ``--rt-priority`` (SCHED_FIFO) when the machine allows it.

    python benchmarks/bench_realtime.py [--seconds 30] [--engine jsbsim]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from busutil import short_scenario

from hoid_fsim.nodes.stack import NODE_CMD, free_port, wait_port

SCEN = """name = "BENCH-RT"
condition = "TV12F"
[run]
dt = 0.01
run_in = 1.0
T_m = {T}
[forcing]
shift = 10.5
[ce]
Kc1 = 90.0
wc1 = 6.0
Kc2 = 30.0
wc2 = 0.2
G = 100.0
M = {M}
"""
EDGES = [-np.inf, -2, -1, -0.5, -0.2, -0.1, 0.1, 0.2, 0.5, 1, 2, np.inf]


def spawn(*args, cpu=None):
    e = dict(os.environ, PYTHONUNBUFFERED="1", SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    pre = ["taskset", "-c", str(cpu)] if cpu is not None else []
    return subprocess.Popen(
        [*pre, *NODE_CMD, *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=e,
        text=True,
    )


def one(tmp: Path, seconds: float, engine: str, display: bool, prio: int, pin: bool = False) -> np.ndarray:
    other, mine = (0, 1) if pin else (None, None)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sc = tmp / "bench.toml"
    sc.write_text(short_scenario("BENCH-RT", T_m=seconds, M=seconds / 2))
    procs = [spawn("hub", "--listen", ep, cpu=other)]
    assert wait_port("127.0.0.1", port)
    wait = []
    if display:
        procs.append(spawn("monitor", "--connect", ep, cpu=other))
        procs.append(spawn("recorder", "--connect", ep, "--out", tmp / "rec", "--exit-on-end", cpu=other))
        procs.append(spawn("display", "--connect", ep, cpu=other))
        wait = ["monitor", "recorder", "display"]
    per = tmp / "periods.txt"
    args = [
        "sim",
        sc,
        "--connect",
        ep,
        "--realtime",
        "--engine",
        engine,
        "--periods",
        per,
        "--wait-for",
        ",".join(wait),
        "--wait-timeout",
        "60",
    ]
    if prio:
        args += ["--rt-priority", prio]
    sim = spawn(*args, cpu=mine)
    sim.communicate(timeout=seconds + 120)
    for p in procs[::-1]:
        p.terminate()
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
    return np.loadtxt(per)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--engine", default="jsbsim", choices=("jsbsim", "native"))
    a = ap.parse_args()
    rows = []
    # the machine's floor: a bare Python timer loop (the sim's own sleep_until), nothing else
    from hoid_fsim.nodes.base import sleep_until

    t0, prev, bare = time.perf_counter(), None, []
    for i in range(int(a.seconds * 100)):
        now = sleep_until(t0 + i * 0.01)
        if prev is not None:
            bare.append((now - prev) * 1e3)
        prev = now
    bare = np.array(bare)
    dev = bare - 10.0
    rows.append(("bare timer loop (no bus)", bare, np.histogram(dev, bins=EDGES)[0]))
    print(
        f"{'bare timer loop (no bus)':38s} n={bare.size}  p50 {np.percentile(bare, 50):.3f}  "
        f"p99 {np.percentile(bare, 99):.3f}  max {bare.max():.3f} ms   |dev| p99 "
        f"{np.percentile(np.abs(dev), 99):.3f} ms",
        flush=True,
    )
    with tempfile.TemporaryDirectory() as td:
        for label, disp, prio, pin in (
            ("loop alone", False, 0, False),
            ("with display + nodes", True, 0, False),
            ("with display + nodes, SCHED_FIFO 50", True, 50, False),
            ("display + nodes on CPU 0, sim on CPU 1", True, 0, True),
            ("... and SCHED_FIFO 50", True, 50, True),
        ):
            p = one(Path(td), a.seconds, a.engine, disp, prio, pin)
            dev = p - 10.0
            h, _ = np.histogram(dev, bins=EDGES)
            rows.append((label, p, h))
            print(
                f"{label:38s} n={p.size}  p50 {np.percentile(p, 50):.3f}  p99 {np.percentile(p, 99):.3f}  "
                f"max {p.max():.3f} ms   |dev| p99 {np.percentile(np.abs(dev), 99):.3f} ms",
                flush=True,
            )
    print("\nhistogram of the tick period's deviation from 10 ms [ms]:")
    names = [f"{lo:g}..{hi:g}" for lo, hi in zip(EDGES[:-1], EDGES[1:])]
    print(f"{'':38s}" + "".join(f"{n:>10s}" for n in names))
    for label, _, h in rows:
        print(f"{label:38s}" + "".join(f"{v:10d}" for v in h))
    return 0


if __name__ == "__main__":
    sys.exit(main())
