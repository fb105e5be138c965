"""``hoid-fsim stack``: the same run over the bus, every node a process."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..detect.names import DEFAULT_DETECT
from . import common
from .nodes import block_n


def add(sub) -> None:
    st = sub.add_parser("stack", help="hub, sim, pilot, monitor and recorder as processes, for one run")
    common.scenario_arg(st)
    st.add_argument(
        "--out", metavar="DIR", help="bus.jsonl, recording.csv, summary.json, logs/ (default out/stack)"
    )
    common.pilot_args(st)
    common.population_arg(st)
    common.engine_arg(st)
    st.add_argument("--realtime", action="store_true", help="wall-clock loop instead of lockstep")
    st.add_argument(
        "--speed", type=float, default=1.0, help="--realtime: wall-clock speed factor (2: twice as fast)"
    )
    st.add_argument(
        "--block",
        type=block_n,
        default=1,
        metavar="N",
        help="the sim sends its loop samples N at a time as one hoid.loops (1: each as a hoid.loop)",
    )
    st.add_argument(
        "--web",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="also start the monitoring station (default 127.0.0.1:8765)",
    )
    st.add_argument("--station", default="s1", help="station id of the run on the bus")
    st.add_argument("--listen", metavar="ENDPOINT", help="hub endpoint (default: a free port on 127.0.0.1)")
    common.detect_arg(st, DEFAULT_DETECT, "the monitor's detectors")
    common.estimator_args(st)
    common.settings_arg(st)
    st.add_argument("--secure", metavar="DIR", help="a secure profile from 'hoid-fsim secure-profile DIR'")
    st.add_argument(
        "--bridge",
        nargs="?",
        const="udpout:127.0.0.1:14550",
        metavar="MAVLINK",
        help="also run the MAVLink bridge (default udpout:127.0.0.1:14550)",
    )
    st.add_argument("--signing-key", metavar="FILE", help="bridge: MAVLink 2 signing passphrase file")
    st.add_argument("--tlog", metavar="FILE", help="bridge: write a tlog of everything sent")
    st.add_argument(
        "--adaptation-severity",
        choices=("emergency", "alert", "critical", "error", "warning", "notice", "info"),
        default=None,
        help="bridge: STATUSTEXT severity of a raised adaptation alert (default warning; error pops it up "
        "in QGroundControl)",
    )
    st.add_argument("--json", action="store_true", help="print the run's summary as one JSON object")
    st.set_defaults(func=main)


def main(a) -> int:
    from ..bus.session import BusError
    from ..detect.names import parse_names
    from ..detect.registry import check_settings
    from ..nodes.stack import run_stack
    from ..task.scenario import ScenarioError

    try:
        common.scenario(a.scenario)  # fail early on a bad file
        check_settings(a.settings, parse_names(a.detect))  # and on a bad --set, before any node starts
        out = Path(a.out or "out/stack")
        summ = run_stack(
            a.scenario,
            out,
            seed=a.seed,
            subject=a.subject,
            population=a.population,
            engine=a.engine,
            realtime=a.realtime,
            speed=a.speed,
            block=a.block,
            station=a.station,
            endpoint=a.listen,
            web=a.web,
            detect=a.detect,
            nk=a.nk,
            lam=a.lam,
            estimator=a.estimator,
            settings=a.settings,
            config_dir=Path(a.secure) if a.secure else None,
            bridge_args=common.bridge_args(a),
            log=lambda m: print(m, file=sys.stderr),
        )
    except (ScenarioError, BusError, RuntimeError, ValueError) as exc:
        return common.err(str(exc))
    except KeyboardInterrupt:
        return 130
    if a.json:
        print(json.dumps(summ, default=str))
        return 0
    sim = summ["sim"]
    print(
        f"{summ['scenario']} over the bus ({summ['mode']}, {summ['engine']}): {sim['samples']} samples "
        f"in {sim['wall_s']:.1f} s, {sim['resent']} displays re-sent"
    )
    for name, td in summ["detections"].items():
        print(f"  {name:14s} t_d = {td:.2f} s   t_alarm = {summ['alarms'][name]:.2f} s")
    if not summ["detections"]:
        print("  no adaptation detected")
    ms = summ.get("monitor_status") or {}
    print(
        f"  monitor: {ms.get('accepted')} samples accepted, missing {ms.get('missing')}, "
        f"rejected {sum((ms.get('rejected') or {}).values())}"
    )
    print(f"  wrote {out / 'bus.jsonl'}, {out / 'recording.csv'}, {out / 'summary.json'}")
    return 0
