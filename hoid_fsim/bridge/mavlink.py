"""Bus messages -> MAVLink 2 message fields (no I/O): what the ground-station bridge sends.

- each alert (``hoid/S/alert``) -> STATUSTEXT, severity by kind (table below), the text
  ``"S: <alert text>"``; a text longer than one 50-byte chunk is split into chunks sharing a
  non-zero ``id`` with ``chunk_seq`` 0, 1, ... (MAVLink's long-STATUSTEXT convention);
- the latest estimate (``hoid/S/estimate``) -> NAMED_VALUE_FLOAT at a bounded rate, names of at
  most 10 characters (MAVLink cuts longer ones silently):

  ===========  ======================================================
  name         value
  ===========  ======================================================
  ``HO_Ke``    Ke, pilot error gain
  ``HO_Kedot`` Kedot, pilot error-rate gain [s]
  ``HO_wnm``   wnm, neuromuscular natural frequency [rad/s]
  ``HO_zeta``  zeta_nm, neuromuscular damping [-]
  ``HO_tau``   tau, the estimate's time delay [s]
  ``HO_ok``    1 when the estimate is usable (status OK), else 0
  ``HO_alarm`` number of detectors in alarm (adaptation detected)
  ``HO_cusum`` the ``CUSUM`` detector's statistic / threshold (alarm at 1), when present
  ``HO_stat``  the same for the monitor's first detector with a statistic (the default
               PCUSUM): what a station shows of the default detector
  ``HO_adapt`` number of adaptation alerts of the current run
  ===========  ======================================================

  and, optionally, one DEBUG_FLOAT_ARRAY ``name="hoid_est"``, ``array_id=1`` with
  ``[Ke, Kedot, wnm, zeta_nm, tau, ok, alarms, cusum, stat, adapt]`` (NaN where unknown).

Severities (MAV_SEVERITY): adaptation WARNING (4) when raised and INFO (6) when settled,
stream_lost CRITICAL (2), stream_resumed INFO (6), estimator_health WARNING (4) / INFO (6) when
it recovers; an alert's own ``severity`` field (info / notice / warning / critical) decides.

An adaptation alert (``hoid.alert`` v2) has an ``id`` and a ``state``: each (id, state) is sent
once, however often it arrives (a monitor restarted, a message repeated by a router), and the
text carries the id's number; ``HO_adapt`` counts the run's raised alerts.
"""

from __future__ import annotations

import hashlib
import math
import re
from pathlib import Path

from hoid_fsim.bus.schema import view_kind

SEVERITY = {
    "emergency": 0,
    "alert": 1,
    "critical": 2,
    "error": 3,
    "warning": 4,
    "notice": 5,
    "info": 6,
    "debug": 7,
}
VALUE_NAMES = {
    "Ke": "HO_Ke",
    "Kedot": "HO_Kedot",
    "wnm": "HO_wnm",
    "zeta_nm": "HO_zeta",
    "tau": "HO_tau",
    "ok": "HO_ok",
    "alarms": "HO_alarm",
    "cusum": "HO_cusum",
    "stat": "HO_stat",
    "adapt": "HO_adapt",
}
assert all(len(n) <= 10 for n in VALUE_NAMES.values())
CHUNK = 50


