"""Recordings, their formats in one place: reading and writing (no bus, no numerics).

Two formats:

- ``recording.csv`` (``hoid-fsim run``, the recorder's export, ``identify``'s input): a header row
  and one row per sample (:func:`read_recording`, :func:`write_columns`).
- ``bus.jsonl`` (the recorder node), one JSON object per line::

      {"hoid_recording": 1, "station": "s1", "started": 1765745040.1}      first line
      {"rx": 1765745040.2, "key": "hoid/s1/loop", "msg": {...the payload...}}
      {"rx": ..., "key": "hoid/s1/stick", "raw": "not json"}               a payload that is not JSON
      {"rx": ..., "key": "hoid/s1/node/sim", "live": "put" | "delete"}     liveliness

  :func:`read_log` reads it back (a line cut by a crash is skipped and counted);
  :func:`columns_from_log` gives the ``recording.csv`` columns of one run and
  :func:`summary_from_log` its facts (events, alerts, pushes, detections).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from .ident.d2c import Status
from .params import ESTIMATED, TRUTH_COLUMNS

HEADER_KEY = "hoid_recording"  # the first line's key: the file is a recorder file


class RecordingError(ValueError):
    """A recording cannot be used; the message names the file and, where it applies, the row."""


def read_recording(path: str | Path, required=("t", "e", "u"), rel_tol: float = 1e-6):
    """Read a CSV recording: returns ``(columns, dt)`` with float arrays for every column.

    Checks: the header has the ``required`` columns; every row has as many fields as the header
    and numeric, finite values in the required columns; ``t`` increases uniformly (within
    ``rel_tol`` of the median step). Row numbers in errors count the header as row 1.
    """
    path = Path(path)
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror or exc}") from None
    with fh:
        try:
            rows = list(csv.reader(fh))
        except (UnicodeDecodeError, csv.Error) as exc:
            raise RecordingError(f"{path}: not a readable CSV file: {exc}") from None
    if not rows:
        raise RecordingError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        raise RecordingError(
            f"{path}: missing column(s) {', '.join(missing)} in the header "
            f"(found: {', '.join(header) or 'nothing'})"
        )
    idx = {c: header.index(c) for c in header}
    data: dict[str, list] = {c: [] for c in header}
    for r, row in enumerate(rows[1:], start=2):
        if not row or all(not f.strip() for f in row):
            continue
        if len(row) != len(header):
            raise RecordingError(f"{path}: row {r}: {len(row)} fields, the header has {len(header)}")
        for c, j in idx.items():
            txt = row[j].strip()
            try:
                v = float(txt)
            except ValueError:
                if c in required:
                    raise RecordingError(f"{path}: row {r}: column {c} is not a number: {txt!r}") from None
                v = math.nan
            if c in required and not math.isfinite(v):
                raise RecordingError(f"{path}: row {r}: column {c} is {txt} (NaN / Inf not allowed)")
            data[c].append(v)
    cols = {c: np.asarray(v, dtype=float) for c, v in data.items()}
    t = cols["t"]
    if t.size < 3:
        raise RecordingError(f"{path}: only {t.size} samples")
    d = np.diff(t)
    dt = float(np.median(d))
    if dt <= 0:
        raise RecordingError(f"{path}: time column t does not increase")
    bad = np.nonzero(np.abs(d - dt) > rel_tol * dt + 1e-12)[0]
    if bad.size:
        k = int(bad[0])
        raise RecordingError(
            f"{path}: row {k + 3}: non-uniform time: t steps by {d[k]:.6g} s, the sample time is {dt:.6g} s"
        )
    return cols, float((t[-1] - t[0]) / (t.size - 1))


def write_columns(path: Path, columns: dict, fmt: str = "%.17g") -> None:
    """Write ``columns`` (equal-length arrays) as CSV with a header row; deterministic, and
    ``%.17g`` round-trips every float exactly (a replay reproduces the online numbers)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt=fmt)


# ---------------------------------------------------------------------- bus.jsonl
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
    if entries and HEADER_KEY not in entries[0]:
        raise ValueError(f"{path}: not a hoid-fsim recorder file (no header line)")
    return entries, bad


def _topic(entry) -> str:
    return str(entry.get("key", "")).rsplit("/", 1)[-1]


