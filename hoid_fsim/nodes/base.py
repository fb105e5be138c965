"""What every node shares: its session, publishers with sequence numbers, its liveliness token,
and a stop flag set by SIGINT / SIGTERM (no numerics here)."""

from __future__ import annotations

import contextlib
import gc
import queue
import signal
import sys
import threading
import time

from ..bus import keys
from ..bus.schema import encode, encoding_for, make

GC_GEN0 = 50_000  # net new container objects before a young collection (CPython's default: 700)


RECLAIM_S = 600.0  # how often the frozen objects are collected once: a cycle lives at most this long


def steady_gc() -> None:
    """Garbage collection for a node that serves many messages per second for hours: call it
    once its start-up is done, then :func:`freeze_survivors` on every tick.

    The cycle collector's full collections scan every object that has survived two younger
    ones; at 1000 stations that is the stations' state, and a full collection took 85-250 ms
    of the monitor's one thread (its p99 latency, measured in docs/scaling.md). So what exists
    now (modules, compiled kernels, the warm-up's state) is frozen (``gc.freeze()``: not
    scanned again), and a young generation of ``GC_GEN0`` objects instead of 700 lets one
    advance's thousands of message dicts die before a collection sees them. Reference counting
    still frees every object, frozen or not. A reference cycle is reclaimed by a young
    collection before the tick that freezes it, or else by the full collection of every object
    that runs once each ``RECLAIM_S`` (one pause of that length in ten minutes; the monitor
    makes no cycles in its steady state: tests/test_bank.py, and the soak's memory in
    docs/bus.md)."""
    global _steady, _reclaimed
    _steady, _reclaimed = True, time.monotonic()
    gc.freeze()
    _, g1, g2 = gc.get_threshold()
    gc.set_threshold(GC_GEN0, g1, g2)


_steady = False  # steady_gc() was called in this process (a node's command, not a test)
_reclaimed = 0.0  # monotonic time of the last full collection of the frozen objects


def freeze_survivors(now: float) -> None:
    """After :func:`steady_gc`: freeze what has survived since the last call (O(1)), and once
    every ``RECLAIM_S`` (``now``: ``time.monotonic()``) collect everything first."""
    global _reclaimed
    if not _steady:
        return
    if now - _reclaimed >= RECLAIM_S:
        _reclaimed = now
        gc.unfreeze()
        gc.collect()
    gc.freeze()


def stop_on_signals(stop: threading.Event) -> None:
    """SIGINT / SIGTERM set ``stop`` (main thread only): how every node process is asked to stop
    cleanly."""

    def handler(signum, frame):
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, handler)


@contextlib.contextmanager
def run_node(name: str, stop: threading.Event, *closers, report=None, guard: float = 5.0):
    """The life of one node process around its ``with`` body: SIGINT / SIGTERM set ``stop``;
    on the way out (normal, stopped or failed) the :func:`exit_guard`, the one-line ``report()``
    on stderr, then each closer called in order (the node, then its session)."""
    stop_on_signals(stop)
    try:
        yield
    finally:
        exit_guard(name, guard)
        if report is not None:
            print(f"[{name}] {report()}", file=sys.stderr, flush=True)
        for close in closers:
            close()


def exit_guard(name: str, seconds: float = 5.0) -> None:
    """After a stop request: if the clean-up (zenoh's session close, mostly) has not finished in
    ``seconds``, say so and leave with status 3 rather than hang.

    Two layers: a Python timer (status 3), and, one second later, faulthandler's C watchdog,
    which needs no GIL: it prints every thread's stack to stderr (the evidence for a root cause)
    and exits with status 1. It is a safety net, not the fix for any known hang."""
    import faulthandler
    import os
    import sys

    def force():
        print(
            f"[{name}] clean-up still running after {seconds:.0f} s: exiting anyway",
            file=sys.stderr,
            flush=True,
        )
        os._exit(3)

    t = threading.Timer(seconds, force)
    t.daemon = True
    t.start()
    try:
        faulthandler.dump_traceback_later(seconds + 1.0, exit=True, file=sys.stderr)
    except (ValueError, OSError, AttributeError):  # no usable stderr: the timer alone
        pass


