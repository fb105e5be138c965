"""``hoid-fsim station``: the experimenter's live monitoring station."""

from __future__ import annotations

from . import common


def add(sub) -> None:
    sn = sub.add_parser("station", help="the experimenter's live monitoring station, in the browser")
    common.bus_args(sn, station=False)
    sn.add_argument(
        "--listen",
        default="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="web address (default 127.0.0.1:8765; another host requires a token)",
    )
    sn.add_argument("--token", help="access token (generated when bound beyond loopback)")
    sn.add_argument("--stations", default="*", help="station pattern (default *: all)")
    sn.add_argument(
        "--replay",
        metavar="RECORDING",
        help="play a recorder file (bus.jsonl or its folder) instead of the bus",
    )
    sn.add_argument("--speed", type=float, default=1.0, help="--replay: speed factor (1-10 typical)")
    sn.add_argument("--loop", action="store_true", help="--replay: start again at the end")
    sn.add_argument(
        "--fps", type=float, default=25.0, help="frames pushed to browsers per second (default 25)"
    )
    sn.add_argument("--history", type=float, default=60.0, help="seconds kept per station (default 60)")
    sn.add_argument(
        "--decimate",
        type=int,
        default=4,
        help="send every Nth sample to browsers (default 4: 25 points/s; pushes and alerts are never dropped)",  # noqa: E501 (one table row / message)
    )
    sn.set_defaults(func=main)


def main(a) -> int:
    from ..bus.session import BusError
    from ..station.server import run_station

    try:
        return run_station(a)
    except (BusError, ValueError, FileNotFoundError) as exc:
        return common.err(str(exc))