class KeyFileError(ValueError):
    pass


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte MAVLink 2 signing secret of a passphrase: SHA-256 of its UTF-8 bytes (the
    convention of MAVProxy's ``signing setup PASSPHRASE`` / ``signing key PASSPHRASE``)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def read_key_file(path: str | Path) -> bytes:
    """A key file holds one passphrase: one ASCII word on the first line (surrounding
    whitespace ignored)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"cannot read signing key file {p}: {exc}") from None
    lines = text.strip().splitlines()
    phrase = lines[0].strip() if lines else ""
    if not phrase:
        raise KeyFileError(f"signing key file {p} is empty (it holds one passphrase)")
    if not phrase.isascii() or any(c.isspace() for c in phrase):
        # MAVProxy's 'signing key' takes one word and encodes it as ASCII: anything else could
        # never be typed at the other end
        raise KeyFileError(
            f"signing key file {p}: the passphrase must be one ASCII word "
            "(no spaces), as MAVProxy's 'signing key PASSPHRASE' takes it"
        )
    return passphrase_key(phrase)


def chunks(text: str, msg_id: int) -> list[tuple[bytes, int, int]]:
    """``(text_bytes, id, chunk_seq)`` for STATUSTEXT: one chunk with id 0 when the text fits
    50 bytes; else chunks with ``id = msg_id`` (1..65535), split after a ``,`` or ``:`` (else
    between words) and padded with spaces to 50 bytes, then a shorter (or empty) last chunk,
    which tells a receiver the end.

    A ground station that shows each chunk alone shows whole phrases (``Ke 0.0832->0.0197,``);
    one that joins them shows the text with more spaces. Only a word longer than a chunk is cut.
    """
    b = text.encode("utf-8", "replace")
    if len(b) <= CHUNK:
        return [(b, 0, 0)]
    parts: list[bytes] = []
    cur = b""
    for phrase in re.findall(r"[^,:]+[,:]?", " ".join(text.split())):
        words = [phrase] if len(phrase.encode()) <= CHUNK else re.findall(r"\S+\s*", phrase)
        for word in words:
            wb = word.encode("utf-8", "replace")
            if cur and len(cur) + len(wb.rstrip()) > CHUNK:  # it goes to the next chunk
                parts.append(cur.ljust(CHUNK))
                cur = b""
            while len(cur) + len(wb) > CHUNK:  # a word longer than a chunk: cut it
                cut = CHUNK - len(cur)
                while cut > 0 and (wb[cut] & 0xC0) == 0x80:  # not inside a UTF-8 character
                    cut -= 1
                parts.append((cur + wb[:cut]).ljust(CHUNK))
                cur, wb = b"", wb[cut:]
            cur += wb
    parts.append(cur)
    if len(parts[-1]) == CHUNK:
        parts.append(b"")
    return [(t, msg_id, k) for k, t in enumerate(parts)]


def _num(v) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and v is not None else math.nan


def _ratio(view: dict) -> float:
    """A statistic view's ``stat / h`` (alarm at 1), NaN when it has none."""
    stat, h = _num(view.get("stat")), _num(view.get("h"))
    return stat / h if h and math.isfinite(h) and h > 0 else math.nan


class BridgeCore:
    """What to send, from bus messages; the node supplies the clock and the link."""

    def __init__(
        self, station: str, rate: float = 4.0, debug_array: bool = False, adaptation: str | None = None
    ):
        """``adaptation``: the severity of a raised adaptation alert (default the alert's own,
        warning; ``error`` or above makes QGroundControl pop it up)."""
        if not 0 < rate <= 50:
            raise ValueError(f"--rate must be in (0, 50] Hz, got {rate}")
        if adaptation is not None and adaptation not in SEVERITY:
            raise ValueError(f"unknown severity {adaptation!r} (choose from {', '.join(SEVERITY)})")
        self.station, self.period, self.debug_array = station, 1.0 / rate, debug_array
        self.adaptation = adaptation
        self.latest: dict | None = None
        self.next_values = 0.0
        self._id = 0
        self.run: str | None = None  # the run whose adaptation alerts are counted
        self.adaptations = 0
        self.sent: set[tuple[str, str]] = set()  # (id, state) of this run's alerts sent

    def _run(self, msg: dict) -> None:
        run = msg.get("run")
        if run is not None and run != self.run:
            self.run, self.adaptations = run, 0
            self.sent.clear()

    def on_alert(self, msg: dict) -> list[tuple[str, dict]]:
        self._run(msg)
        if msg.get("kind") == "adaptation":
            key = (str(msg.get("id")), str(msg.get("state", "raised")))
            if msg.get("id") is not None:
                if key in self.sent:
                    return []
                self.sent.add(key)
            if key[1] == "raised":
                self.adaptations += 1
        sev = SEVERITY.get(str(msg.get("severity", "info")).lower(), SEVERITY["info"])
        if self.adaptation and msg.get("kind") == "adaptation" and msg.get("state", "raised") == "raised":
            sev = SEVERITY[self.adaptation]
        text = f"{self.station}: {msg.get('text', msg.get('kind', 'alert'))}"
        self._id = self._id % 65535 + 1
        return [
            ("STATUSTEXT", {"severity": sev, "text": t, "id": i, "chunk_seq": k})
            for t, i, k in chunks(text, self._id)
        ]

    def on_estimate(self, msg: dict) -> None:
        self._run(msg)
        self.latest = msg

    def values(self) -> dict[str, float]:
        m = self.latest or {}
        dets = m.get("detectors") or {}
        views = [d for d in dets.values() if isinstance(d, dict)]
        first = next((d for d in views if view_kind(d) == "statistic"), {})
        cusum = dets.get("CUSUM") or {}
        return {
            "Ke": _num(m.get("Ke")),
            "Kedot": _num(m.get("Kedot")),
            "wnm": _num(m.get("wnm")),
            "zeta_nm": _num(m.get("zeta_nm")),
            "tau": _num(m.get("tau")),
            "ok": 1.0 if m.get("status") == "OK" else 0.0,
            "alarms": float(sum(1 for d in dets.values() if isinstance(d, dict) and d.get("alarm"))),
            "cusum": _ratio(cusum),
            "stat": _ratio(first),
            "adapt": float(self.adaptations),
        }

    def due(self, now: float, boot_ms: int) -> list[tuple[str, dict]]:
        """The estimate messages due at ``now`` (monotonic s): at most one set per period,
        none before the first estimate."""
        if self.latest is None or now < self.next_values:
            return []
        self.next_values = now + self.period
        v = self.values()
        out = [
            ("NAMED_VALUE_FLOAT", {"time_boot_ms": boot_ms, "name": VALUE_NAMES[k].encode(), "value": v[k]})
            for k in VALUE_NAMES
        ]
        if self.debug_array:
            data = [v[k] for k in VALUE_NAMES] + [math.nan] * (58 - len(VALUE_NAMES))
            out.append(
                (
                    "DEBUG_FLOAT_ARRAY",
                    {"time_usec": boot_ms * 1000, "name": b"hoid_est", "array_id": 1, "data": data},
                )
            )
        return out
