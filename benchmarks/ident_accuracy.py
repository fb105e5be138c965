"""Accuracy of the online estimators against the simulated pilots' ground truth, side by side
(prints tables; not a test).

    python benchmarks/ident_accuracy.py [--seed S] [--variants clean,paper] [--estimators rls,iv]
                                        [--nk 28|auto] [--sections accuracy,delay,transition,...]

Every estimator runs on the same simulated runs (native engine, each run's measurement window,
the estimator started at its first sample). The sections:

- ``accuracy``: TI1 and TI2 at remnant fractions 5 / 15 / 30 %, 8 subjects x 3 repetitions per
  cell. It reports the median over runs of |median(estimate over the last 20 s) / median(truth)
  - 1| per parameter, with the signed median in brackets. It also reports the share of samples
  with a continuous equivalent after the first 10 s (d2c), and the trace noise: the median over
  runs of std(log Kedot) over the last 20 s, with its ratio to the RLS's.
- ``delay``: the delay bank (nk 21..39) on each estimator. It reports how often the chosen tau
  (median over the last 20 s) is within 10 ms of the truth (TI1, TI2, remnant 15 %).
- ``transition``: TV12F-T5, 8 subjects x 3 repetitions. It reports the time from the pilot's
  own midpoint (the truth trace's half-way crossing of Kedot) until the estimate stays within
  20 % of the truth for 3 s, and the share of runs where that takes no more than 10 s.
- ``stability``: many runs over every population variant and condition, and one hour of
  TV12F-like flight (the forcing function repeated) with 60 s of a pilot who lets go (stick and
  display held). It counts non-finite estimates with status OK, theta beyond 1e6 and unstable
  A(q).
- ``cost``: the per-sample cost of ``OnlineEstimator.update`` on one run. It reports the ratios
  to the RLS measured in the same process.
- ``exact``: no remnant, no drift, the nominal pilot: the relative error of the four
  parameters at the end of TI1 and TI2, after one measurement window and after the same
  (periodic) window twice: the start's prior decays as lam^n.

Training seed 7 was used to choose the IV's settings (ident/iv.py); report on other seeds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hoid_fsim.ident.d2c import Status
from hoid_fsim.ident.estimator import DelayBank, OnlineEstimator
from hoid_fsim.ident.select import batch_class
from hoid_fsim.params import NK, PARAMS, TRUTH
from hoid_fsim.pilot.names import VARIANT_NAMES
from hoid_fsim.pilot.population import nominal_subject, population
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.scenario import load_scenario

SHORT = {"Ke": "Ke", "Kedot": "Kedot", "wnm": "wnm", "zeta_nm": "zeta"}
TAIL = 2000  # the last 20 s
WARM = 1000  # the first 10 s are warm-up


def estimate(name: str, E: np.ndarray, U: np.ndarray, nk) -> dict:
    """Traces of estimator ``name`` on runs (n, T)."""
    if nk == "auto":
        return DelayBank(E.shape[0], batch=batch_class(name)).run(E, U)
    return batch_class(name)(E.shape[0], nk=int(nk)).run(E, U)


def runs(cond: str, variant: str, seed: int, remnant=None, reps: int = 3):
    sc = load_scenario(cond)
    specs = [
        RunSpec(sc, s, seed=seed, rep=rep, remnant=remnant)
        for s in population(seed, variant=variant)
        for rep in range(reps)
    ]
    r = simulate(specs, engine="native")
    w = r.window(0)
    return r, w


def accuracy(seed: int, variants, estimators, nk) -> None:
    print(
        f"\n== accuracy (seed {seed}, nk {nk}): median |est/truth - 1| over 24 runs, last 20 s "
        "[signed median]; d2c after 10 s; noise = std(log Kedot), last 20 s"
    )
    for variant in variants:
        for cond in ("ti1", "ti2"):
            for rem in (0.05, 0.15, 0.30):
                r, w = runs(cond, variant, seed, rem)
                E, U = r["e"][:, w], r["u"][:, w]
                truth = {k: np.median(r[TRUTH[k]][:, w][:, -TAIL:], axis=1) for k in PARAMS}
                noise_rls = None
                for name in estimators:
                    tr = estimate(name, E, U, nk)
                    ok = tr["status"][:, WARM:] == Status.OK
                    cells = []
                    for k in PARAMS:
                        med = np.nanmedian(np.where(ok[:, -TAIL:], tr[k][:, -TAIL:], np.nan), axis=1)
                        rel = med / truth[k] - 1
                        a, sg = 100 * np.nanmedian(np.abs(rel)), 100 * np.nanmedian(rel)
                        cells.append(f"{SHORT[k]} {a:5.1f}% [{sg:+4.0f}]")
                    kd = np.where(ok[:, -TAIL:], tr["Kedot"][:, -TAIL:], np.nan)
                    with np.errstate(invalid="ignore", divide="ignore"):
                        noise = float(np.nanmedian(np.nanstd(np.log(np.abs(kd)), axis=1)))
                    if name == "rls":
                        noise_rls = noise
                    ratio = f" ({noise / noise_rls:.2f}x rls)" if noise_rls and name != "rls" else ""
                    print(
                        f"{variant:6s} {cond} rem {rem:.2f} {name:4s} "
                        + "  ".join(cells)
                        + f"  d2c {100 * ok.mean():5.1f}%  noise {noise:.3f}{ratio}",
                        flush=True,
                    )


def delay(seed: int, variants, estimators) -> None:
    print(f"\n== delay bank (seed {seed}): chosen tau within 10 ms of the truth, remnant 15 %")
    for variant in variants:
        for cond in ("ti1", "ti2"):
            r, w = runs(cond, variant, seed, 0.15)
            E, U = r["e"][:, w], r["u"][:, w]
            true_tau = np.median(r["tau_true"][:, w][:, -TAIL:], axis=1)
            for name in estimators:
                tr = DelayBank(E.shape[0], batch=batch_class(name)).run(E, U)
                got = np.median(tr["tau"][:, -TAIL:], axis=1)
                near = np.mean(np.abs(got - true_tau) <= 0.0101)
                print(f"{variant:6s} {cond} {name:4s} within 10 ms: {100 * near:5.1f} % of {got.size} runs")


def transition(seed: int, variants, estimators, nk) -> None:
    print(f"\n== fast transition (tv12f-t5, seed {seed}): time from the pilot's midpoint to within 20 %")
    for variant in variants:
        r, w = runs("tv12f-t5", variant, seed)
        E, U = r["e"][:, w], r["u"][:, w]
        K = r["Kedot_true"][:, w]
        for name in estimators:
            tr = estimate(name, E, U, nk)
            lags = []
            for j in range(K.shape[0]):
                k1, k2 = np.median(K[j, : int(20 / 0.01)]), np.median(K[j, -TAIL:])
                i_mid = int(np.argmax((K[j] - k1) / (k2 - k1) >= 0.5))
                ok = (tr["status"][j] == Status.OK) & (np.abs(tr["Kedot"][j] / K[j] - 1) <= 0.2)
                hold = int(3.0 / 0.01)
                good = np.convolve(ok.astype(float), np.ones(hold), "valid") >= hold  # ok from i on
                after = np.flatnonzero(good[i_mid:])
                lags.append(after[0] * 0.01 if after.size else np.inf)
            lags = np.array(lags)
            fin = lags[np.isfinite(lags)]
            print(
                f"{variant:6s} {name:4s} median {np.median(lags):5.1f} s (IQR "
                f"{np.percentile(fin, 25) if fin.size else np.nan:.1f}-"
                f"{np.percentile(fin, 75) if fin.size else np.nan:.1f}), <= 10 s in "
                f"{100 * np.mean(lags <= 10):.0f} % of {lags.size} runs, "
                f"never in {np.sum(~np.isfinite(lags))}",
                flush=True,
            )


def _check(tr) -> tuple[int, int, int]:
    ok = tr["status"] == Status.OK
    nonfinite = int(np.sum(ok & ~np.isfinite(tr["Kedot"])))
    th = np.stack([tr[k] for k in ("a1", "a2", "b0", "b1")], -1)
    big = int(np.sum(np.abs(np.nan_to_num(th)) > 1e6))
    a1, a2 = tr["a1"], tr["a2"]
    unstable = int(np.sum(ok & ~((np.abs(a2) < 1) & (np.abs(a1) < 1 + a2))))
    return nonfinite, big, unstable


def stability(seeds, estimators, nk) -> None:
    print("\n== stability: every variant x condition x seed, and one hour with 60 s let go")
    conds = ("ti1", "ti2", "tv12s-t5", "tv12f-t5", "tv12f-t15")
    n_runs = {name: 0 for name in estimators}
    bad = {name: np.zeros(3, int) for name in estimators}
    for seed in seeds:
        for variant in VARIANT_NAMES:
            for cond in conds:
                r, w = runs(cond, variant, seed, reps=1)
                for name in estimators:
                    tr = estimate(name, r["e"][:, w], r["u"][:, w], nk)
                    bad[name] += _check(tr)
                    n_runs[name] += r.n
    # one hour: the TV12F run's forcing function repeats; the pilot lets go for 60 s at 30 min
    sc = load_scenario("tv12f-t5")
    r = simulate([RunSpec(sc, population(seeds[0], variant="paper")[0], seed=seeds[0])], engine="native")
    w = r.window(0)
    reps = int(np.ceil(3600 / 81.92))
    E = np.tile(r["e"][0, w], reps)[None, :360000].copy()
    U = np.tile(r["u"][0, w], reps)[None, :360000].copy()
    E[0, 180000:186000] = E[0, 180000]
    U[0, 180000:186000] = 0.0
    for name in estimators:
        tr = estimate(name, E, U, nk)
        b = _check(tr)
        after = tr["status"][0, 186000 + 1000 :] == Status.OK
        bad[name] += b
        n_runs[name] += 1
        print(
            f"{name:4s} one hour: non-finite {b[0]}, |theta| > 1e6 {b[1]}, unstable A {b[2]}; "
            f"d2c in the 30 min after letting go {100 * after.mean():.1f} %"
        )
    for name in estimators:
        nf, big, un = bad[name]
        print(
            f"{name:4s} {n_runs[name]} runs: non-finite estimates {nf}, |theta| > 1e6 {big}, "
            f"unstable A(q) {un}"
        )


def cost(estimators) -> None:
    print("\n== cost: OnlineEstimator.update per sample, one TV12F run (ratios from this run)")
    sc = load_scenario("tv12f-t5")
    r = simulate([RunSpec(sc, population(1)[0], seed=1)], engine="native")
    e, u = r["e"][0].tolist(), r["u"][0].tolist()
    per = {}
    for name in estimators:
        best = np.inf
        for _ in range(3):
            est = OnlineEstimator(nk=NK, batch=batch_class(name))
            for a, b in zip(e[:200], u[:200]):  # compile
                est.update(a, b)
            est = OnlineEstimator(nk=NK, batch=batch_class(name))
            t0 = time.perf_counter()
            for a, b in zip(e, u):
                est.update(a, b)
            best = min(best, (time.perf_counter() - t0) / len(e))
        per[name] = best
    for name in estimators:
        print(f"{name:4s} {1e6 * per[name]:6.2f} us/sample  ({per[name] / per['rls']:.2f}x rls)")


def exact(estimators) -> None:
    print("\n== exact recovery: no remnant, no drift, nominal pilot; max relative error at the end")
    for cond in ("ti1", "ti2"):
        sc = load_scenario(cond)
        r = simulate([RunSpec(sc, nominal_subject(0), remnant=0.0, drift=False)], engine="native")
        w = r.window(0)
        nk = int(round(r["tau_true"][0, -1] / 0.01)) + 1  # the pilot's own delay
        e, u = r["e"][:, w], r["u"][:, w]  # one period of a steady, periodic loop
        for name in estimators:
            tr = estimate(name, np.tile(e, 2), np.tile(u, 2), nk)
            ends = (e.shape[1] - 1, -1)
            err = [max(abs(tr[k][0, i] / r[TRUTH[k]][0, -1] - 1) for k in PARAMS) for i in ends]
            tail = f"{err[0]:.1e} after one window, {err[1]:.1e} after two"
            print(f"{cond} {name:4s} max |est/truth - 1| = {tail}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=301)
    ap.add_argument("--variants", default="clean,paper")
    ap.add_argument("--estimators", default="rls,iv")
    ap.add_argument("--nk", default=str(NK), help="ARX delay, or 'auto' for the delay bank")
    ap.add_argument("--sections", default="accuracy,delay,transition,stability,cost,exact")
    ap.add_argument("--stability-seeds", default="301,302,303,304,305,306,307,308,309,310")
    a = ap.parse_args()
    variants = a.variants.split(",")
    ests = a.estimators.split(",")
    nk = a.nk if a.nk == "auto" else int(a.nk)
    secs = a.sections.split(",")
    t0 = time.perf_counter()
    if "accuracy" in secs:
        accuracy(a.seed, variants, ests, nk)
    if "delay" in secs:
        delay(a.seed, variants, ests)
    if "transition" in secs:
        transition(a.seed, variants, ests, nk)
    if "stability" in secs:
        stability([int(s) for s in a.stability_seeds.split(",")], ests, nk)
    if "cost" in secs:
        cost(ests)
    if "exact" in secs:
        exact(ests)
    print(f"\n({time.perf_counter() - t0:.0f} s)")
