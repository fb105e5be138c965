"""The bridge node: ``hoid/S/alert`` and ``hoid/S/estimate`` -> MAVLink 2 over UDP (pymavlink).

It speaks as an onboard companion component (default system 1, component 191,
MAV_COMP_ID_ONBOARD_COMPUTER), sends HEARTBEAT at 1 Hz whether or not the bus is up, and
everything it sends also goes to a tlog when asked (``--tlog``: pymavlink's format, an 8-byte
big-endian microsecond timestamp before each packet, so ``mavlogdump.py`` reads it). One thread
owns the link (sequence numbers and signing timestamps stay ordered); bus callbacks only queue.
"""

from __future__ import annotations

import json
import os
import queue
import struct
import time
from pathlib import Path

from hoid_fsim.bus import keys
from hoid_fsim.bus.schema import MessageError, decode
from hoid_fsim.nodes.base import Node, exit_guard, inbox, stop_on_signals, undeclare

from .mavlink import BridgeCore

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4


def mavlink2():
    """pymavlink's mavutil with the MAVLink 2 'common' dialect."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("common")
    return mavutil


class BridgeNode(Node):
    name = "bridge"

    def __init__(
        self,
        session,
        station: str,
        url: str = "udpout:127.0.0.1:14550",
        key: bytes | None = None,
        tlog: str | Path | None = None,
        rate: float = 4.0,
        debug_array: bool = False,
        sysid: int = 1,
        compid: int = 191,
        adaptation_severity: str | None = None,
    ):
        super().__init__(session, station)
        self.core = BridgeCore(station, rate, debug_array, adaptation_severity)
        mavutil = mavlink2()
        if not url.startswith(("udpout:", "udp:", "tcp:", "udpbcast:")):
            raise ValueError(f"--mavlink must be udpout:HOST:PORT (or udp:/tcp:), got {url!r}")
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
        self.signed = key is not None
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.tlog = open(tlog, "ab") if tlog else None
        self.sent: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self.latency: list[float] = []  # alert stamp -> datagram sent [s]
        self._q = inbox()
        self._t0 = time.monotonic()
        self._subs = [
            session.declare_subscriber(keys.key(station, "alert"), self._on("alert")),
            session.declare_subscriber(keys.key(station, "estimate"), self._on("estimate")),
        ]
        self.announce()

    def _on(self, topic):
        schema = f"hoid.{topic}"

        def cb(sample):
            try:
                msg = decode(sample.payload.to_bytes(), schema)
            except MessageError as exc:
                self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
                return
            self._q.put((topic, msg))

        return cb

    def send(self, kind: str, fields: dict) -> None:
        mav = self.conn.mav
        msg = getattr(mav, f"{kind.lower()}_encode")(**fields)
        mav.send(msg)
        if self.tlog is not None:
            self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())
        self.sent[kind] = self.sent.get(kind, 0) + 1

    def heartbeat(self) -> None:
        self.send(
            "HEARTBEAT",
            {
                "type": MAV_TYPE_ONBOARD_CONTROLLER,
                "autopilot": MAV_AUTOPILOT_INVALID,
                "base_mode": 0,
                "custom_mode": 0,
                "system_status": MAV_STATE_ACTIVE,
            },
        )

    def serve(self, until=None) -> None:
        next_hb = time.monotonic()
        while not self.stop.is_set() and not (until and until()):
            now = time.monotonic()
            if now >= next_hb:
                self.heartbeat()
                next_hb = now + 1.0
            try:
                topic, msg = self._q.get(timeout=0.01)
            except queue.Empty:
                topic = None
            while topic is not None:
                if topic == "alert":
                    for kind, f in self.core.on_alert(msg):
                        self.send(kind, f)
                    self.latency.append(time.time() - msg["stamp"])
                else:
                    self.core.on_estimate(msg)
                try:
                    topic, msg = self._q.get_nowait()
                except queue.Empty:
                    topic = None
            now = time.monotonic()
            for kind, f in self.core.due(now, int((now - self._t0) * 1e3)):
                self.send(kind, f)
            if self.tlog is not None:
                self.tlog.flush()

    def stats(self) -> dict:
        import numpy as np

        lat = np.asarray(self.latency) * 1e3
        return {
            "sent": dict(self.sent),
            "rejected": dict(self.rejected),
            "signed": self.signed,
            "alert_latency_ms": None
            if not lat.size
            else {
                "n": int(lat.size),
                "p50": float(np.percentile(lat, 50)),
                "p99": float(np.percentile(lat, 99)),
            },
        }

    def close(self) -> None:
        undeclare(*self._subs)
        super().close()
        if self.tlog is not None:
            self.tlog.close()
        self.conn.close()


def run_bridge(a) -> int:
    """``hoid-fsim bridge``."""
    import sys

    from hoid_fsim.bus.session import open_session

    from .mavlink import read_key_file

    key = read_key_file(a.signing_key) if a.signing_key else None
    s = open_session("client", connect=a.connect, config_file=a.config)
    node = BridgeNode(
        s,
        a.station,
        a.mavlink,
        key=key,
        tlog=a.tlog,
        rate=a.rate,
        debug_array=a.debug_array,
        sysid=a.sysid,
        compid=a.compid,
        adaptation_severity=a.adaptation_severity,
    )
    stop_on_signals(node.stop)
    print(
        f"[bridge] station {a.station} -> {a.mavlink} (system {a.sysid}, component {a.compid}"
        f"{', signed' if key else ''}{', tlog ' + str(a.tlog) if a.tlog else ''})",
        file=sys.stderr,
        flush=True,
    )
    try:
        node.serve()
    finally:
        exit_guard("bridge")
        print("[bridge] " + json.dumps(node.stats()), file=sys.stderr, flush=True)
        node.close()
        s.close()
    return 0
