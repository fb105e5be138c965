"""Helpers for bus tests: real hubs and nodes as processes on 127.0.0.1, a listening client."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time

from hoid_fsim.nodes.stack import NODE_CMD, free_port, wait_port


def node(*args, log=None) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [*NODE_CMD, *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=log or subprocess.DEVNULL,
        env=env,
        text=True,
    )


class Hub:
    def __init__(self, port: int | None = None, config=None):
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.config = config
        self.start()

    def start(self):
        args = ["hub", "--listen", self.endpoint] if self.config is None else ["hub", "--config", self.config]
        self.proc = node(*args)
        assert wait_port("127.0.0.1", self.port), "hub did not start"

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def stop(*procs, timeout=10):
    """SIGTERM, and a SIGKILL for a node still running ``timeout`` s later, after a SIGUSR1 that
    makes it print its threads' stacks to its stderr (the evidence of where it hung)."""
    for p in procs:
        if p is not None and p.poll() is None:
            p.terminate()
    for p in procs:
        if p is None:
            continue
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGUSR1)
            time.sleep(0.5)
            p.kill()
            p.wait()


class Listener:
    """A client session collecting (monotonic time, key, message) on a key expression."""

    def __init__(self, endpoint: str, key_expr: str, config=None):
        from hoid_fsim.bus.session import open_session

        self.session = open_session("client", connect=None if config else [endpoint], config_file=config)
        self.items: list[tuple[float, str, dict]] = []
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber(key_expr, self._cb)

    def _cb(self, sample):
        try:
            msg = json.loads(sample.payload.to_bytes())
        except ValueError:
            msg = {"raw": sample.payload.to_bytes()}
        with self.lock:
            self.items.append((time.monotonic(), str(sample.key_expr), msg))

    def messages(self, topic=None, kind=None):
        with self.lock:
            it = list(self.items)
        return [
            (t, m)
            for t, k, m in it
            if (topic is None or k.endswith("/" + topic)) and (kind is None or m.get("kind") == kind)
        ]

    def wait(self, pred, timeout=10.0):
        return wait_for(pred, timeout)

    def close(self):
        self.session.close()


def wait_for(pred, timeout=10.0):
    """``pred()`` polled every 20 ms until it is true or ``timeout`` s pass; its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r = pred()
        if r:
            return r
        time.sleep(0.02)
    return pred()


#: a sim stand-in (``python -c SENDER ENDPOINT STATIONS TESTS_DIR [BLOCK|DROP]``): each station's
#: loop samples at 100 Hz, real e, u of a gain-step pilot, until it is stopped
SENDER = r"""
import sys, time
sys.path.insert(0, sys.argv[3])
import zenoh
from busutil import gain_steps
from hoid_fsim.bus.schema import encode, make
from hoid_fsim.bus.session import open_session
stations = sys.argv[2].split(",")
e, u = gain_steps(60000, seed=2)
s = open_session("client", connect=[sys.argv[1]])
cc = getattr(zenoh.CongestionControl, sys.argv[4] if len(sys.argv) > 4 else "BLOCK")
pubs = [s.declare_publisher(f"hoid/{st}/loop", congestion_control=cc) for st in stations]
t0 = time.time()
for i in range(10**9):
    left = t0 + i * 0.01 - time.time()
    if left > 0:
        time.sleep(left)
    for k, p in enumerate(pubs):
        j = (i + 97 * k) % 60000
        p.put(encode(make("hoid.loop", i, "run1", t=i * 0.01, e=float(e[j]), u=float(u[j]))))
"""


def status(session, station="s1", timeout=2.0):
    from hoid_fsim.bus import keys

    for r in session.get(keys.status_key(station), timeout=timeout):
        if r.ok is not None:
            return json.loads(r.ok.payload.to_bytes())
    return None


def gain_steps(n: int = 12000, seed: int = 5):
    """``(e, u)`` at 100 Hz of an ARX(2,2) stream (delay 28 samples) whose gain is x3 from 40 s
    and back at 80 s: two changes a re-arming detector alerts."""
    import numpy as np

    rng = np.random.default_rng(seed)
    e = rng.normal(size=n)
    gain = np.where((np.arange(n) // 4000) % 2 == 0, 0.05, 0.15)
    u = np.zeros(n)
    for i in range(30, n):
        u[i] = 1.5 * u[i - 1] - 0.6 * u[i - 2] + gain[i] * (e[i - 28] + 0.6 * e[i - 29])
    return e, u + 0.002 * rng.normal(size=n)


def short_scenario(name: str = "SHORT-TV", tv: bool = True, T_m: float = 6.0, M: float = 3.0) -> str:
    """A short scenario for bus tests (1 s run-in): TV12F-like with the change at window time
    ``M``, or TI1-like (``tv=False``)."""
    ce = f"Kc2 = 30.0\nwc2 = 0.2\nG = 100.0\nM = {M}\n" if tv else ""
    return (
        f'name = "{name}"\ncondition = "{"TV12F" if tv else "TI1"}"\n'
        f"[run]\ndt = 0.01\nrun_in = 1.0\nT_m = {T_m}\n[forcing]\nshift = 10.5\n"
        f"[ce]\nKc1 = 90.0\nwc1 = 6.0\n{ce}"
    )


def under_signal_pressure(wait, stop, rescue, n_stop: int = 50, limit: float = 10.0):
    """Run ``wait()`` in this (the main) thread while SIGALRM interrupts it every 7 ms and a busy
    thread holds the GIL in 5 ms slices (as zenoh's callback threads do); the ``n_stop``-th signal
    calls ``stop()``. If ``wait`` has not returned ``limit`` s later, ``rescue()`` wakes it, so that
    a failing node cannot hang the suite. Returns (signals seen, rescued?, what ``wait`` returned)."""
    n, done, rescued = [0], threading.Event(), []

    def on_alarm(*_):
        n[0] += 1
        if n[0] == n_stop:
            stop()

    def busy():
        while not done.is_set():
            pass

    def watch():
        if not done.wait(limit):
            rescued.append(True)
            rescue()

    threads = [threading.Thread(target=f, daemon=True) for f in (busy, watch)]
    prev = signal.signal(signal.SIGALRM, on_alarm)
    for t in threads:
        t.start()
    signal.setitimer(signal.ITIMER_REAL, 0.007, 0.007)
    try:
        out = wait()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        done.set()
        time.sleep(0.05)  # a SIGALRM still in flight meets our handler, not the default (exit)
        signal.signal(signal.SIGALRM, prev)
        for t in threads:
            t.join()
    return n[0], bool(rescued), out
