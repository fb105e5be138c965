"""``hoid-fsim identify``: recorded e, u through the online estimator and detectors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..detect.names import NAMES, parse_names
from ..params import PARAMS
from . import common


def add(sub) -> None:
    i = sub.add_parser("identify", help="replay recorded e, u through the online estimator")
    i.add_argument("files", nargs="+", help="CSV files with a header containing t, e, u; or folders")
    common.estimator_args(
        i, None, "default iv for a recording with an ft column (its frequencies are found there), else rls"
    )
    i.add_argument("--out", metavar="DIR", help="write FILE.estimates.csv per input here")
    i.add_argument("--json", action="store_true", help="one JSON object per input file per line")
    i.add_argument(
        "--detect",
        metavar="NAMES",
        help=f"detectors to run, comma-separated: {', '.join(NAMES)}; adds each one's first "
        "detection (t_d) and alarm (t_alarm), and every detection (detection_events)",
    )
    common.settings_arg(i)
    i.add_argument("--reference", nargs="+", metavar="FILE", help="time-invariant runs for TICA")
    i.set_defaults(func=main)


def _forcing_of(cols: dict, estimator: str, explicit: bool):
    """``(estimator, freqs)`` for one recording: the IV with the forcing frequencies of its ``ft``
    column, or the RLS (None). Without a usable ``ft`` column the IV falls back to the RLS,
    unless it was asked for by name (``explicit``), which is then an error."""
    if estimator != "iv":
        return estimator, None
    from ..ident.iv import forcing_frequencies

    try:
        if "ft" not in cols:
            raise ValueError("no ft column")
        return "iv", forcing_frequencies(cols["t"], cols["ft"])
    except ValueError as exc:
        if explicit:
            raise ValueError(
                f"the iv estimator needs the forcing function, a column ft ({exc}); or use --estimator rls"
            ) from None
        return "rls", None


def main(a) -> int:
    from ..detect.registry import check_settings, reference_from_traces, run_on_traces
    from ..ident.replay import TRACE_COLUMNS, identify_arrays
    from ..ident.summary import no_estimate_reason, rejections
    from ..monitoring.stream import parse_nk
    from ..recording import RecordingError, read_recording, write_columns

    explicit = a.estimator is not None  # asked for by name: no quiet fall-back to the RLS
    a.estimator = a.estimator or "iv"
    try:
        nk = parse_nk(a.nk)
        names = parse_names(a.detect) if a.detect else []
        settings = check_settings(a.settings, names)
    except ValueError as exc:
        return common.err(str(exc))
    reference = None
    if any(n.startswith("TICA") for n in names):
        if not a.reference:
            return common.err("TICA detectors need --reference FILE... (time-invariant runs of the pilot)")
        try:
            refs = [read_recording(f) for f in common.expand_inputs(a.reference)]
        except RecordingError as exc:
            return common.err(f"reference: {exc}")
        try:
            reference = reference_from_traces(
                [
                    identify_arrays(c["t"], c["e"], c["u"], nk=nk, lam=a.lam, dt=dt, estimator=est, freqs=fr)[
                        0
                    ]
                    for c, dt in refs
                    for est, fr in [_forcing_of(c, a.estimator, explicit)]
                ]
            )
        except ValueError as exc:
            return common.err(f"reference: {exc}")
    files = common.expand_inputs(a.files)
    if not files:
        return common.err("no input files (a folder is searched for *.csv)")
    out = Path(a.out) if a.out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    failed = 0
    for f in files:
        try:
            cols, dt = read_recording(f)
        except RecordingError as exc:
            failed += 1
            print(f"hoid-fsim: error: {exc}", file=sys.stderr)
            if a.json:
                print(json.dumps({"file": str(f), "error": str(exc)}))
            continue
        try:
            estimator, freqs = _forcing_of(cols, a.estimator, explicit)
        except ValueError as exc:
            failed += 1
            print(f"hoid-fsim: error: {f}: {exc}", file=sys.stderr)
            if a.json:
                print(json.dumps({"file": str(f), "error": str(exc)}))
            continue
        tr, s = identify_arrays(
            cols["t"], cols["e"], cols["u"], nk=nk, lam=a.lam if estimator == a.estimator else None,
            dt=dt, estimator=estimator, freqs=freqs,
        )  # fmt: skip
        s = {"file": str(f), **s}
        dropped = rejections(tr["status"])
        s["rejected_rows"] = {k: [i + 2 for i in v] for k, v in dropped.items() if v}  # CSV rows
        why = no_estimate_reason(s, dt)
        if why:
            s["error"] = why
            failed += 1
        if names:
            dets = run_on_traces(
                tr, names, dt, reference, (cols["e"], cols["u"]), nk, s["lam"], estimator, settings
            )
            rnd = lambda v: None if v is None else round(v, 6)  # noqa: E731
            s["detections"] = {d.name: rnd(d.t_d) for d in dets}
            s["alarms"] = {d.name: rnd(d.t_alarm) for d in dets}
            s["detection_events"] = {d.name: [ev.asdict() for ev in d.events] for d in dets}
            if settings:
                s["detector_settings"] = settings
            s["time_origin"] = "seconds from the file's first sample"
        if out:
            name = (
                f.stem
                if len(files) == 1 or f.parent == files[0].parent
                else "_".join(f.with_suffix("").parts[-2:])
            )
            dest = out / f"{name}.estimates.csv"
            write_columns(dest, {k: tr[k] for k in TRACE_COLUMNS})
            s["estimates_file"] = str(dest)
        if a.json:
            print(json.dumps(s))
        else:
            print(format_file(s, cols))
    return 1 if failed else 0


def format_file(s: dict, cols: dict) -> str:
    """The terminal lines of one identified file: its estimates (or why there are none), the
    samples dropped, and each detector's detections."""
    from ..ident.summary import REJECTION_REASONS, bad_column

    fmt = lambda v, nd=4: "-" if v is None else f"{v:.{nd}g}"  # noqa: E731
    head = f"{s['file']}: {s['n_samples']} samples, {s['estimator'].upper()}"
    if s.get("error"):
        lines = [f"{head}: no estimate: {s['error']}"]
    else:
        m = s["median_last_20s"]
        lines = [
            f"{head}, tau {s['tau']:.2f} s;  median of the last 20 s: "
            + "  ".join(f"{k} {fmt(m[k])}" for k in PARAMS)
        ]
    for name, rows in s.get("rejected_rows", {}).items():
        col = {r: bad_column(cols["e"][r - 2], cols["u"][r - 2]) for r in rows[:5]}
        shown = ", ".join(f"row {r} ({col[r]} = {cols[col[r]][r - 2]:g})" for r in rows[:5])
        more = f" and {len(rows) - 5} more" if len(rows) > 5 else ""
        lines.append(f"  dropped {len(rows)} sample(s), {REJECTION_REASONS[name]}: {shown}{more}")
    for name, evs in (s.get("detection_events") or {}).items():
        if not evs:
            lines.append(f"  {name:10s} no detection")
            continue
        shown = ", ".join(f"t_d {ev['t_d']:.2f} s (alarm {ev['t_alarm']:.2f} s)" for ev in evs[:4])
        more = f" and {len(evs) - 4} more (--json lists every one)" if len(evs) > 4 else ""
        lines.append(f"  {name:10s} {len(evs)} detection(s): {shown}{more}")
    if s.get("detection_events") is not None:
        lines.append("  (times in s from the file's first sample)")
    return "\n".join(lines)
