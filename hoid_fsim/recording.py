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
  :func:`scan_log` streams it into typed columns per run (an hour's file in one pass, without a
  dict per sample); :func:`columns_from_log` gives the ``recording.csv`` columns of one run and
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


def read_recording(path: str | Path, required=("t", "e", "u"), rel_tol: float = 0.25, samples=("e", "u")):
    """Read a CSV recording: returns ``(columns, dt)`` with float arrays for every column.

    Checks: the header has the ``required`` columns; every row has as many fields as the header
    and numbers in the required columns, finite in ``t`` (a NaN or Inf in a ``samples`` column
    is a bad sample, kept as it is: the estimator rejects it alone, as the bus monitor does, and
    :func:`hoid_fsim.ident.summary.rejections` names its row); ``t`` increases uniformly: every step
    within ``rel_tol`` of the median step, so that a missing or repeated sample is refused but
    time stamps rounded when written are not (a 60 Hz recording written to the millisecond steps
    by 16 or 17 ms). ``dt`` is the mean step. Row numbers in errors count the header as row 1.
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
            if c in required and c not in samples and not math.isfinite(v):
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
    with ColumnWriter(path, list(columns), fmt) as w:
        w.add(columns)


class ColumnWriter:
    """A ``recording.csv`` written a chunk of rows at a time, as a long flight goes (the bytes
    :func:`write_columns` writes of the whole): a context manager; :meth:`add` takes a chunk's
    columns, by the names given here."""

    def __init__(self, path: Path, names: list[str], fmt: str = "%.17g"):
        self.path, self.names, self.fmt = Path(path), list(names), fmt
        self._f = self.path.open("w", encoding="utf-8", newline="")
        self._header = True

    def add(self, columns: dict) -> None:
        data = np.column_stack([np.asarray(columns[k], dtype=float) for k in self.names])
        header = ",".join(self.names) if self._header else ""
        np.savetxt(self._f, data, delimiter=",", header=header, comments="", fmt=self.fmt)
        self._header = False

    def close(self) -> None:
        if self._header:  # no rows: the header alone
            self._f.write(",".join(self.names) + "\n")
        self._f.close()

    def __enter__(self) -> ColumnWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------- bus.jsonl
def _lines(path: Path):
    """``(entry or None)`` per line of a recorder file (None: unreadable)."""
    from .bus.schema import loads

    with open(path, "rb") as f:
        for line in f:
            try:
                obj = loads(line)
            except (ValueError, UnicodeDecodeError, RecursionError):
                yield None
                continue
            yield obj if isinstance(obj, dict) else None


class LogStream:
    """A recorder file's entries one at a time, in little memory whatever its length: iterate it
    for the entries after the header line (each iteration reads the file again from the top);
    ``header`` is the first line's entry and ``bad`` counts the unreadable lines met so far (a
    line cut by a crash, or damaged). A missing file is a FileNotFoundError, one that is not a
    recorder file (no header line) a ValueError, both at construction."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"no recorder file at {self.path}")
        self.bad = 0
        self.header: dict | None = None
        for obj in _lines(self.path):
            if obj is None:
                continue
            if HEADER_KEY not in obj:
                raise ValueError(f"{self.path}: not a hoid-fsim recorder file (no header line)")
            self.header = obj
            break

    def __iter__(self):
        self.bad = 0
        seen_header = False
        for obj in _lines(self.path):
            if obj is None:
                self.bad += 1
            elif not seen_header:
                seen_header = True  # the header line (checked at construction)
            else:
                yield obj


