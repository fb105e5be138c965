"""``hoid-fsim benchmark``: every registered detector on unseen seeds."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ..detect.names import NAMES, parse_names
from ..pilot.names import BENCHMARK_SEEDS as BENCH_SEEDS
from ..pilot.names import VARIANT_NAMES
from . import common


def add(sub) -> None:
    b = sub.add_parser(
        "benchmark", help="score the registered detectors over population variants on unseen seeds"
    )
    b.add_argument(
        "--variants",
        default=",".join(VARIANT_NAMES),
        help=f"population variants, comma-separated (default: all, {','.join(VARIANT_NAMES)})",
    )
    b.add_argument(
        "--seeds",
        default=",".join(map(str, BENCH_SEEDS)),
        help=f"seeds, comma-separated (default {','.join(map(str, BENCH_SEEDS))}); a seed that "
        "tuned a detector or calibrated the population is refused",
    )
    b.add_argument(
        "--detect",
        default=",".join(NAMES),
        metavar="NAMES",
        help=f"detectors, comma-separated (default: every registered one, {', '.join(NAMES)})",
    )
    b.add_argument(
        "--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: one per CPU)"
    )
    b.add_argument(
        "--out",
        default="out/benchmark",
        metavar="DIR",
        help="folder for benchmark.md, .json, .png (default out/benchmark)",
    )
    b.add_argument(
        "--allow-tuned-seeds",
        action="store_true",
        help="score on tuning seeds anyway, with a warning in every output",
    )
    b.set_defaults(func=main)


def main(a) -> int:
    from tqdm import tqdm

    from ..experiment.benchmark import LeakError, run_benchmark
    from ..experiment.benchmark_report import leak_banner, terminal_table, write

    try:
        variants = [v.strip() for v in a.variants.split(",") if v.strip()]
        seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
        names = parse_names(a.detect)
    except ValueError as exc:
        return common.err(str(exc))
    bar = tqdm(
        total=len(variants) * len(seeds),
        desc="benchmark",
        unit="experiment",
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
    )

    def progress(done, total):
        bar.update(done - bar.n)

    try:
        r = run_benchmark(
            variants, seeds, names, jobs=a.jobs, allow_tuned=a.allow_tuned_seeds, progress=progress
        )
    except (LeakError, ValueError) as exc:
        bar.close()
        return common.err(str(exc))
    bar.close()
    table, paths = write(r, Path(a.out))
    print(terminal_table(r, table))
    print(f"\n{len(r.jobs)} experiments in {r.wall_s:.0f} s -> {', '.join(map(str, paths))}")
    if r.leaks:
        print(leak_banner(r))
    return 0
