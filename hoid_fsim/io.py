"""Reading and writing recordings (CSV with a header row). The only file I/O of the numerics."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np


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
        raise RecordingError(f"{path}: missing column(s) {', '.join(missing)} in the header "
                             f"(found: {', '.join(header) or 'nothing'})")
    idx = {c: header.index(c) for c in header}
    data = {c: [] for c in header}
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
            f"{path}: row {k + 3}: non-uniform time: t steps by {d[k]:.6g} s, the sample time is "
            f"{dt:.6g} s")
    return cols, float((t[-1] - t[0]) / (t.size - 1))


def write_columns(path: Path, columns: dict, fmt: str = "%.17g") -> None:
    """Write ``columns`` (equal-length arrays) as CSV with a header row; deterministic, and
    ``%.17g`` round-trips every float exactly (a replay reproduces the online numbers)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt=fmt)