def read_log(path: str | Path) -> tuple[list[dict], int]:
    """All entries of a recorder file and the number of unreadable lines skipped (a line cut
    by a crash, or damaged). For columns and a summary use :func:`scan_log`, which streams."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recorder file at {path}")
    entries, bad = [], 0
    for obj in _lines(path):
        if obj is None:
            bad += 1
        else:
            entries.append(obj)
    if entries and HEADER_KEY not in entries[0]:
        raise ValueError(f"{path}: not a hoid-fsim recorder file (no header line)")
    return entries, bad


def _topic(entry) -> str:
    return str(entry.get("key", "")).rsplit("/", 1)[-1]


_LOOP = ("t", "e", "u", "ft", "y", "Kc", "wc")
_PER_SAMPLE = ("stick", "display")  # a stick and a display message per sample: not needed here


class LogScan:
    """A recorder file in one pass, in little memory per sample: each run's loop samples and
    estimates as typed columns, the header, events, alerts and liveliness entries as they are.
    The estimates' detector views and the stick and display messages (the bulk of a long file)
    are not kept."""

    def __init__(self, entries=()):
        from array import array

        self._array = array
        self.other: list[dict] = []
        self.bad = 0
        self.loop: dict[str | None, dict] = {}  # run -> column -> array('d'), and "seq"
        self.est: dict[str | None, dict] = {}
        self.last: str | None = None  # the run of the last loop sample
        self.counts: dict[str, int] = {}  # per-sample topics not kept (stick, display)
        for e in entries:
            self.add(e)

    def _cols(self, table: dict, run: str | None, names) -> dict:
        if run not in table:
            table[run] = {k: self._array("d") for k in names}
            table[run]["seq"] = self._array("q")
        return table[run]

    def add(self, entry) -> None:
        if entry is None:
            self.bad += 1
            return
        m = entry.get("msg")
        topic = _topic(entry)
        if isinstance(m, dict) and topic == "loop" and isinstance(m.get("seq"), int):
            self._sample(m)
        elif isinstance(m, dict) and topic == "loops":  # several samples in one message
            from .bus.schema import MessageError, check
            from .bus.wire import loop_samples

            try:
                samples = loop_samples(check(m, "hoid.loops"))
            except MessageError:
                self.bad += 1
                return
            for sample in samples:
                self._sample(sample)
        elif isinstance(m, dict) and topic == "estimate" and isinstance(m.get("sample"), int):
            c = self._cols(self.est, m.get("run"), (*ESTIMATED, "status"))
            c["seq"].append(m["sample"])
            for k in ESTIMATED:
                v = m.get(k)
                c[k].append(v if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan)
            st = m.get("status")
            c["status"].append(Status[str(st)].value if st in Status.__members__ else math.nan)
        elif topic in _PER_SAMPLE:  # the pilot's and display's per-sample traffic: counted only
            self.counts[topic] = self.counts.get(topic, 0) + 1
        else:
            self.other.append(entry)

    def _sample(self, m: dict) -> None:
        """One loop sample (a ``hoid.loop``'s fields) into its run's columns."""
        run = m.get("run")
        c = self._cols(self.loop, run, (*_LOOP, "button", *(n for _, n in TRUTH_COLUMNS)))
        c["seq"].append(m["seq"])
        for k in _LOOP:
            v = m.get(k)
            c[k].append(v if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan)
        c["button"].append(float(bool(m.get("button", False))))
        tr = m.get("truth") or {}
        for k, name in TRUTH_COLUMNS:
            v = tr.get(k) if isinstance(tr, dict) else None
            c[name].append(v if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan)
        self.last = run

    @property
    def station(self) -> str | None:
        return self.other[0].get("station") if self.other and HEADER_KEY in self.other[0] else None

    def messages(self, topic: str, run: str | None = None) -> list[dict]:
        out = [
            e["msg"] for e in self.other if "msg" in e and _topic(e) == topic and isinstance(e["msg"], dict)
        ]
        return [m for m in out if run is None or m.get("run") == run]


def scan_log(path: str | Path) -> LogScan:
    """:class:`LogScan` of a recorder file (``bad`` counts the unreadable lines skipped)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recorder file at {path}")
    scan = LogScan()
    first = True
    for obj in _lines(path):
        if first and obj is not None and HEADER_KEY not in obj:
            raise ValueError(f"{path}: not a hoid-fsim recorder file (no header line)")
        first = first and obj is None
        scan.add(obj)
    return scan


def _scan(log) -> LogScan:
    return log if isinstance(log, LogScan) else LogScan(log)


def _grid(c: dict, N: int | None = None):
    """A run's columns on its own sample grid (seq = i; the last copy of a repeated seq)."""
    seq = np.frombuffer(c["seq"], dtype=np.int64)
    N = int(seq.max()) + 1 if N is None else N
    last = np.unique(seq[::-1], return_index=True)[1]  # the last occurrence of each seq
    idx = seq.size - 1 - last
    keep = seq[idx] < N
    out = {}
    for k, v in c.items():
        if k == "seq":
            continue
        col = np.full(N, np.nan)
        col[seq[idx][keep]] = np.frombuffer(v, dtype=float)[idx][keep]
        out[k] = col
    return out, N


def columns_from_log(log, run: str | None = None) -> dict[str, np.ndarray]:
    """The run's samples as ``recording.csv`` columns (the run's own sample grid: seq = i;
    NaN where a sample never arrived), with truth and estimate columns when present. ``log``: a
    :class:`LogScan` or the entries of :func:`read_log`."""
    sc = _scan(log)
    run = run if run is not None else sc.last
    if run not in sc.loop or not len(sc.loop[run]["seq"]):
        raise ValueError("no loop samples in this recording")
    cols, N = _grid(sc.loop[run])
    start = next((m for m in sc.messages("event", run) if m.get("kind") == "start"), None)
    if start and isinstance(start.get("dt"), (int, float)):  # the grid itself, also where missing
        cols["t"] = np.arange(N) * float(start["dt"])
    if run in sc.est and len(sc.est[run]["seq"]):
        est, _ = _grid(sc.est[run], N)
        for k in ESTIMATED:
            cols[f"{k}_est"] = est[k]
        cols["status_est"] = est["status"]
    if all(np.all(np.isnan(cols[name])) for _, name in TRUTH_COLUMNS):
        for _, name in TRUTH_COLUMNS:
            del cols[name]
    return cols


def summary_from_log(log, run: str | None = None) -> dict:
    """Run facts from the recording: scenario (start event), events, alerts, detections."""
    sc = _scan(log)
    run = run if run is not None else sc.last
    ev = sc.messages("event", run)
    start = next((m for m in ev if m.get("kind") == "start"), {})
    end = next((m for m in ev if m.get("kind") == "end"), {})
    alerts = sc.messages("alert", run)
    adapt = [a for a in alerts if a.get("kind") == "adaptation" and a.get("state", "raised") == "raised"]
    pushes: list[float] = []
    if run in sc.loop:
        c = sc.loop[run]
        seq, t = np.frombuffer(c["seq"], dtype=np.int64), np.frombuffer(c["t"], dtype=float)
        ok = np.isfinite(t)
        order = np.argsort(seq[ok], kind="stable")
        pushes = push_times(t[ok][order], np.frombuffer(c["button"], dtype=float)[ok][order])
    return {
        "run": run,
        "scenario": start.get("scenario"),
        "engine": start.get("engine"),
        "mode": start.get("mode"),
        "M": start.get("M"),
        "end": {k: end.get(k) for k in ("reason", "samples")} if end else None,
        "events": [{k: v for k, v in m.items() if k not in ("schema", "version", "run")} for m in ev],
        "pushes": pushes,
        # the first detection of each detector (the paper's per-run scoring; all are in alerts)
        "detections": {a["detector"]: a.get("t_d") for a in reversed(adapt)},
        "alarms": {a["detector"]: a.get("t_alarm") for a in reversed(adapt)},
        "alerts": [
            {k: a.get(k) for k in ("kind", "severity", "text", "t", "detector", "stamp", "id", "state")}
            for a in alerts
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
            scan = scan_log(p)
        except ValueError as exc:
            raise RecordingError(str(exc)) from None
        try:
            cols = columns_from_log(scan)
        except ValueError as exc:
            raise RecordingError(f"{p}: {exc}") from None
        summary = summary_from_log(scan)
        summary["skipped_lines"] = scan.bad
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
