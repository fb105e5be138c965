"""The node subcommands of ``hoid-fsim`` (hub, sim, pilot, monitor, recorder): open the session,
build the node, serve until done or stopped, close. Argument parsing lives in :mod:`hoid_fsim.cli`."""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

from ..bus.session import open_session
from .base import run_node, steady_gc


def _log(name: str, msg: str) -> None:
    print(f"[{name}] {msg}", file=sys.stderr, flush=True)


def _session(a, mode="client"):
    return open_session(mode, connect=a.connect, listen=getattr(a, "listen", None), config_file=a.config)


def run_hub(a) -> int:
    stop = threading.Event()
    s = _session(a, "router")
    with run_node("hub", stop, s.close):
        _log(
            "hub",
            f"router listening on {', '.join(a.listen or ['tcp/127.0.0.1:7447'])}"
            if not a.config
            else f"router from {a.config}",
        )
        while not stop.wait(0.5):
            pass
    return 0


def _realtime_priority(prio: int) -> None:
    """SCHED_FIFO for the sim's process (needs root or CAP_SYS_NICE; says so if refused)."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        _log("sim", f"SCHED_FIFO priority {prio}")
    except (PermissionError, OSError, AttributeError) as exc:
        _log("sim", f"could not get SCHED_FIFO priority {prio} ({exc}); running with normal priority")


def run_sim(a, scenario) -> int:
    from .sim import SimNode

    s = _session(a)
    if a.realtime and a.rt_priority:
        _realtime_priority(a.rt_priority)
    try:
        node = SimNode(s, a.station, scenario, engine=a.engine, realtime=a.realtime, retry=a.retry,
                       speed=a.speed, block=a.block)  # fmt: skip
    except ValueError as exc:
        s.close()
        _log("sim", str(exc))
        return 2
    wait = [w for w in (a.wait_for or "").split(",") if w]
    _log(
        "sim",
        f"{scenario.name} on {node.engine_name}, station {a.station}, "
        f"{'realtime' if a.realtime else 'lockstep'}; waiting for {', '.join(wait) or 'nobody'}",
    )
    with run_node("sim", node.stop, node.close, s.close):
        try:
            t0 = time.perf_counter()
            node.run(wait_for=wait, wait_timeout=a.wait_timeout)
        except TimeoutError as exc:
            _log("sim", str(exc))
            return 3
        st = node.stats
        out = {
            "station": a.station,
            "run": node.run_id,
            "samples": st.samples,
            "reason": st.reason,
            "sticks": st.sticks,
            "rejected_sticks": st.rejected,
            "stale": st.stale,
            "resent": st.resent,
            "wall_s": round(time.perf_counter() - t0, 3),
        }
        if a.realtime and st.periods:
            import numpy as np

            p = np.asarray(st.periods) * 1e3
            out["period_ms"] = {
                "p50": float(np.percentile(p, 50)),
                "p99": float(np.percentile(p, 99)),
                "max": float(p.max()),
                "late": st.late,
            }
            if a.periods:
                np.savetxt(a.periods, p, fmt="%.4f", header="tick period [ms]")
        print(json.dumps(out), flush=True)
    return 0 if node.stats.reason == "complete" else 1


def run_pilot(a, scenario) -> int:
    from .pilot import SimulatedPilotNode

    s = _session(a)
    pushes = list(a.push_at or [])
    if a.push_after is not None and scenario.time_varying:
        pushes.append(scenario.M_abs + a.push_after)
    node = SimulatedPilotNode(
        s, a.station, scenario, subject=a.subject, seed=a.seed, pushes=pushes, variant=a.population
    )
    _log("pilot", f"simulated subject {a.subject} (seed {a.seed}) on station {a.station}, ready")
    with run_node(
        "pilot",
        node.stop,
        node.close,
        s.close,
        report=lambda: f"answered {node.answered} displays, rejected {node.rejected}",
    ):
        while not node.stop.wait(0.5):
            pass
    return 0


DEFAULT_CALIBRATION = Path.home() / ".config" / "hoid-fsim" / "stick.json"


def run_display(a) -> int:
    from ..human.render import Geometry, snapshot
    from ..human.stick import Calibration, Calibrator

    try:
        w, h = (int(x) for x in a.size.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must be WIDTHxHEIGHT, got {a.size!r}") from None
    geom = Geometry(w, h, a.px_per_deg, a.max_deg)
    if a.snapshot:
        lines = [a.text] if a.text else None
        snapshot(a.snapshot, a.e, geom, lines)
        _log("display", f"snapshot e={a.e} deg -> {a.snapshot}")
        return 0
    from .display import DisplayNode

    cal_path = Path(a.calibration) if a.calibration else DEFAULT_CALIBRATION
    if a.calibrate:
        cal, calibrator = Calibration(gain=a.gain, axis=a.axis), Calibrator(a.axis, a.dead_band, a.gain)
    else:
        cal = Calibration.load(cal_path) if cal_path.is_file() else Calibration(gain=a.gain, axis=a.axis)
        calibrator = None
    s = _session(a)
    node = DisplayNode(
        s,
        a.station,
        cal,
        geom,
        rate=a.rate,
        fps=a.fps,
        button=a.button,
        joystick=a.joystick,
        calibrate=calibrator,
    )
    _log(
        "display",
        f"station {a.station}: stick from {node.source}"
        + (f" ({node.joystick.get_name()})" if node.joystick is not None else "")
        + (
            "; calibrating"
            if calibrator
            else f"; calibration {cal_path if cal_path.is_file() else 'default'}"
        ),
    )

    def save_calibration():
        if calibrator is not None and calibrator.result is not None:
            calibrator.result.save(cal_path)
            _log("display", f"calibration saved to {cal_path}: {calibrator.result}")

    with run_node(
        "display",
        node.stop,
        save_calibration,
        node.close,
        s.close,
        report=lambda: json.dumps(
            {
                "frames": node.frames,
                "sticks": node.sent,
                "presses": node.stick.presses,
                "rejected": node.rejected,
            }
        ),
    ):
        node.serve()
    return 0 if calibrator is None or calibrator.result is not None else 1


def run_monitor(a) -> int:
    from ..detect.names import parse_names
    from ..monitoring.stream import monitor_factory
    from .monitor import MonitorNode

    names = parse_names(a.detect) if a.detect else []
    estimator = a.estimator or ("rls" if a.batch else "iv")  # the batched monitor runs the RLS only
    spec = monitor_factory(
        a.nk,
        a.lam,
        names,
        dt=a.dt,
        keep=False,
        estimator=estimator,
        settings=a.settings,
        timeout=a.timeout,
        estimate_every=a.estimate_every,
    )
    s = _session(a)
    out = _session(a)  # estimates and alerts go out on their own session (see MonitorNode)
    try:
        node = MonitorNode(
            s,
            spec,
            stations=a.stations,
            batch=a.batch,
            out_session=out,
            group=a.group,
            member=a.member,
            max_stations=a.max_stations,
            checkpoint_every=a.checkpoint_every,
        )
    except BaseException:  # e.g. a member name already live: the sessions must not keep us alive
        out.close()
        s.close()
        raise
    steady_gc()
    mode = "batched" if a.batch else "per sample"
    group = f"; group {a.group} as {node.member}" if a.group else ""
    if a.group:
        group += f", checkpoints every {a.checkpoint_every:g}s" if a.checkpoint_every else ", no checkpoints"
    _log(
        "monitor",
        f"serving hoid/{a.stations}/loop(s) with {', '.join(names) or 'no detectors'} ({mode}){group}",
    )
    with run_node(
        "monitor", node.stop, node.close, out.close, s.close, report=lambda: json.dumps(node.node_status())
    ):
        node.serve(drain=a.drain)
    return 0


def run_recorder(a) -> int:
    from .recorder import RecorderNode

    out = Path(a.out)
    s = _session(a)
    node = RecorderNode(s, a.station, out / "bus.jsonl")
    _log("recorder", f"station {a.station} -> {out / 'bus.jsonl'}")

    def export_csv():  # after the node closed: the file is flushed and closed first
        try:
            export(out)
        except ValueError as exc:
            _log("recorder", f"no recording.csv written: {exc}")

    # the guard allows 120 s: the export streams the file, about 10 s per hour of flight
    with run_node("recorder", node.stop, node.close, export_csv, s.close, guard=120.0):
        while not node.stop.wait(0.2):
            if a.exit_on_end and node.ended.is_set():
                time.sleep(a.drain)  # the monitor's last estimates and alerts
                break
    return 0


def export(out: Path) -> dict:
    """``bus.jsonl`` in ``out`` -> ``recording.csv`` and ``summary.json`` (as ``hoid-fsim run``)."""
    from ..recording import columns_from_log, scan_log, summary_from_log, write_columns

    scan = scan_log(out / "bus.jsonl")
    cols = columns_from_log(scan)
    write_columns(out / "recording.csv", cols)
    summ = summary_from_log(scan)
    summ["skipped_lines"] = scan.bad
    (out / "summary.json").write_text(json.dumps(summ, indent=2, default=str) + "\n")
    return summ
