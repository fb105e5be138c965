"""The recorder node: every key of a station to a crash-safe JSON Lines file, and the file back
to the columns of ``hoid-fsim run``'s ``recording.csv``.

File format (``bus.jsonl``), one JSON object per line::

    {"hoid_recording": 1, "station": "s1", "started": 1765745040.1}      first line
    {"rx": 1765745040.2, "key": "hoid/s1/loop", "msg": {...the payload...}}
    {"rx": ..., "key": "hoid/s1/stick", "raw": "not json"}               a payload that is not JSON
    {"rx": ..., "key": "hoid/s1/node/sim", "live": "put" | "delete"}     liveliness

Crash safety: lines go to the operating system at least every ``flush`` seconds (0.2 s), so
SIGKILL loses at most that much; a line cut by the kill is skipped by :func:`read_log`.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from ..bus import keys
from ..ident.d2c import Status
from .base import undeclare

TRUTH = (("Ke", "Ke_true"), ("Kedot", "Kedot_true"), ("wnm", "wnm_true"), ("zeta_nm", "zeta_true"),
         ("tau", "tau_true"))
EST = ("Ke", "Kedot", "wnm", "zeta_nm", "tau")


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
        self._write({"hoid_recording": 1, "station": station, "started": time.time()})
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
        entry = {"rx": time.time(), "key": k}
        try:
            msg = json.loads(data)
            json.dumps(msg, allow_nan=False)  # NaN tokens from a bad sender: keep it raw
            entry["msg"] = msg
        except (ValueError, UnicodeDecodeError, RecursionError):
            entry["raw"] = data.decode("utf-8", "replace")
        self._write(entry)
        if k.endswith("/event") and isinstance(entry.get("msg"), dict) \
                and entry["msg"].get("kind") == "end":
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


# ---------------------------------------------------------------------- reading back
def read_log(path: str | Path) -> tuple[list[dict], int]:
    """All entries of a recorder file and the number of unreadable lines skipped (a line cut
    by a crash, or damaged)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recorder file at {path}")
    entries, bad = [], 0
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            try:
                obj = json.loads(line)
            except ValueError:
                bad += 1
                continue
            if isinstance(obj, dict):
                entries.append(obj)
            else:
                bad += 1
    if entries and "hoid_recording" not in entries[0]:
        raise ValueError(f"{path}: not a hoid-fsim recorder file (no header line)")
    return entries, bad


def _topic(entry) -> str:
    return str(entry.get("key", "")).rsplit("/", 1)[-1]


def messages(entries, topic: str, run: str | None = None) -> list[dict]:
    out = [e["msg"] for e in entries if "msg" in e and _topic(e) == topic
           and isinstance(e["msg"], dict)]
    return [m for m in out if run is None or m.get("run") == run]


def last_run(entries) -> str | None:
    runs = [m.get("run") for m in messages(entries, "loop")]
    return runs[-1] if runs else None


def columns_from_log(entries, run: str | None = None) -> dict[str, np.ndarray]:
    """The run's samples as ``recording.csv`` columns (the run's own sample grid: seq = i;
    NaN where a sample never arrived), with truth and estimate columns when present."""
    run = run if run is not None else last_run(entries)
    loop = {m["seq"]: m for m in messages(entries, "loop", run) if isinstance(m.get("seq"), int)}
    if not loop:
        raise ValueError("no loop samples in this recording")
    N = max(loop) + 1
    start = next((m for m in messages(entries, "event", run) if m.get("kind") == "start"), None)
    dt = float(start["dt"]) if start else None
    cols: dict[str, np.ndarray] = {}
    for k in ("t", "e", "u", "ft", "y", "Kc", "wc"):
        cols[k] = np.full(N, np.nan)
    for _, name in TRUTH:
        cols[name] = np.full(N, np.nan)
    cols["button"] = np.full(N, np.nan)
    for i, m in loop.items():
        for k in ("t", "e", "u", "ft", "y", "Kc", "wc"):
            v = m.get(k)
            cols[k][i] = np.nan if v is None else v
        cols["button"][i] = float(bool(m.get("button", False)))
        tr = m.get("truth") or {}
        for k, name in TRUTH:
            if tr.get(k) is not None:
                cols[name][i] = tr[k]
    if dt is not None:  # the grid itself, also where samples are missing
        cols["t"] = np.arange(N) * dt
    est = {m["sample"]: m for m in messages(entries, "estimate", run) if isinstance(m.get("sample"), int)}
    if est:
        for k in EST:
            cols[f"{k}_est"] = np.full(N, np.nan)
        cols["status_est"] = np.full(N, np.nan)
        for i, m in est.items():
            if i >= N:
                continue
            for k in EST:
                v = m.get(k)
                cols[f"{k}_est"][i] = np.nan if v is None else v
            st = m.get("status")
            cols["status_est"][i] = Status[st].value if st in Status.__members__ else np.nan
    if all(np.all(np.isnan(cols[name])) for _, name in TRUTH):
        for _, name in TRUTH:
            del cols[name]
    return cols


def summary_from_log(entries, run: str | None = None) -> dict:
    """Run facts from the recording: scenario (start event), events, alerts, detections."""
    run = run if run is not None else last_run(entries)
    ev = messages(entries, "event", run)
    start = next((m for m in ev if m.get("kind") == "start"), {})
    end = next((m for m in ev if m.get("kind") == "end"), {})
    alerts = messages(entries, "alert", run)
    adapt = [a for a in alerts if a.get("kind") == "adaptation"]
    from ..human.report import push_times

    loop = sorted((m for m in messages(entries, "loop", run) if isinstance(m.get("seq"), int)
                   and isinstance(m.get("t"), (int, float))), key=lambda m: m["seq"])
    pushes = push_times([m["t"] for m in loop], [float(bool(m.get("button"))) for m in loop])
    return {
        "run": run,
        "scenario": start.get("scenario"),
        "engine": start.get("engine"),
        "mode": start.get("mode"),
        "M": start.get("M"),
        "end": {k: end.get(k) for k in ("reason", "samples")} if end else None,
        "events": [{k: v for k, v in m.items() if k not in ("schema", "version", "run")} for m in ev],
        "pushes": pushes,
        "detections": {a["detector"]: a.get("t_d") for a in adapt},
        "alarms": {a["detector"]: a.get("t_alarm") for a in adapt},
        "alerts": [{k: a.get(k) for k in ("kind", "severity", "text", "t", "detector", "stamp")}
                   for a in alerts],
    }
