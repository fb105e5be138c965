"""``hoid-fsim scenarios``: the installed scenarios, one line each."""

from __future__ import annotations

import json

from . import common


def add(sub) -> None:
    s = sub.add_parser("scenarios", help="list the installed scenarios (a name runs as SCENARIO)")
    s.add_argument("--json", action="store_true", help="one JSON object per scenario and line")
    s.set_defaults(func=main)


def main(a) -> int:
    from ..task.expect import change_times
    from ..task.scenario import ScenarioError, builtin_scenarios, load_scenario

    rows = []
    for name in sorted(builtin_scenarios()):
        try:
            sc = load_scenario(name)
        except ScenarioError as exc:  # an installed file that does not load is a bug: say which
            return common.err(str(exc))
        rows.append(
            {
                "name": name,
                "vehicle": "airframe" if sc.ce is None else "CE",
                "duration": sc.duration,
                "changes": len(change_times(sc)),
                "description": sc.description,
            }
        )
    for r in rows:
        if a.json:
            print(json.dumps(r))
        else:
            print(f"{r['name']:24s} {r['vehicle']:8s} {r['duration']:7.1f} s  {r['changes']:3d} changes  "
                  f"{r['description']}")  # fmt: skip
    return 0
