"""The node subcommands of ``hoid-fsim`` (hub, sim, pilot, monitor, recorder): open the session,
build the node, serve until done or stopped, close. Argument parsing lives in :mod:`hoid_fsim.cli`."""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

from ..bus.session import open_session
from .base import exit_guard


def _log(name: str, msg: str) -> None:
    print(f"[{name}] {msg}", file=sys.stderr, flush=True)


def _stop_on_signals(stop: threading.Event) -> None:
    def handler(signum, frame):
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, handler)


def _session(a, mode="client"):
    return open_session(mode, connect=a.connect, listen=getattr(a, "listen", None),
                        config_file=a.config)


def run_hub(a) -> int:
    stop = threading.Event()
    _stop_on_signals(stop)
    s = _session(a, "router")
    _log("hub", f"router listening on {', '.join(a.listen or ['tcp/127.0.0.1:7447'])}"
         if not a.config else f"router from {a.config}")
    try:
        while not stop.wait(0.5):
            pass
    finally:
        exit_guard("hub")
        s.close()
    return 0


def run_sim(a, scenario) -> int:
    from .sim import SimNode

    s = _session(a)
    node = SimNode(s, a.station, scenario, engine=a.engine, realtime=a.realtime,
                   retry=a.retry, speed=a.speed)
    node.install_signal_handlers()
    wait = [w for w in (a.wait_for or "").split(",") if w]
    _log("sim", f"{scenario.name} on {node.engine_name}, station {a.station}, "
         f"{'realtime' if a.realtime else 'lockstep'}; waiting for {', '.join(wait) or 'nobody'}")
    try:
        t0 = time.perf_counter()
        cols = node.run(wait_for=wait, wait_timeout=a.wait_timeout)
        st = node.stats
        out = {"station": a.station, "run": node.run_id, "samples": st.samples,
               "reason": st.reason, "sticks": st.sticks, "rejected_sticks": st.rejected,
               "stale": st.stale, "resent": st.resent, "wall_s": round(time.perf_counter() - t0, 3)}
        if a.realtime and st.periods:
            import numpy as np

            p = np.asarray(st.periods) * 1e3
            out["period_ms"] = {"p50": float(np.percentile(p, 50)), "p99": float(np.percentile(p, 99)),
                                "max": float(p.max()), "late": st.late}
        print(json.dumps(out), flush=True)
        del cols
    except TimeoutError as exc:
        _log("sim", str(exc))
        return 3
    finally:
        exit_guard("sim")
        node.close()
        s.close()
    return 0 if node.stats.reason == "complete" else 1


def run_pilot(a, scenario) -> int:
    from .pilot import SimulatedPilotNode

    s = _session(a)
    node = SimulatedPilotNode(s, a.station, scenario, subject=a.subject, seed=a.seed)
    node.install_signal_handlers()
    _log("pilot", f"simulated subject {a.subject} (seed {a.seed}) on station {a.station}, ready")
    try:
        while not node.stop.wait(0.5):
            pass
    finally:
        exit_guard("pilot")
        _log("pilot", f"answered {node.answered} displays, rejected {node.rejected}")
        node.close()
        s.close()
    return 0


def make_monitor_factory(names, nk, lam, dt):
    from ..detect.registry import make_detector
    from ..monitor import Monitor

    def make(t0: float):
        return Monitor(nk=nk, lam=lam, dt=dt, detectors=[make_detector(n, dt) for n in names],
                       keep=False, t0=t0)

    return make


def run_monitor(a) -> int:
    from ..detect.registry import parse_names
    from ..monitor import parse_nk
    from .monitor import MonitorNode

    names = parse_names(a.detect) if a.detect else []
    factory = make_monitor_factory(names, parse_nk(a.nk), a.lam, a.dt)
    s = _session(a)
    node = MonitorNode(s, factory, stations=a.stations, timeout=a.timeout,
                       estimate_every=a.estimate_every)
    _stop_on_signals(node.stop)
    _log("monitor", f"serving hoid/{a.stations}/loop with {', '.join(names) or 'no detectors'}")
    try:
        node.serve()
    finally:
        exit_guard("monitor")
        _log("monitor", json.dumps(node.node_status()))
        node.close()
        s.close()
    return 0


def run_recorder(a) -> int:
    from .recorder import RecorderNode

    out = Path(a.out)
    s = _session(a)
    node = RecorderNode(s, a.station, out / "bus.jsonl")
    _stop_on_signals(node.stop)
    _log("recorder", f"station {a.station} -> {out / 'bus.jsonl'}")
    try:
        while not node.stop.wait(0.2):
            if a.exit_on_end and node.ended.is_set():
                time.sleep(a.drain)  # the monitor's last estimates and alerts
                break
    finally:
        exit_guard("recorder", 15.0)  # the export of a long run takes a few seconds
        node.close()  # the file is flushed and closed first
        try:
            export(out)
        except ValueError as exc:
            _log("recorder", f"no recording.csv written: {exc}")
        s.close()
    return 0


def export(out: Path) -> dict:
    """``bus.jsonl`` in ``out`` -> ``recording.csv`` and ``summary.json`` (as ``hoid-fsim run``)."""
    from ..io import write_columns
    from .recorder import columns_from_log, read_log, summary_from_log

    entries, bad = read_log(out / "bus.jsonl")
    cols = columns_from_log(entries)
    write_columns(out / "recording.csv", cols)
    summ = summary_from_log(entries)
    summ["skipped_lines"] = bad
    (out / "summary.json").write_text(json.dumps(summ, indent=2, default=str) + "\n")
    return summ
