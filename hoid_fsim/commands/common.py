"""What the command modules share: errors, argument groups, input helpers."""

from __future__ import annotations

import sys
from contextlib import contextmanager
from pathlib import Path

from ..ident.iv import LAMBDA_IV
from ..params import DELAY, ESTIMATORS, LAMBDA, NK
from ..pilot.names import ALL_VARIANT_NAMES, DEFAULT_VARIANT, VARIANT_NAMES


def err(msg: str) -> int:
    print(f"hoid-fsim: error: {msg}", file=sys.stderr)
    return 2


def note(msg: str) -> None:
    """A line for the user on stderr, at once (stdout stays the result's)."""
    print(msg, file=sys.stderr, flush=True)


def compile_notice() -> None:
    """Say so when this version's compiled kernels are not in numba's cache yet: the first run
    after an install or an update compiles them, which takes about half a minute."""
    from ..kernels import cache_dir, cold

    if cold():
        note(
            "compiling the numerical kernels once (about 30 s, the first run after an install or an "
            f"update; cached in {cache_dir()})"
        )


@contextmanager
def progress_bar(total: int, what: str):
    """``progress(i, n)`` for a long loop: a bar on stderr when it is a terminal, else nothing."""
    if not sys.stderr.isatty():
        yield None
        return
    from tqdm import tqdm

    with tqdm(total=total, unit=" samples", desc=what, file=sys.stderr, leave=False, mininterval=0.5) as bar:

        def progress(i: int, n: int) -> None:
            bar.update(i - bar.n)

        yield progress


def expand_inputs(items: list[str]) -> list[Path]:
    out: list[Path] = []
    for it in items:
        p = Path(it)
        out.extend(sorted(p.rglob("*.csv")) if p.is_dir() else [p])
    return out


def scenario(arg: str):
    from ..task.scenario import load_scenario

    return load_scenario(arg)


def bridge_args(a):
    if not a.bridge:
        return None
    args = ["--mavlink", a.bridge]
    if a.signing_key:
        args += ["--signing-key", a.signing_key]
    if a.tlog:
        args += ["--tlog", a.tlog]
    if getattr(a, "adaptation_severity", None):
        args += ["--adaptation-severity", a.adaptation_severity]
    return args


def bus_args(p, station=True) -> None:
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint of the hub (default: the hub of a running 'hoid-fsim stack', which "
        "announces it, else tcp/127.0.0.1:7447; repeatable)",
    )
    p.add_argument("--config", metavar="FILE", help="zenoh config file (JSON5), e.g. a secure profile")
    if station:
        p.add_argument("--station", default="s1", help="station id (default s1)")


def scenario_arg(p) -> None:
    """The ``SCENARIO`` positional, as every command that flies one takes it."""
    p.add_argument(
        "scenario",
        help="scenario file (.toml), or the name of an installed one ('hoid-fsim scenarios' lists "
        "them: ti1, ti2, tv12s-t5 ... tv12f-t15, c172-sas-off, ce-switch-1h, ...)",
    )


def pilot_args(p) -> None:
    """``--subject`` and ``--seed`` of the simulated pilot."""
    p.add_argument(
        "--subject",
        type=int,
        default=1,
        help="simulated subject 1-8 of the population, 0 = Zaal's nominal pilot",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the population and of the run")


def engine_arg(p) -> None:
    p.add_argument(
        "--engine",
        choices=("jsbsim", "native"),
        default=None,
        help="CE engine (default: the scenario's, else jsbsim; an airframe scenario flies its own)",
    )


def detect_arg(p, default: str, what: str = "detectors run") -> None:
    """``--detect NAMES``, listing the names."""
    from ..detect.names import NAMES

    p.add_argument(
        "--detect",
        default=default,
        metavar="NAMES",
        help=f"{what}, comma-separated, from {', '.join(NAMES)} (default {default or 'none'})",
    )


def population_arg(p) -> None:
    p.add_argument(
        "--population",
        default=DEFAULT_VARIANT,
        choices=ALL_VARIANT_NAMES,
        metavar="NAME",
        help=f"simulated population: a variant ({', '.join(VARIANT_NAMES)}; default {DEFAULT_VARIANT}, "
        "calibrated to the paper's real pilots) or a point of the sweep (sweep-*, train-*: "
        "'hoid-fsim benchmark' and docs/task.md list them)",
    )


def estimator_args(p, default: str | None = "iv", note: str | None = None) -> None:
    """The online estimator's options, the same for every command that runs one."""
    p.add_argument(
        "--nk",
        default=None,
        help=f"ARX delay in samples, or 'auto' for the delay bank (default: the paper's {DELAY} s "
        f"at the data's rate, {NK} samples at 100 Hz, 17 at 60 Hz)",
    )
    p.add_argument(
        "--lam",
        type=float,
        default=None,
        help=f"the estimator's forgetting factor (default: rls {LAMBDA}, the paper's; iv {LAMBDA_IV})",
    )
    estimator_arg(p, default, note)


def settings_arg(p) -> None:
    """``--set DETECTOR.FIELD=VALUE``: a change to one registered detector setting."""
    p.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="DETECTOR.FIELD=VALUE",
        help="change one setting of a detector run (PCUSUM, CUSUM, GLR, LOOP), e.g. LOOP.skip=15 "
        "for recordings that begin with a learning phase or LOOP.h=12 for fewer alarms; "
        "repeatable (docs/cli.md, 'Detector settings')",
    )


def estimator_arg(p, default: str | None = "iv", note: str | None = None) -> None:
    """``--estimator``: whose estimates a user sees (the detectors read the RLS they were tuned on
    whichever is chosen). ``default`` None: the command resolves it, as ``note`` says."""
    if note is not None:
        d = note
    elif default == "iv":
        d = "default iv: the run's forcing function is known (the scenario's, or its start event's)"
    else:
        d = f"default {default}: the paper's reproduction"
    p.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        default=default,
        help="iv: recursive instrumental variables with forcing-function instruments (unbiased); "
        "rls: the paper's recursive least squares (biased by the remnant: wnm, zeta_nm several "
        f"times the truth). The detectors read the RLS they were tuned on either way ({d})",
    )