def messages(entries, topic: str, run: str | None = None) -> list[dict]:
    out = [e["msg"] for e in entries if "msg" in e and _topic(e) == topic and isinstance(e["msg"], dict)]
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
    for _, name in TRUTH_COLUMNS:
        cols[name] = np.full(N, np.nan)
    cols["button"] = np.full(N, np.nan)
    for i, m in loop.items():
        for k in ("t", "e", "u", "ft", "y", "Kc", "wc"):
            v = m.get(k)
            cols[k][i] = np.nan if v is None else v
        cols["button"][i] = float(bool(m.get("button", False)))
        tr = m.get("truth") or {}
        for k, name in TRUTH_COLUMNS:
            if tr.get(k) is not None:
                cols[name][i] = tr[k]
    if dt is not None:  # the grid itself, also where samples are missing
        cols["t"] = np.arange(N) * dt
    est = {m["sample"]: m for m in messages(entries, "estimate", run) if isinstance(m.get("sample"), int)}
    if est:
        for k in ESTIMATED:
            cols[f"{k}_est"] = np.full(N, np.nan)
        cols["status_est"] = np.full(N, np.nan)
        for i, m in est.items():
            if i >= N:
                continue
            for k in ESTIMATED:
                v = m.get(k)
                cols[f"{k}_est"][i] = np.nan if v is None else v
            st = m.get("status")
            cols["status_est"][i] = Status[str(st)].value if st in Status.__members__ else np.nan
    if all(np.all(np.isnan(cols[name])) for _, name in TRUTH_COLUMNS):
        for _, name in TRUTH_COLUMNS:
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
    loop = sorted(
        (
            m
            for m in messages(entries, "loop", run)
            if isinstance(m.get("seq"), int) and isinstance(m.get("t"), (int, float))
        ),
        key=lambda m: m["seq"],
    )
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
        "alerts": [
            {k: a.get(k) for k in ("kind", "severity", "text", "t", "detector", "stamp")} for a in alerts
        ],
    }


def push_times(t, button) -> list[float]:
    """Times of the rising edges of the button column (a press held over many samples is one
    push; a missing sample (NaN) neither starts nor ends a press)."""
    b = np.asarray(button, dtype=float)
    out, prev = [], False
    for ti, bi in zip(np.asarray(t, dtype=float), b):
        if not math.isfinite(bi):
            continue
        now = bi > 0.5
        if now and not prev:
            out.append(float(ti))
        prev = now
    return out


# ---------------------------------------------------------------------- exports
def load_any(path: str | Path) -> tuple[dict[str, np.ndarray], dict, list[dict]]:
    """``(columns, summary, alerts)`` of a recording: a recorder file (``bus.jsonl``), a run's
    ``recording.csv`` (with the ``summary.json`` beside it, if any), or a folder holding either."""
    p = Path(path)
    if p.is_dir():
        for name in ("bus.jsonl", "recording.csv"):
            if (p / name).is_file():
                p = p / name
                break
        else:
            raise RecordingError(f"{p}: no bus.jsonl or recording.csv in this folder")
    if not p.is_file():
        raise RecordingError(f"no recording at {p}")
    if p.suffix == ".jsonl":
        try:
            entries, bad = read_log(p)
        except ValueError as exc:
            raise RecordingError(str(exc)) from None
        try:
            cols = columns_from_log(entries)
        except ValueError as exc:
            raise RecordingError(f"{p}: {exc}") from None
        summary = summary_from_log(entries)
        summary["skipped_lines"] = bad
        return cols, summary, summary.get("alerts", [])
    cols, _ = read_recording(p)
    sj = p.with_name("summary.json")
    summary = json.loads(sj.read_text()) if sj.is_file() else {}
    return cols, summary, list(summary.get("alerts", []))


def _mat_name(key: str) -> str:
    """A MATLAB identifier for ``key``: letters, digits and _, starting with a letter."""
    name = "".join(c if c.isalnum() or c == "_" else "_" for c in str(key))
    return name if name[:1].isalpha() else f"x{name}"


def _mat_value(v):
    """A value savemat writes and MATLAB / Octave read: dicts as structs, lists of numbers as
    row vectors, other lists as cell arrays, None as an empty matrix."""
    if isinstance(v, dict):
        return {_mat_name(k): _mat_value(x) for k, x in v.items()}
    if v is None:
        return np.zeros((0, 0))
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, (list, tuple)):
        if v and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            return np.asarray(v, float)
        cell = np.empty((1, len(v)), dtype=object)
        for i, x in enumerate(v):
            cell[0, i] = _mat_value(x)
        return cell
    return v


def to_matlab(columns: dict, summary: dict, alerts: list[dict]) -> dict:
    """The ``.mat`` contents: ``columns`` (a struct of column vectors), ``summary`` and ``alerts``
    (a cell array of structs), with every name made a MATLAB identifier."""
    cols = {_mat_name(k): np.asarray(v, float).reshape(-1, 1) for k, v in columns.items()}
    return {"columns": cols, "summary": _mat_value(summary), "alerts": _mat_value(list(alerts)),
            "hoid_fsim_export": 1}  # fmt: skip


def write_mat(path: str | Path, columns: dict, summary: dict, alerts: list[dict]) -> None:
    """A MATLAB 5 ``.mat`` file (scipy.io.savemat), readable in MATLAB and GNU Octave."""
    from scipy.io import savemat

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    savemat(str(path), to_matlab(columns, summary, alerts), do_compression=True, oned_as="column")


def write_parquet(path: str | Path, columns: dict, summary: dict) -> None:
    """The columns as a Parquet table, the summary as its JSON metadata (needs pyarrow)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise RecordingError("--parquet needs pyarrow (pip install pyarrow)") from None
    table = pa.table({k: np.asarray(v, float) for k, v in columns.items()})
    table = table.replace_schema_metadata({"hoid_fsim_summary": json.dumps(summary, default=str)})
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, str(path))
