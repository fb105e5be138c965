"""``hoid-fsim``: the command line (thin: parse, call, print)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _err(msg: str) -> int:
    print(f"hoid-fsim: error: {msg}", file=sys.stderr)
    return 2


def cmd_run(a) -> int:
    from .experiment.single import format_summary, run_scenario
    from .task.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(a.scenario)
    except ScenarioError as exc:
        return _err(str(exc))
    if sc.engine == "airframe" and a.engine not in (None, "airframe"):
        return _err(f"{sc.path}: an airframe scenario runs on its own engine, not --engine {a.engine}")
    factory = None
    try:
        res = run_scenario(sc, subject=a.subject, seed=a.seed, engine=a.engine, monitor_factory=factory)
    except (ValueError, RuntimeError) as exc:
        return _err(str(exc))
    if a.out:
        paths = res.write(Path(a.out))
        res.summary["files"] = [str(p) for p in paths]
        (Path(a.out) / "summary.json").write_text(json.dumps(res.summary, indent=2) + "\n")
    if a.json:
        print(json.dumps(res.summary))
    else:
        print(format_summary(res.summary))
        if a.out:
            print(f"  wrote {', '.join(res.summary['files'])}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hoid-fsim",
        description="Online identification of a pilot's manual control and detection of adaptation.",
    )
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="fly one scenario headless with a simulated pilot and the monitor")
    r.add_argument("scenario", help="scenario file, or the name of an installed one (e.g. tv12f-t5)")
    r.add_argument("--engine", choices=("jsbsim", "native"), default=None,
                   help="CE engine (default: the scenario's, else jsbsim)")
    r.add_argument("--subject", type=int, default=1, help="simulated subject 1-8, 0 = nominal (default 1)")
    r.add_argument("--seed", type=int, default=0, help="seed of the population and the run (default 0)")
    r.add_argument("--out", metavar="DIR", help="write recording.csv, summary.json and run.png here")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.set_defaults(func=cmd_run)
    return p


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
