"""``hoid-fsim session``: a participant through training and measurement blocks."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import common


def add(sub) -> None:
    se = sub.add_parser(
        "session", help="run a participant through a plan of runs (training, Latin-square blocks)"
    )
    se.add_argument("plan", nargs="?", metavar="PLAN.toml", help="the plan ('paper': the seed paper's)")
    se.add_argument("--out", metavar="DIR", help="sessions folder (default out/sessions)")
    se.add_argument("--no-pause", action="store_true", help="do not pause between runs")
    se.add_argument("--example", action="store_true", help="print an example plan and exit")
    se.add_argument(
        "--display-args",
        nargs=argparse.REMAINDER,
        help="the rest of the line goes to the display node (e.g. --calibration FILE)",
    )
    se.set_defaults(func=main)


def main(a) -> int:
    from ..human.session import PAPER_PLAN, PlanError, load_plan
    from ..nodes.session import run_session

    if a.example:
        print(PAPER_PLAN, end="")
        return 0
    if not a.plan:
        return common.err("give a PLAN.toml (or 'paper'; --example prints one)")
    try:
        plan = load_plan(a.plan)
    except PlanError as exc:
        return common.err(str(exc))
    out = Path(a.out or "out/sessions")
    runs = plan.runs()
    print(
        f"session: participant {plan.participant}, {len(runs)} runs ({plan.pilot} pilot, "
        f"{'realtime' if plan.is_realtime else 'lockstep'}), Latin-square row {plan.row}, "
        f"recorded under {out / plan.participant}",
        file=sys.stderr,
    )
    try:
        state = run_session(
            plan,
            out,
            no_pause=a.no_pause,
            display_args=a.display_args or (),
            log=lambda m: print(m, file=sys.stderr, flush=True),
        )
    except KeyboardInterrupt:
        return 130
    except RuntimeError as exc:
        return common.err(str(exc))
    print(
        json.dumps(
            {
                "participant": plan.participant,
                "complete": state["complete"],
                "runs": len(state["runs"]),
                "folder": str(out / plan.participant),
            }
        )
    )
    return 0 if state["complete"] else 1