def inbox() -> queue.Queue:
    """The FIFO a node's bus callbacks fill and its main loop waits on with a timeout.

    A ``queue.Queue``, not a ``queue.SimpleQueue``: on CPython 3.7-3.12, ``SimpleQueue.get(timeout=t)``
    blocks for good when a signal interrupts the wait and the GIL comes back after the deadline
    (the time left goes negative, and its C loop takes that as "no timeout"; fixed in 3.13): a
    SIGTERM landing in a short wait can leave a node hanging until a SIGKILL. ``Queue.get``
    recomputes its deadline correctly (test: tests/test_bridge.py, stops while signals keep
    interrupting its wait)."""
    return queue.Queue()


def undeclare(*entities) -> None:
    """Undeclare zenoh subscribers, publishers, tokens... ignoring those already gone (the
    session may be closed)."""
    for e in entities:
        if e is None:
            continue
        try:
            e.undeclare()
        except Exception:
            pass


class Outlet:
    """A publisher on one key for one schema; numbers its messages ``seq = 0, 1, ...``."""

    def __init__(self, session, key: str, schema: str, block: bool = True):
        import zenoh

        self.key, self.schema = key, schema
        self.seq = 0
        self.run = ""
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self._pub = session.declare_publisher(
            key, encoding=zenoh.Encoding(encoding_for(schema)), congestion_control=cc
        )

    def put(self, stamp: float | None = None, **fields) -> dict:
        msg = make(self.schema, self.seq, self.run, stamp, **fields)
        self._pub.put(encode(msg))
        self.seq += 1
        return msg

    def close(self) -> None:
        undeclare(self._pub)


class Node:
    """A bus node: ``open`` -> declare -> loop until :attr:`stop` -> ``close``."""

    name = "node"

    def __init__(self, session, station: str | None = None):
        self.session = session
        self.station = keys.check_station(station) if station is not None else None
        self.stop = threading.Event()
        self._token = None
        self._outlets: list[Outlet] = []

    def outlet(self, topic: str, schema: str, station: str | None = None, block=True) -> Outlet:
        o = Outlet(self.session, keys.key(station or str(self.station), topic), schema, block)
        self._outlets.append(o)
        return o

    def announce(self, name: str | None = None) -> None:
        """Declare the liveliness token ``hoid/S/node/NAME`` (after the node is ready)."""
        self._token = self.session.liveliness().declare_token(
            keys.node_token(self.station or "_", name or self.name)
        )

    def wait_for_nodes(self, names, timeout: float | None = None) -> bool:
        """Block until every ``hoid/S/node/NAME`` token is alive (or stop / timeout)."""
        want = set(names)
        if not want:
            return True
        seen: set[str] = set()
        cond = threading.Condition()

        def on_token(sample):
            import zenoh

            station, rest = keys.split(str(sample.key_expr))
            if station not in (self.station, keys.ANY_STATION):
                return
            n = rest.rsplit("/", 1)[-1]
            with cond:
                if sample.kind == zenoh.SampleKind.PUT:
                    seen.add(n)
                else:
                    seen.discard(n)
                cond.notify_all()

        sub = self.session.liveliness().declare_subscriber(f"{keys.ROOT}/*/node/*", on_token, history=True)
        t_end = None if timeout is None else time.monotonic() + timeout
        try:
            with cond:
                while not want <= seen and not self.stop.is_set():
                    left = None if t_end is None else t_end - time.monotonic()
                    if left is not None and left <= 0:
                        return False
                    cond.wait(0.1 if left is None else min(0.1, left))
            return want <= seen
        finally:
            sub.undeclare()

    def close(self) -> None:
        for o in self._outlets:
            o.close()
        undeclare(self._token)


def sleep_until(deadline: float) -> float:
    """Sleep to within ~0.3 ms of ``deadline`` (perf_counter), then spin; returns the time."""
    while True:
        now = time.perf_counter()
        left = deadline - now
        if left <= 0:
            return now
        if left > 0.0015:
            time.sleep(left - 0.001)
