"""Accuracy of the online estimator against the simulated pilots' ground truth (prints tables).

    python benchmarks/ident_accuracy.py [--seed S]

1. Delay bank: chosen tau vs the true tau (0.24 ... 0.34 s) in TI1 and TI2, with and without
   remnant (median of the choice over the last 20 s of the window).
2. Bias of ARX(2,2), nk = 28: median and spread (IQR across runs) of est / truth - 1 of each
   parameter in TI1 and TI2 for remnant fractions 0.05, 0.15, 0.30 over the population
   (8 subjects x 3 repetitions per cell; statistics over the last 40 s of each window, where
   the pilot is time-invariant apart from the slow gain drift).
"""

from __future__ import annotations

import argparse

import numpy as np

from hoid_fsim.ident.d2c import Status
from hoid_fsim.ident.estimator import BatchEstimator, DelayBank
from hoid_fsim.pilot.population import nominal_subject, population
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.scenario import load_scenario

TRUTH = {"Ke": "Ke_true", "Kedot": "Kedot_true", "wnm": "wnm_true", "zeta_nm": "zeta_true"}


def delay_bank(seed):
    taus = np.round(np.arange(0.24, 0.345, 0.01), 2)
    print("Delay bank (nk 21..39): chosen tau [s] vs truth, median over the last 20 s")
    print(f"{'cond':5s} {'remnant':>8s} " + " ".join(f"{t:5.2f}" for t in taus) + "   exact  |err|<=0.01")
    for cond in ("ti1", "ti2"):
        sc = load_scenario(cond)
        for rem in (0.0, 0.15):
            specs = [
                RunSpec(sc, nominal_subject(0, tau=float(t)), seed=seed, remnant=rem, drift=rem > 0)
                for t in taus
            ]
            r = simulate(specs)
            w = r.window(0)
            tr = DelayBank(len(specs)).run(r["e"][:, w], r["u"][:, w])
            got = np.median(tr["tau"][:, -2000:], axis=1)
            exact = np.mean(np.isclose(got, taus))
            near = np.mean(np.abs(got - taus) <= 0.0101)
            print(
                f"{cond:5s} {rem:8.2f} "
                + " ".join(f"{g:5.2f}" for g in got)
                + f"   {100 * exact:4.0f} %  {100 * near:4.0f} %"
            )


def bias(seed):
    subs = population(seed)
    print(
        "\nBias of ARX(2,2) nk=28 vs truth: median [IQR] of est/truth - 1 over 24 runs per cell"
        " (last 40 s of the window)"
    )
    print(f"{'cond':5s} {'remnant':>8s}" + "".join(f"{k:>22s}" for k in TRUTH) + f"{'no d2c':>9s}")
    for cond in ("ti1", "ti2"):
        sc = load_scenario(cond)
        for rem in (0.05, 0.15, 0.30):
            specs = [RunSpec(sc, s, seed=seed, rep=rep, remnant=rem) for s in subs for rep in range(3)]
            r = simulate(specs)
            w = r.window(0)
            tr = BatchEstimator(len(specs), nk=28).run(r["e"][:, w], r["u"][:, w])
            tail = slice(-4000, None)
            ok = tr["status"][:, tail] == Status.OK
            cells = []
            for k, tk in TRUTH.items():
                est = np.where(ok, tr[k][:, tail], np.nan)
                rel = np.nanmedian(est, axis=1) / np.median(r[tk][:, w][:, tail], axis=1) - 1
                q1, q2, q3 = np.nanpercentile(rel, [25, 50, 75])
                cells.append(f"{100 * q2:+7.0f}% [{100 * q1:+4.0f},{100 * q3:+4.0f}]")
            no_d2c = 1 - ok.mean()
            clip = int(r.extra["remnant_clipped"].sum())
            note = (
                f"   ({clip} runs capped at 90 % of the attainable fraction, achieved median "
                f"{np.median(r.remnant_achieved):.2f})"
                if clip
                else ""
            )
            print(
                f"{cond:5s} {rem:8.2f}" + "".join(f"{c:>22s}" for c in cells) + f"{100 * no_d2c:8.0f}%" + note
            )


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    delay_bank(a.seed)
    bias(a.seed)
