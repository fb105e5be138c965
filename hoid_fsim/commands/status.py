"""``hoid-fsim status``: ask a running monitor about one station: its stream, its estimate and
the flight's adaptation alerts (``hoid/S/monitor/status``)."""

from __future__ import annotations

import json

from . import common


def add(sub) -> None:
    s = sub.add_parser(
        "status", help="a running monitor's view of a station: stream, estimate, the flight's alerts"
    )
    common.bus_args(s)
    s.add_argument(
        "--timeout",
        type=float,
        default=2.0,
        help="seconds to wait for the hub and for the answer, each (default 2)",
    )
    s.add_argument("--json", action="store_true", help="print the monitor's whole answer as JSON")
    s.set_defaults(func=main)


def _f(v, nd=3) -> str:
    return "-" if v is None else f"{v:.{nd}g}" if isinstance(v, float) else str(v)


def format_status(st: dict) -> str:
    """The terminal view of one station's status (a ``hoid.status`` answer)."""
    rej = sum((st.get("rejected") or {}).values())
    est = st.get("estimator") or {}
    last = est.get("last") or {}
    lines = [
        f"station {st.get('station')}  run {st.get('run')}  "
        + ("LOST" if st.get("lost") else "ended" if st.get("ended") else "live"),
        f"  samples: {st.get('received')} received, {st.get('accepted')} accepted, {rej} rejected, "
        f"{st.get('missing')} missing in {st.get('gaps')} gaps; last t = {_f(st.get('last_t'), 6)} s",
        f"  estimate: {est.get('status')}  "
        + "  ".join(f"{k} {_f(last.get(k))}" for k in ("Ke", "Kedot", "wnm", "zeta_nm", "tau")),
    ]
    alerts = st.get("adaptations") or []
    lines.append(f"  adaptation alerts of the flight: {len(alerts)}")
    for a in alerts:
        b, af = a.get("before") or {}, a.get("after") or {}
        change = "  ".join(f"{k} {_f(b.get(k))} -> {_f(af.get(k)) if af else '?'}" for k in ("Ke", "Kedot"))
        lines.append(f"    {a.get('id')}  {a.get('state'):8s} t_d {_f(a.get('t_d'), 6)} s  "
                     f"alarm {_f(a.get('t_alarm'), 6)} s  {change}")  # fmt: skip
    return "\n".join(lines)


def main(a) -> int:
    from ..bus import keys
    from ..bus.session import BusError, open_session

    try:
        keys.check_station(a.station)
        s = open_session("client", connect=a.connect, config_file=a.config, timeout=a.timeout)
    except (ValueError, BusError) as exc:
        return common.err(str(exc))
    try:
        answer = None
        for r in s.get(keys.status_key(a.station), timeout=a.timeout):
            if r.ok is not None:
                answer = json.loads(r.ok.payload.to_bytes())
                break
    finally:
        s.close()
    if answer is None:
        return common.err(f"no monitor answered for station {a.station} within {a.timeout:g} s")
    print(json.dumps(answer, indent=2) if a.json else format_status(answer))
    return 0
