"""``hoid-fsim report``: button pushes and detectors on recorded runs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..detect.names import NAMES, parse_names
from . import common


def add(sub) -> None:
    rp = sub.add_parser("report", help="button pushes and detectors on recorded runs (Tables 3-4, lags)")
    rp.add_argument(
        "recordings",
        nargs="+",
        metavar="RECORDING",
        help="recorder files (bus.jsonl), 'hoid-fsim run' recordings (recording.csv with its "
        "summary.json), or folders searched for either",
    )
    rp.add_argument("--out", metavar="DIR", help="report folder (default out/report)")
    rp.add_argument(
        "--detect",
        metavar="NAMES",
        help=f"run these detectors again on the recorded e, u, comma-separated, from {', '.join(NAMES)} "
        "but TICA (default: the monitor's alerts)",
    )
    common.settings_arg(rp)
    rp.add_argument("--json", action="store_true", help="print Tables 3-4 and the lags as one JSON object")
    rp.set_defaults(func=main)


def main(a) -> int:
    from ..detect.registry import check_settings
    from ..human.report import evaluate, find_recordings, load_run, write_report

    try:
        names = parse_names(a.detect) if a.detect else None
        settings = check_settings(a.settings, names or [])  # --set needs --detect: the rerun's detectors
        files = find_recordings(a.recordings)
    except (ValueError, FileNotFoundError) as exc:
        return common.err(str(exc))
    if names and any(n.startswith("TICA") for n in names):
        return common.err("TICA needs reference runs; report --detect takes the reference-free detectors")
    if not files:
        where = ", ".join(a.recordings)
        return common.err(
            f"no recordings in {where} (a bus.jsonl, or a run's recording.csv with its summary.json)"
        )
    runs, failed = [], 0
    for f in files:
        try:
            runs.append(load_run(f, names, settings=settings))
        except (ValueError, OSError) as exc:
            failed += 1
            print(f"hoid-fsim: skipped {f}: {exc}", file=sys.stderr)
    if not runs:
        return common.err("no readable recording")
    ev = evaluate(runs)
    out = Path(a.out or "out/report")
    md = write_report(ev, out)
    if a.json:
        from ..bus.schema import finite_or_null  # an empty category's accuracy (NaN) is null

        print(json.dumps(finite_or_null({k: ev[k] for k in ("table3", "table4", "lags")}), allow_nan=False))
    else:
        t4 = ev["table4"]
        for s in ev["sources"]:
            c = t4[s]["all"]
            print(
                f"{'button push' if s == 'push' else s:>14}: TP {c['TP']} FP {c['FP']} FN {c['FN']} "
                f"TN {c['TN']}  accuracy {c['acc']:.0f} %"
            )
        print(f"report: {md}", file=sys.stderr)
    return 1 if failed else 0
