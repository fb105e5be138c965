"""The seed paper's experiment (Sec. III) with simulated participants (no I/O).

8 subjects x (3 TI1, 3 TI2, 3 x TV12S-T5/T10/T15, 3 x TV12F-T5/T10/T15) = 192 runs. Runs of
equal length are simulated as one batch; online identification runs on each run's measurement
window (8192 samples, as the paper trims its data), from the start of the window.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..ident.select import batch_class
from ..params import NK, PARAMS, TRUTH_COLUMNS
from ..pilot.population import DEFAULT_VARIANT, Subject, population
from ..sim.loop import RunSpec, simulate
from ..task.scenario import CESchedule, load_scenario

#: (scenario, repetitions) per subject, Table 2 with the paper's three measurement blocks.
PLAN = [
    ("ti1", 3),
    ("ti2", 3),
    ("tv12s-t5", 3),
    ("tv12s-t10", 3),
    ("tv12s-t15", 3),
    ("tv12f-t5", 3),
    ("tv12f-t10", 3),
    ("tv12f-t15", 3),
]

TRUTH = {k: dict(TRUTH_COLUMNS)[k] for k in PARAMS}


@dataclass
class ExperimentData:
    """Everything the analysis needs, sample-aligned on the measurement window (t_m from 0)."""

    subjects: list[Subject]
    meta: list[dict]  # per run: subject, scenario, condition, rep, run_in, tv
    t: np.ndarray  # (T,) [s from the start of the window]
    est: dict[str, np.ndarray]  # (n, T) estimate traces (Ke, Kedot, wnm, zeta_nm, status, ...)
    truth: dict[str, np.ndarray]  # (n, T) truth (Ke, Kedot, wnm, zeta_nm)
    signals: dict[str, np.ndarray]  # (n, T) e, u
    rms_e: np.ndarray
    M: float
    dt: float
    extra: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.meta)

    def col(self, key: str) -> np.ndarray:
        return np.array([m[key] for m in self.meta])

    @property
    def tv(self) -> np.ndarray:
        return self.col("tv").astype(bool)


def _ce(spec: RunSpec) -> CESchedule:
    """The controlled element of one of the experiment's runs (a CE scenario by construction)."""
    assert spec.scenario.ce is not None
    return spec.scenario.ce


def plan_specs(seed: int, subjects: list[Subject], plan=PLAN) -> list[RunSpec]:
    specs: list[RunSpec] = []
    for sub in subjects:
        for name, reps in plan:
            sc = load_scenario(name)
            specs.extend(RunSpec(sc, sub, seed=seed, rep=r) for r in range(reps))
    return specs


def run_experiment(
    seed: int = 0,
    n_subjects: int = 8,
    engine: str = "native",
    plan=PLAN,
    progress=None,
    variant: str = DEFAULT_VARIANT,
    estimator: str = "rls",
) -> ExperimentData:
    """Simulate the protocol with a population ``variant`` and identify every run online.
    ``progress(done, total, label)``."""
    subjects = population(seed, n_subjects, variant)
    specs = plan_specs(seed, subjects, plan)
    groups: dict[int, list[int]] = {}
    for i, s in enumerate(specs):
        groups.setdefault(s.scenario.n_samples, []).append(i)
    n = len(specs)
    T = specs[0].scenario.n_window
    e = np.empty((n, T))
    u = np.empty((n, T))
    truth = {k: np.empty((n, T)) for k in TRUTH}
    rms = np.empty(n)
    max_abs_e = np.empty(n)  # over the whole run, run-in included: a lost loop shows here
    done = 0
    for _, idx in sorted(groups.items()):
        lr = simulate([specs[i] for i in idx], engine=engine)
        w = lr.window(0)
        e[idx], u[idx] = lr["e"][:, w], lr["u"][:, w]
        for k, tk in TRUTH.items():
            truth[k][idx] = lr[tk][:, w]
        rms[idx] = lr.rms_e()
        max_abs_e[idx] = np.abs(lr["e"]).max(axis=1)
        done += len(idx)
        if progress:
            progress(done, n, "simulated")
    est = batch_class(estimator)(n, nk=NK).run(e, u)
    if progress:
        progress(n, n, "identified")
    sc0 = specs[0].scenario
    meta = []
    for s in specs:
        cond = s.scenario.condition
        meta.append(
            dict(
                subject=s.subject.id,
                scenario=s.scenario.name,
                condition=cond,
                rep=s.rep,
                run_in=s.scenario.run_in,
                tv=_ce(s).time_varying,
            )
        )
    M = next(_ce(s).M for s in specs if _ce(s).time_varying)
    return ExperimentData(
        subjects,
        meta,
        np.arange(T) * sc0.dt,
        est,
        truth,
        {"e": e, "u": u},
        rms,
        M,
        sc0.dt,
        extra={"seed": seed, "variant": variant, "max_abs_e": max_abs_e, "estimator": estimator},
    )
