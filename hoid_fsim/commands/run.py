"""``hoid-fsim run``: one closed-loop run with the online monitor."""

from __future__ import annotations

import json
from pathlib import Path

from ..detect.names import DEFAULT_DETECT, parse_names
from . import common


def add(sub) -> None:
    r = sub.add_parser("run", help="fly one scenario headless with a simulated pilot and the monitor")
    common.scenario_arg(r)
    common.engine_arg(r)
    common.pilot_args(r)
    r.add_argument("--out", metavar="DIR", help="write recording.csv, summary.json and run.png here")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="fly S seconds instead of the scenario's run (longer: the forcing repeats every "
        "81.92 s and the last dynamics go on; shorter: later changes are left out)",
    )
    common.estimator_args(r)
    r.add_argument("--no-monitor", action="store_true", help="closed loop only, no estimator")
    common.detect_arg(r, DEFAULT_DETECT, "detectors in the monitor")
    common.settings_arg(r)
    common.population_arg(r)
    r.set_defaults(func=main)


def main(a) -> int:
    from ..experiment.single import format_summary, run_scenario
    from ..task.scenario import ScenarioError, load_scenario, with_duration

    try:
        sc = load_scenario(a.scenario)
        if a.duration is not None:
            sc = with_duration(sc, a.duration)
    except ScenarioError as exc:
        return common.err(str(exc))
    if sc.engine == "airframe" and a.engine not in (None, "airframe"):
        return common.err(f"{sc.path}: an airframe scenario runs on its own engine, not --engine {a.engine}")
    who = (
        "Zaal's nominal pilot" if a.subject == 0 else f"subject {a.subject} of the {a.population} population"
    )
    common.note(f"run: {sc.name}, {sc.duration:.1f} s of flight, {who}, seed {a.seed}")
    factory = None
    if not a.no_monitor:
        from ..monitoring.stream import monitor_factory

        try:
            factory = monitor_factory(
                nk=a.nk,
                lam=a.lam,
                detectors=parse_names(a.detect),
                estimator=a.estimator,
                settings=a.settings,
            )
        except ValueError as exc:
            return common.err(str(exc))
        common.compile_notice()
    out = Path(a.out) if a.out else None
    try:  # streamed: recording.csv is written as the flight goes, nothing per sample is kept
        with common.progress_bar(sc.n_samples, "flight") as bar:
            res = run_scenario(
                sc, subject=a.subject, seed=a.seed, engine=a.engine, monitor_factory=factory,
                variant=a.population, progress=bar, keep=False,
                recording=out / "recording.csv" if out else None,
            )  # fmt: skip
    except (ValueError, RuntimeError) as exc:
        return common.err(str(exc))
    except OSError as exc:
        return common.err(f"cannot write the recording: {exc}")
    if factory is not None:
        from ..kernels import mark_compiled

        mark_compiled()
    if out:
        paths = res.write(out)
        res.summary["files"] = [str(p) for p in paths]
        (out / "summary.json").write_text(json.dumps(res.summary, indent=2) + "\n")
    if a.json:
        print(json.dumps(res.summary))
    else:
        print(format_summary(res.summary))
        if a.out:
            print(f"  wrote {', '.join(res.summary['files'])}")
    return 0
