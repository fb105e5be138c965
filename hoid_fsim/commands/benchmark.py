"""``hoid-fsim benchmark``: every registered detector on unseen seeds: whole flights over
population variants and the sweep of pilots (the headline), then the paper's per-run rules."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..detect.names import NAMES, parse_names
from ..pilot.names import BENCHMARK_SEEDS, SWEEP_NAMES, VARIANT_NAMES
from . import common

#: the default seed of both parts: one, so that the default suite takes minutes, not an hour
DEFAULT_SEEDS = str(BENCHMARK_SEEDS[0])


def add(sub) -> None:
    b = sub.add_parser(
        "benchmark",
        help="score the detectors on unseen pilots: whole flights over the populations and the sweep, "
        "and the paper's per-run rules",
    )
    b.add_argument(
        "--populations",
        default=",".join(VARIANT_NAMES + SWEEP_NAMES),
        metavar="NAMES",
        help="whole flights: population variants and sweep points, comma-separated (default: every variant "
        "and every sweep point)",
    )
    b.add_argument(
        "--variants",
        default=",".join(VARIANT_NAMES),
        metavar="NAMES",
        help=f"the per-run table's population variants (default: all, {','.join(VARIANT_NAMES)})",
    )
    b.add_argument(
        "--seeds",
        default=DEFAULT_SEEDS,
        help=f"seeds, comma-separated (default {DEFAULT_SEEDS}; add 302, 303: a seed is one draw of 8 "
        "pilots); a seed that tuned a detector or calibrated the population is refused",
    )
    b.add_argument(
        "--detect",
        default=",".join(NAMES),
        metavar="NAMES",
        help=f"the per-run table's detectors, comma-separated (default: all, {', '.join(NAMES)})",
    )
    b.add_argument("--no-flights", action="store_true", help="leave the whole flights out")
    b.add_argument("--no-per-run", action="store_true", help="leave the paper's per-run table out")
    b.add_argument(
        "--airframe",
        action="store_true",
        help="add the airframe table (JSBSim c172: every event per run with its bound, and 15 min cycle "
        "and steady flights, for LOOP-W, LOOP, GLR and PCUSUM whatever --detect says; about 3 min more "
        "on 2 cores)",
    )
    b.add_argument(
        "--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: one per CPU)"
    )
    b.add_argument(
        "--out",
        default="out/benchmark",
        metavar="DIR",
        help="folder for benchmark.md, .json, .png, flights.png and airframe.png (default out/benchmark)",
    )
    b.add_argument(
        "--allow-tuned-seeds",
        action="store_true",
        help="score on tuning seeds anyway, with a warning in every output",
    )
    b.set_defaults(func=main)


def _bar(total: int, what: str):
    from tqdm import tqdm

    bar = tqdm(total=total, desc=what, unit="job", file=sys.stderr, disable=not sys.stderr.isatty())
    return bar, lambda done, n: bar.update(done - bar.n)


def main(a) -> int:
    from ..experiment import benchmark_report as rep
    from ..experiment.benchmark import LeakError, run_benchmark, run_flights_benchmark

    try:
        variants = [v.strip() for v in a.variants.split(",") if v.strip()]
        pops = [v.strip() for v in a.populations.split(",") if v.strip()]
        seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
        names = parse_names(a.detect)
    except ValueError as exc:
        return common.err(str(exc))
    out = Path(a.out)
    md, js, paths = [], {}, []
    try:
        if not a.no_flights:
            bar, progress = _bar(len(pops) * len(seeds), "whole flights")
            try:
                fr = run_flights_benchmark(
                    pops, seeds, jobs=a.jobs, allow_tuned=a.allow_tuned_seeds, progress=progress
                )
            finally:
                bar.close()
            ftable, fpaths = rep.write_flights(fr, out)
            paths += fpaths
            md.append(rep.flights_markdown(fr, ftable))
            js["flights"] = json.loads(fpaths[1].read_text())
            print(rep.flights_terminal(fr, ftable))
            print(f"\nwhole flights: {len(fr.jobs)} populations x seeds in {fr.wall_s:.0f} s\n")
            if fr.leaks:
                print(rep.leak_banner(fr))  # type: ignore[arg-type]  # the same leaks field
        if not a.no_per_run:
            bar, progress = _bar(len(variants) * len(seeds), "per-run experiments")
            try:
                r = run_benchmark(
                    variants, seeds, names, jobs=a.jobs, allow_tuned=a.allow_tuned_seeds, progress=progress
                )
            finally:
                bar.close()
            table, rpaths = rep.write(r, out)
            paths += rpaths
            md.append(
                rep.markdown(r, table).replace("# hoid-fsim benchmark\n", "## The paper's per-run rules\n", 1)
            )
            js["per_run"] = rep.to_json(r, table)
            print(rep.terminal_table(r, table))
            print(f"\nper run: {len(r.jobs)} experiments in {r.wall_s:.0f} s")
            if r.leaks:
                print(rep.leak_banner(r))
        if a.airframe:
            from ..experiment.airframe_bench import NAMES as AIRFRAME_NAMES
            from ..experiment.airframe_bench import n_jobs, run_airframe_benchmark

            bar, progress = _bar(n_jobs(seeds), "airframe")
            try:
                ar = run_airframe_benchmark(
                    seeds, AIRFRAME_NAMES, jobs=a.jobs, allow_tuned=a.allow_tuned_seeds, progress=progress
                )
            finally:
                bar.close()
            atable, apaths = rep.write_airframe(ar, out)
            paths += apaths
            md.append(rep.airframe_markdown(ar, atable))
            js["airframe"] = json.loads(apaths[1].read_text())
            print("\n" + rep.airframe_terminal(ar, atable))
            print(f"\nairframe: {len(ar.per_run)} per-run jobs and the flights in {ar.wall_s:.0f} s")
            if ar.leaks:
                print(rep.leak_banner(ar))  # type: ignore[arg-type]  # the same leaks field
    except (LeakError, ValueError) as exc:
        return common.err(str(exc))
    if md:  # one report: the whole flights first
        (out / "benchmark.md").write_text("# hoid-fsim benchmark\n\n" + "\n".join(md))
        (out / "benchmark.json").write_text(json.dumps(js, indent=1, default=float) + "\n")
    files = {str(p) for p in paths} | {str(out / "benchmark.md"), str(out / "benchmark.json")}
    print(f"-> {', '.join(sorted(files))}")
    return 0
