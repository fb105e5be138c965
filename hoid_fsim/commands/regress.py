"""``hoid-fsim regress``: the scenarios' ``[expect]`` tables as regression tests."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from . import common


def add(sub) -> None:
    g = sub.add_parser(
        "regress",
        help="fly scenarios that carry an [expect] table and check every expectation (JUnit XML)",
    )
    g.add_argument(
        "paths",
        nargs="+",
        metavar="PATH",
        help="scenario files, folders of *.toml, names of installed scenarios, or 'installed' for every one",
    )
    g.add_argument("--junit", metavar="FILE", help="also write a JUnit XML report here")
    g.add_argument(
        "--jobs",
        type=int,
        default=os.cpu_count() or 1,
        help=f"scenarios flown in parallel (default: one per core, {os.cpu_count() or 1} here)",
    )
    g.add_argument("--json", action="store_true", help="one JSON object per check")
    g.set_defaults(func=main)


def main(a) -> int:
    from ..experiment.regress import format_table, junit_xml, run_regress
    from ..task.scenario import ScenarioError

    if a.jobs < 1:
        return common.err(f"--jobs must be >= 1, got {a.jobs}")
    t0 = time.perf_counter()

    def progress(done, total):
        print(f"regress: {done}/{total} scenarios flown", file=sys.stderr, flush=True)

    try:
        results = run_regress(a.paths, jobs=a.jobs, progress=progress)
    except (ScenarioError, FileNotFoundError) as exc:
        return common.err(str(exc))
    secs = time.perf_counter() - t0
    if a.json:
        for r in results:
            print(json.dumps(r.asdict()))
    else:
        print(format_table(results))
    fails = sum(not r.ok for r in results)
    print(f"regress: {len(results) - fails} of {len(results)} checks hold ({secs:.0f} s)", file=sys.stderr)
    if a.junit:
        Path(a.junit).parent.mkdir(parents=True, exist_ok=True)
        Path(a.junit).write_text(junit_xml(results, secs))
    return 1 if fails else 0
