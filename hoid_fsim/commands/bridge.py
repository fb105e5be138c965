"""``hoid-fsim bridge``: alerts and estimates to MAVLink ground stations."""

from __future__ import annotations

from . import common


def add(sub) -> None:
    br = sub.add_parser("bridge", help="node: alerts and estimates to ground stations over MAVLink 2")
    common.bus_args(br)
    br.add_argument(
        "--mavlink",
        default="udpout:127.0.0.1:14550",
        help="MAVLink link (default udpout:127.0.0.1:14550, QGroundControl / MAVProxy's port)",
    )
    br.add_argument(
        "--signing-key",
        metavar="FILE",
        help="sign MAVLink 2: FILE holds a passphrase, its SHA-256 is the key "
        "(MAVProxy: 'signing key PASSPHRASE')",
    )
    br.add_argument("--tlog", metavar="FILE", help="append every packet sent to this tlog")
    br.add_argument("--rate", type=float, default=4.0, help="NAMED_VALUE_FLOAT sets per second (default 4)")
    br.add_argument("--debug-array", action="store_true", help="also send DEBUG_FLOAT_ARRAY 'hoid_est'")
    br.add_argument(
        "--adaptation-severity",
        choices=("emergency", "alert", "critical", "error", "warning", "notice", "info"),
        default=None,
        help="STATUSTEXT severity of a raised adaptation alert (default warning: QGroundControl lists "
        "it; error or above pops it up, critical or above is also spoken)",
    )
    br.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    br.add_argument("--compid", type=int, default=191, help="component id (default 191, onboard computer)")
    br.set_defaults(func=main)


def main(a) -> int:
    from ..bridge.mavlink import KeyFileError
    from ..bridge.node import run_bridge
    from ..bus.session import BusError

    try:
        return run_bridge(a)
    except (KeyFileError, BusError, ValueError) as exc:
        return common.err(str(exc))
