"""The bus nodes one by one: ``hoid-fsim hub | sim | pilot | display | monitor | recorder``."""

from __future__ import annotations

import argparse

from ..detect.names import BUS_DETECT
from . import common


def block_n(text: str) -> int:
    """``--block``: a whole number of samples per loop message, 1-10000."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--block must be a whole number of samples, got {text}") from None
    if not 1 <= v <= 10_000:
        raise argparse.ArgumentTypeError(f"--block must be 1-10000 samples, got {text}")
    return v


def _drain_s(text: str) -> float:
    v = float(text)
    if not 0.001 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"--drain must be 0.001-1 s, got {text}")
    return v


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number of seconds, got {text!r}") from None
    if not v >= 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"a finite number of seconds >= 0, got {text!r}")
    return v


def add(sub) -> None:
    h = sub.add_parser("hub", help="the bus's zenoh router (default listens on tcp/127.0.0.1:7447 only)")
    h.add_argument("--listen", action="append", metavar="ENDPOINT", help="listen endpoint (repeatable)")
    h.add_argument("--config", metavar="FILE", help="zenoh config file (JSON5)")
    h.add_argument("--connect", action="append", metavar="ENDPOINT", help=argparse.SUPPRESS)
    h.set_defaults(func=main)

    sm = sub.add_parser("sim", help="node: the scenario's plant and forcing function on the bus")
    common.scenario_arg(sm)
    common.bus_args(sm)
    common.engine_arg(sm)
    mode = sm.add_mutually_exclusive_group()
    mode.add_argument(
        "--lockstep",
        action="store_true",
        default=True,
        help="wait for each stick sample: deterministic (default)",
    )
    mode.add_argument("--realtime", action="store_true", help="pace the loop on the wall clock (100 Hz)")
    sm.add_argument(
        "--speed", type=float, default=1.0, help="realtime: wall-clock speed factor (2: twice as fast)"
    )
    sm.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="P",
        help="realtime: run the loop with SCHED_FIFO priority P (1-99; needs root or CAP_SYS_NICE)",
    )
    sm.add_argument("--periods", metavar="FILE", help="realtime: write every tick period [ms] to FILE")
    sm.add_argument(
        "--retry",
        type=float,
        default=0.25,
        metavar="S",
        help="lockstep: re-send a display unanswered for S s",
    )
    sm.add_argument(
        "--block",
        type=block_n,
        default=1,
        metavar="N",
        help="send the loop samples N at a time as one hoid.loops (fewer messages for a monitor of "
        "many stations; N - 1 samples of latency); 1: each sample as a hoid.loop",
    )
    sm.add_argument("--wait-for", default="pilot", help="nodes to wait for before starting (default pilot)")
    sm.add_argument(
        "--wait-timeout",
        type=float,
        default=None,
        metavar="S",
        help="give up waiting after S s (default: wait)",
    )
    sm.set_defaults(func=main)

    pl = sub.add_parser("pilot", help="node: the simulated pilot answering the display with the stick")
    common.scenario_arg(pl)
    common.bus_args(pl)
    common.pilot_args(pl)
    common.population_arg(pl)
    pl.add_argument(
        "--push-after",
        type=float,
        metavar="S",
        help="press the button S seconds after the scenario's CE change (time-varying runs)",
    )
    pl.add_argument(
        "--push-at",
        type=float,
        action="append",
        metavar="T",
        help="press the button at run time T [s] (repeatable; e.g. a false alarm)",
    )
    pl.set_defaults(func=main)

    dp = sub.add_parser("display", help="node: the compensatory display and the stick, for a human pilot")
    common.bus_args(dp)
    dp.add_argument("--snapshot", metavar="FILE.png", help="render one frame offscreen and exit")
    dp.add_argument("--e", type=float, default=0.0, help="--snapshot: the error to show [deg]")
    dp.add_argument("--text", help="--snapshot: a message line, as between runs")
    dp.add_argument(
        "--calibrate",
        action="store_true",
        help="calibrate the stick axis (centre, range, sign) and save it to --calibration",
    )
    dp.add_argument(
        "--calibration",
        metavar="FILE",
        help=f"stick calibration (default {'~/.config/hoid-fsim/stick.json'})",
    )
    dp.add_argument("--axis", type=int, default=1, help="joystick axis for pitch (default 1)")
    dp.add_argument(
        "--button", type=int, default=0, help="joystick button for the detection push (default 0)"
    )
    dp.add_argument(
        "--joystick", type=int, default=0, help="joystick index (default 0; none attached: mouse / keyboard)"
    )
    dp.add_argument("--gain", type=float, default=0.4, help="stick output at full deflection (default 0.4)")
    dp.add_argument(
        "--dead-band", type=float, default=0.02, help="--calibrate: dead band, fraction of the half range"
    )
    dp.add_argument("--rate", type=float, default=100.0, help="stick samples per second (default 100)")
    dp.add_argument("--fps", type=float, default=60.0, help="display frames per second (default 60)")
    dp.add_argument("--size", default="800x600", help="window size WIDTHxHEIGHT (default 800x600)")
    dp.add_argument("--px-per-deg", type=float, default=40.0, help="display scale (default 40 px/deg)")
    dp.add_argument("--max-deg", type=float, default=7.0, help="scale range, +- deg (default 7)")
    dp.set_defaults(func=main)

    mo = sub.add_parser("monitor", help="node: estimator + detectors for every station on the bus")
    common.bus_args(mo, station=False)
    mo.add_argument("--stations", default="*", help="station pattern (default *: every station)")
    common.detect_arg(mo, BUS_DETECT, "detectors per station (PCUSUM adds a second estimator each)")
    common.estimator_args(
        mo,
        None,
        "default iv, or rls for a run whose start event gives no forcing frequencies, and with --batch",
    )
    common.settings_arg(mo)
    mo.add_argument(
        "--dt",
        type=float,
        default=0.01,
        help="sample time [s] of a run whose start event does not give one (with --batch: of every run)",
    )
    mo.add_argument(
        "--timeout",
        type=float,
        default=1.0,
        metavar="S",
        help="a stream_lost alert after S s without samples",
    )
    mo.add_argument(
        "--estimate-every", type=int, default=1, metavar="N", help="publish every Nth estimate (1: every one)"
    )
    mo.add_argument(
        "--group",
        help="share the stations with the other monitors of this group (any host of the mesh): "
        "rendezvous hashing over their liveliness tokens; a monitor that leaves is taken over",
    )
    mo.add_argument("--member", help="this monitor's name in its group (default HOST-PID)")
    mo.add_argument(
        "--drain",
        type=_drain_s,
        default=0.1,
        metavar="S",
        help="--batch: the longest a loaded monitor drains samples before it advances them (its "
        "window adapts to the load below this: twice its last advance's time, at least 1 ms)",
    )
    mo.add_argument(
        "--checkpoint-every",
        type=_nonneg,
        default=5.0,
        metavar="S",
        help="with --group: checkpoint each owned station's monitor state every S s, so that the "
        "member taking a station over resumes from it and replays the samples since (0: none, a "
        "takeover starts the estimator and detectors afresh)",
    )
    mo.add_argument(
        "--max-stations",
        type=int,
        default=1024,
        help="stations served at most (more are counted, not served)",
    )
    mo.add_argument(
        "--batch",
        action="store_true",
        help="advance every station's pending samples in one compiled call per tick (many "
        "stations; the same messages; the paper's RLS with a fixed --nk only)",
    )
    mo.set_defaults(func=main)

    rc = sub.add_parser("recorder", help="node: every key of a station to OUT/bus.jsonl")
    common.bus_args(rc)
    rc.add_argument("--out", default="out/recording", metavar="DIR", help="folder (default out/recording)")
    rc.add_argument("--exit-on-end", action="store_true", help="stop after the run's end event")
    rc.add_argument(
        "--drain", type=float, default=0.5, metavar="S", help="keep recording S s after the run's end event"
    )
    rc.set_defaults(func=main)


def main(a) -> int:
    """hub / sim / pilot / monitor / recorder."""
    from ..bus.session import BusError
    from ..nodes import commands
    from ..task.scenario import ScenarioError

    try:
        if a.cmd == "hub":
            return commands.run_hub(a)
        if a.cmd == "sim":
            return commands.run_sim(a, common.scenario(a.scenario))
        if a.cmd == "pilot":
            return commands.run_pilot(a, common.scenario(a.scenario))
        if a.cmd == "monitor":
            return commands.run_monitor(a)
        if a.cmd == "recorder":
            return commands.run_recorder(a)
        if a.cmd == "display":
            return commands.run_display(a)
    except (ScenarioError, BusError, ValueError) as exc:
        return common.err(str(exc))
    raise AssertionError(a.cmd)
