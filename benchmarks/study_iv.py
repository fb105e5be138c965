"""Study (not a test; prints figures): would an instrumental-variable estimator remove the ARX
remnant bias, and would the detectors gain from it? (issue #4)

The simulated experiment (8 subjects x 24 runs, seed 0) is identified three ways:
- RLS: the project's online estimator (ARX(2,2), nk = 28, lambda = 0.99609);
- batch IV over each whole window, instruments = lagged forcing function f_t (known to the
  monitor: every loop message carries ``ft``; uncorrelated with the remnant);
- recursive IV (RIV) with forgetting, same instruments, for online use.

It prints the bias (median over runs of median(estimate over the last 20 s) / truth - 1) in TI1
and TI2, the spread (IQR / median of Kedot over the last 20 s, TI1), and the CUSUM detector
tuned on training subjects and scored on validation subjects on the RIV traces, as
``hoid-fsim experiment`` does on the RLS traces.

    python benchmarks/study_iv.py [--lam 0.99609] [--lags 0,15,35,70]
"""

from __future__ import annotations

import argparse
import copy

import numpy as np

from hoid_fsim.experiment.analysis import score, split, tune_cusum
from hoid_fsim.experiment.protocol import run_experiment
from hoid_fsim.ident.d2c import d2c, d2c_arx
from hoid_fsim.task.scenario import load_scenario

NK = 28
PARAMS = ("Ke", "Kedot", "wnm", "zeta_nm")


def regressors(E, U, k, nk=NK):
    return np.stack([-U[:, k - 1], -U[:, k - 2], E[:, k - nk], E[:, k - nk - 1]], -1)


def batch_iv(e, u, f, lags, nk=NK):
    k = np.arange(nk + 3 + max(lags), e.size)
    phi = regressors(e[None], u[None], k, nk)[0]
    z = np.stack([f[k - nk - j] for j in lags], 1)
    return np.linalg.solve(z.T @ phi, z.T @ u[k])


def recursive_iv(E, U, f, lam, lags, nk=NK, p0=1e3):
    n, T = E.shape
    th = np.zeros((n, 4))
    P = np.tile(np.eye(4) * p0, (n, 1, 1))
    out = np.full((n, T, 4), np.nan)
    for k in range(nk + 3 + max(lags), T):
        phi = regressors(E, U, k, nk)
        z = np.broadcast_to(np.array([f[k - nk - j] for j in lags]), (n, 4))
        Pz = np.einsum("nij,nj->ni", P, z)
        K = Pz / (lam + np.einsum("ni,ni->n", phi, Pz))[:, None]
        th = th + K * (U[:, k] - np.einsum("ni,ni->n", phi, th))[:, None]
        P = (P - K[:, :, None] * np.einsum("ni,nij->nj", phi, P)[:, None, :]) / lam
        out[:, k] = th
    est = {p: np.full((n, T), np.nan) for p in PARAMS}
    for i in range(n):
        for k in range(300, T):
            r = d2c_arx(*out[i, k], 0.01)
            for j, p in enumerate(PARAMS):
                est[p][i, k] = r[j]
    return est


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lam", type=float, default=0.99609)
    ap.add_argument("--lags", default="0,15,35,70", help="instrument lags of f_t beyond nk [samples]")
    a = ap.parse_args()
    lags = tuple(int(x) for x in a.lags.split(","))
    d = run_experiment(seed=0)
    sc = load_scenario("ti1")
    f = sc.forcing_at(sc.run_in + d.t)  # the window's forcing function (the same in every run)
    E, U = d.signals["e"], d.signals["u"]
    cond = d.col("condition")
    tail = d.t >= d.t[-1] - 20.0
    pct = lambda v: f"{100 * v:+.0f}%"  # noqa: E731
    truth = {p: np.median(d.truth[p][:, tail], 1) for p in PARAMS}

    def bias(est, m):
        return {p: pct(np.nanmedian(np.nanmedian(est[p][m][:, tail], 1) / truth[p][m] - 1)) for p in PARAMS}

    riv = recursive_iv(E, U, f, a.lam, lags)
    for c in ("TI1", "TI2"):
        m = cond == c
        biv = {p: [] for p in PARAMS}
        for i in np.nonzero(m)[0]:
            th = batch_iv(E[i], U[i], f, lags)
            for p, v in zip(PARAMS, d2c(*th, 0.01)[:4]):
                biv[p].append(float(v) / truth[p][i] - 1)
        print(f"{c} bias  RLS {bias(d.est, m)}")
        print(f"{c} bias  batch IV { ({p: pct(np.nanmedian(v)) for p, v in biv.items()}) }")
        print(f"{c} bias  RIV (lambda {a.lam}) {bias(riv, m)}")
    m = cond == "TI1"

    def spread(est):
        x = est["Kedot"][m][:, tail]
        q = np.nanpercentile(x, [25, 75], axis=1)
        return float(np.median((q[1] - q[0]) / np.abs(np.nanmedian(x, 1))))

    print(f"Kedot spread (IQR / median, last 20 s, TI1): RLS {spread(d.est):.3f}, RIV {spread(riv):.3f}")
    train, val = split(d)
    for name, est in (("RLS", None), ("RIV", riv)):
        dd = d
        if est is not None:
            dd = copy.copy(d)
            dd.est = {**d.est, **est}
        c = tune_cusum(dd, train)
        s = score(dd, c["t_d"], c["t_alarm"], val)
        row = {
            p: f"TP {s[p]['TP']} FP {s[p]['FP']} FN {s[p]['FN']} TN {s[p]['TN']} acc {s[p]['acc']:.0f}%"
            for p in ("TV", "TI", "all")
        }
        print(
            f"CUSUM on {name} traces (h {c['config'].h:.1f}), validation subjects: {row}; "
            f"median TP lag {s['TV']['lag_median']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
