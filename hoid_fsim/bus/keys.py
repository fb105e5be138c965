"""Key expressions of the bus, for a station id ``S`` (one cockpit / one pilot).

==============================  =========  ==============================================
key                             producer   payload schema
==============================  =========  ==============================================
``hoid/S/stick``                pilot      ``hoid.stick``: u, button [, ref, truth, source, presses]
``hoid/S/display``              sim        ``hoid.display``: i, t, e
``hoid/S/loop``                 sim        ``hoid.loop``: t, e, u, ft, y, Kc, wc, button
``hoid/S/loops``                sim        ``hoid.loops``: seqs, t, e, u (several samples)
``hoid/S/estimate``             monitor    ``hoid.estimate``: sample, t, status, Ke, ...
``hoid/S/alert``                monitor    ``hoid.alert``: kind, severity, text, ...
``hoid/S/event``                sim        ``hoid.event``: kind (start/change/end), truth
``hoid/S/node/NAME``            any node   liveliness token (no payload)
``hoid/S/monitor/status``       monitor    queryable, reply ``hoid.status``
==============================  =========  ==============================================

A group of monitors (``monitor --group G``) also uses:

======================================  =========  ======================================
key                                     producer   payload
======================================  =========  ======================================
``hoid/_all/monitors/G/MEMBER``         monitor    liveliness token of a member
``hoid/_all/monitors/G/state/S``        monitor    station S's checkpoint (binary,
                                                   :mod:`hoid_fsim.monitoring.checkpoint`)
``hoid/_all/monitors/G/handed/MEMBER``  monitor    JSON: the stations MEMBER let go to each
                                                   member at its last rebalance
======================================  =========  ======================================
"""

from __future__ import annotations

import re

ROOT = "hoid"
STATION_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
ANY_STATION = "_all"  # the station part of a token of a node that serves every station
TOPICS = ("stick", "display", "loop", "loops", "estimate", "alert", "event")


def check_station(station: str) -> str:
    """A station id is 1-64 characters of letters, digits, ``_ . -`` (one key chunk)."""
    if not isinstance(station, str) or not STATION_RE.match(station):
        raise ValueError(f"station id must be 1-64 characters of [A-Za-z0-9_.-], got {station!r}")
    return station


def key(station: str, topic: str) -> str:
    if topic not in TOPICS:
        raise ValueError(f"unknown topic {topic!r} (one of {', '.join(TOPICS)})")
    return f"{ROOT}/{check_station(station)}/{topic}"


def node_token(station: str, name: str) -> str:
    return f"{ROOT}/{check_station(station)}/node/{name}"


def status_key(station: str) -> str:
    return f"{ROOT}/{check_station(station)}/monitor/status"


def all_stations(topic: str) -> str:
    """``hoid/*/TOPIC``: one subscription for every station."""
    if topic not in TOPICS:
        raise ValueError(f"unknown topic {topic!r}")
    return f"{ROOT}/*/{topic}"


def split(key_expr: str) -> tuple[str, str]:
    """``hoid/S/topic`` -> ``(S, topic)``; ``ValueError`` for anything else."""
    parts = str(key_expr).split("/")
    if len(parts) < 3 or parts[0] != ROOT or not STATION_RE.match(parts[1]):
        raise ValueError(f"not a hoid station key: {key_expr!r}")
    return parts[1], "/".join(parts[2:])


def group_base(group: str) -> str:
    """``hoid/_all/monitors/G``: the members' liveliness tokens are ``G/MEMBER``."""
    return f"{ROOT}/{ANY_STATION}/monitors/{check_station(group)}"


def handed_key(group: str, member: str) -> str:
    """``hoid/_all/monitors/G/handed/MEMBER``: what member MEMBER let go at its last rebalance
    (:meth:`~hoid_fsim.monitoring.handover.Handover.notice`)."""
    return f"{group_base(group)}/handed/{check_station(member)}"


def checkpoint_key(group: str, station: str) -> str:
    """``hoid/_all/monitors/G/state/S``: the owner's checkpoints of station S (out of the
    station's own keys, so that its recorder does not log them)."""
    return f"{group_base(group)}/state/{check_station(station)}"
