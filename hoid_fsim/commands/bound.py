"""``hoid-fsim bound``: the information limit of every change of a scenario (Lai's bound)."""

from __future__ import annotations

import json

from . import common


def add(sub) -> None:
    b = sub.add_parser(
        "bound",
        help="the least mean delay any detector can have for each change of a scenario (Lai's bound)",
    )
    common.scenario_arg(b)
    b.add_argument(
        "--subject",
        type=int,
        default=None,
        help="one simulated subject (0: Zaal's nominal pilot; default: 1-8)",
    )
    b.add_argument("--seed", type=int, default=0, help="seed of the population")
    common.population_arg(b)
    b.add_argument("--per-hour", type=float, default=1.0, metavar="R", help="false alarms per hour allowed")
    b.add_argument(
        "--mc",
        action="store_true",
        help="also measure each rate on simulated post-change data (the log-likelihood ratio of the two "
        "models' innovations; about 3 s per pilot and kind of change)",
    )
    b.add_argument(
        "--json", action="store_true", help="one JSON object per change and pilot, then the summary"
    )
    b.set_defaults(func=main)


def main(a) -> int:
    from ..experiment.bound import scenario_bounds, summarize
    from ..pilot.population import pick_subject, population
    from ..task.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(a.scenario)
        subs = (
            [pick_subject(a.subject, a.seed, a.population)]
            if a.subject is not None
            else population(a.seed, variant=a.population)
        )
        if not a.per_hour > 0:
            raise ValueError(f"--per-hour must be > 0, got {a.per_hour}")
        bounds = scenario_bounds(sc, subs, mc=a.mc, per_hour=a.per_hour)
    except (ScenarioError, ValueError) as exc:
        return common.err(str(exc))
    if not bounds:
        return common.err(f"{sc.name}: no change of the vehicle: nothing to detect")
    summ = summarize(bounds)
    if a.json:
        for b in bounds:
            print(json.dumps(b.asdict()))
        print(json.dumps({"scenario": sc.name, "per_hour": a.per_hour, "summary": summ}))
        return 0
    who = (
        "Zaal's nominal pilot"
        if a.subject == 0
        else (f"subject {a.subject}" if a.subject is not None else f"{len(subs)} pilots")
    )
    print(f"{sc.name}: {who} of the {a.population} population (seed {a.seed}); Lai's bound on the mean "
          f"delay at {a.per_hour:g} false alarm(s) per hour")  # fmt: skip
    print(f"  {'change':16s} {'remnant as simulated':>30s}   {'remnant level held equal':>30s}")
    for d, v in summ.items():
        sim = f"median {v['delay_median']:.2f} s, worst {v['delay_worst']:.2f} s"
        eq = f"median {v['delay_equal_median']:.2f} s, worst {v['delay_equal_worst']:.2f} s"
        print(f"  {d:16s} {sim:>30s}   {eq:>30s}")
    seen = set()
    print("  per pilot: KL rate [nats/s] as simulated / equal level (lines: the forcing function's share)"
          + ("; measured on simulated data" if a.mc else ""))  # fmt: skip
    for b in bounds:
        if (b.subject, b.direction) in seen:
            continue
        seen.add((b.subject, b.direction))
        per_s = 1.0 / sc.dt
        mc = ""
        if b.rate_mc is not None and b.rate_equal_mc is not None:
            mc = f";  measured {b.rate_mc * per_s:.2f} / {b.rate_equal_mc * per_s:.3f}"
        rates = f"{b.rate * per_s:7.2f} / {b.rate_equal * per_s:6.3f} (lines {b.lines / b.rate:4.0%})"
        print(
            f"    subject {b.subject} {b.direction:14s} {rates} -> {b.delay:.2f} / {b.delay_equal:.2f} s{mc}"
        )
    return 0
