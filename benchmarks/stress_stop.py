"""Stress test of stopping nodes after a hub restart (prints figures; not a test).

    python benchmarks/stress_stop.py [--runs 50] [--nodes bridge,monitor] [--down 2.5]

Each run, on 127.0.0.1: a hub; the chosen nodes connected to it as real processes; the hub
SIGKILLed, down for ``--down`` s and started again; once every node's liveliness token is back,
a SIGTERM to each node. It reports, per node, how long the node took to exit, its exit codes, and
every hang (still running 10 s after the SIGTERM): the node is then sent SIGUSR1, so that its
stderr holds every thread's stack, which this script prints, and only then SIGKILLed.

The same loop found the stop request lost in ``queue.SimpleQueue.get(timeout)`` (see
``hoid_fsim.nodes.base.inbox``): 17 hangs of the bridge in 145 runs before the fix, 0 in 180
after; this script, with that queue put back, caught 1 in 25. A rare hang needs many runs, and
more of them show up on a loaded machine (run the test suite alongside).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))


def udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def node_args(kind: str, endpoint: str) -> list[str]:
    if kind == "bridge":  # its datagrams go to a loopback port nobody reads
        return [
            "bridge",
            "--connect",
            endpoint,
            "--station",
            "s1",
            "--mavlink",
            f"udpout:127.0.0.1:{udp_port()}",
        ]
    if kind == "monitor":
        return ["monitor", "--connect", endpoint]
    raise SystemExit(f"--nodes: unknown node {kind!r} (bridge, monitor)")


def alive(session, kind: str, timeout: float) -> bool:
    from hoid_fsim.bus import keys

    key = keys.node_token("s1" if kind == "bridge" else keys.ANY_STATION, kind)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if [r for r in session.liveliness().get(key, timeout=0.5) if r.ok]:
            return True
        time.sleep(0.1)
    return False


def one_run(kinds, down: float, grace: float = 10.0) -> dict:
    from busutil import Hub, node

    from hoid_fsim.bus.session import open_session

    hub = Hub()
    logs = {k: tempfile.TemporaryFile(mode="w+") for k in kinds}
    procs = {k: node(*node_args(k, hub.endpoint), log=logs[k]) for k in kinds}
    out = {}
    try:
        s = open_session("client", connect=[hub.endpoint])
        ready = all(alive(s, k, 30) for k in kinds)
        s.close()
        if not ready:
            raise RuntimeError("a node did not come up")
        hub.kill()
        time.sleep(down)
        hub.start()
        s = open_session("client", connect=[hub.endpoint])
        back = {k: alive(s, k, 30) for k in kinds}
        s.close()
        t0 = time.monotonic()
        for p in procs.values():
            p.terminate()
        for k, p in procs.items():
            try:
                p.wait(max(0.0, grace - (time.monotonic() - t0)))
                out[k] = {"rc": p.returncode, "stop_s": time.monotonic() - t0, "back": back[k]}
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGUSR1)
                time.sleep(0.5)
                p.kill()
                p.wait()
                logs[k].seek(0)
                out[k] = {"rc": "hang", "stop_s": None, "back": back[k], "stacks": logs[k].read()[-6000:]}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        hub.kill()
        for f in logs.values():
            f.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--nodes", default="bridge,monitor", help="bridge, monitor (comma-separated)")
    ap.add_argument("--down", type=float, default=2.5, help="seconds the hub stays down")
    a = ap.parse_args()
    kinds = [k.strip() for k in a.nodes.split(",") if k.strip()]
    for k in kinds:
        node_args(k, "tcp/127.0.0.1:1")  # an unknown name fails before any process starts
    rows = {k: [] for k in kinds}
    for i in range(a.runs):
        res = one_run(kinds, a.down)
        line = []
        for k, r in res.items():
            rows[k].append(r)
            if r["rc"] == "hang":
                line.append(f"{k} HANG")
                print(f"--- run {i + 1}: {k} still running 10 s after SIGTERM; its stacks:\n{r['stacks']}")
            else:
                line.append(f"{k} rc {r['rc']} in {r['stop_s']:.2f} s")
        print(f"run {i + 1}/{a.runs}: " + ", ".join(line), flush=True)
    print()
    for k, rs in rows.items():
        t = np.array([r["stop_s"] for r in rs if r["stop_s"] is not None])
        codes = {}
        for r in rs:
            codes[str(r["rc"])] = codes.get(str(r["rc"]), 0) + 1
        hangs = codes.get("hang", 0)
        back = sum(r["back"] for r in rs)
        print(
            f"{k:8s}: {len(rs)} runs, {hangs} hangs, exit codes {codes}, token back after the "
            f"restart in {back}/{len(rs)}"
            + (f", stop p50 {np.median(t):.2f} s, max {t.max():.2f} s" if t.size else "")
        )
    return 1 if any(r["rc"] == "hang" for rs in rows.values() for r in rs) else 0


if __name__ == "__main__":
    sys.exit(main())
