"""The recorder node: every key of a station to a crash-safe ``bus.jsonl`` file (the format and
how to read it back: :mod:`hoid_fsim.recording`).

Crash safety: lines go to the operating system at least every ``flush`` seconds (0.2 s), so
SIGKILL loses at most that much; a line cut by the kill is skipped by
:func:`hoid_fsim.recording.read_log`.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

from ..bus import keys
from ..recording import HEADER_KEY
from .base import undeclare


class RecorderNode:
    name = "recorder"

    def __init__(self, session, station: str, path: str | Path, flush: float = 0.2):
        import zenoh

        self.station = keys.check_station(station)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "a", encoding="utf-8")
        self._lock = threading.Lock()
        self.lines = 0
        self.stop = threading.Event()
        self.ended = threading.Event()  # the sim's "end" event was recorded
        self._zenoh = zenoh
        self._write({HEADER_KEY: 1, "station": station, "started": time.time()})
        pat = f"{keys.ROOT}/{station}"
        self._subs = [
            session.declare_subscriber(f"{pat}/**", self._on_sample),
            session.liveliness().declare_subscriber(f"{pat}/node/*", self._on_token, history=True),
        ]
        self._flusher = threading.Thread(target=self._flush_loop, args=(flush,), daemon=True)
        self._flusher.start()
        self._token = session.liveliness().declare_token(keys.node_token(station, "recorder"))

    def _write(self, obj: dict) -> None:
        line = json.dumps(obj, separators=(",", ":"), allow_nan=False)
        with self._lock:
            if not self._f.closed:
                self._f.write(line + "\n")
                self.lines += 1

    def _on_sample(self, sample) -> None:
        k = str(sample.key_expr)
        data = sample.payload.to_bytes()
        entry: dict = {"rx": time.time(), "key": k}
        try:
            msg = json.loads(data)
            json.dumps(msg, allow_nan=False)  # NaN tokens from a bad sender: keep it raw
            entry["msg"] = msg
        except (ValueError, UnicodeDecodeError, RecursionError):
            entry["raw"] = data.decode("utf-8", "replace")
        self._write(entry)
        msg = entry.get("msg")
        if k.endswith("/event") and isinstance(msg, dict) and msg.get("kind") == "end":
            self.ended.set()

    def _on_token(self, sample) -> None:
        kind = "put" if sample.kind == self._zenoh.SampleKind.PUT else "delete"
        self._write({"rx": time.time(), "key": str(sample.key_expr), "live": kind})

    def _flush_loop(self, every: float) -> None:
        while not self.stop.wait(every):
            with self._lock:
                if not self._f.closed:
                    self._f.flush()

    def close(self) -> None:
        self.stop.set()
        undeclare(*self._subs, self._token)
        with self._lock:
            self._f.flush()
            self._f.close()
