"""``hoid-fsim export``: a recording for MATLAB / GNU Octave (``.mat``) or Parquet."""

from __future__ import annotations

import sys

from . import common


def add(sub) -> None:
    x = sub.add_parser(
        "export", help="a recording (bus.jsonl, recording.csv or their folder) as .mat or Parquet"
    )
    x.add_argument("recording", help="bus.jsonl, recording.csv (with its summary.json), or their folder")
    x.add_argument("--mat", metavar="FILE.mat", help="MATLAB 5 file: columns, summary and alerts")
    x.add_argument("--parquet", metavar="FILE", help="Parquet table of the columns (needs pyarrow)")
    x.set_defaults(func=main)


def main(a) -> int:
    from ..recording import RecordingError, load_any, write_mat, write_parquet

    if not a.mat and not a.parquet:
        return common.err("say what to write: --mat FILE.mat and/or --parquet FILE")
    try:
        cols, summary, alerts = load_any(a.recording)
        if a.mat:
            write_mat(a.mat, cols, summary, alerts)
        if a.parquet:
            write_parquet(a.parquet, cols, summary)
    except RecordingError as exc:
        return common.err(str(exc))
    n = len(next(iter(cols.values()))) if cols else 0
    print(f"export: {len(cols)} columns x {n} samples, {len(alerts)} alerts -> "
          + ", ".join(f for f in (a.mat, a.parquet) if f), file=sys.stderr)  # fmt: skip
    return 0
