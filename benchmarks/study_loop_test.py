"""Study (not a test; prints figures): a change test on the loop's data, with no estimator
between the data and the test, against the GLR on the RLS's estimates (#16).

The whole-flight oracle (``continuous_detection.py --estimator truth``) showed that the GLR
finds 75-99 % of the changes within 10 s on the pilots' true parameters and 9-12 % on the RLS's
estimates: the estimate's window noise is the limit. This study asks whether a test of the same
windows on the regression data itself does better. Per block of ``block`` s and stream, the
ARX(2,2) regression's sufficient statistics ``M_b = sum phi phi'``, ``c_b = sum phi u``,
``s_b = sum u^2`` (the paper's regressor, nk = 28). At each block end, for every test window of
the last ``L`` blocks against the ``R`` before it (the GLR's windows)::

    theta_R = M_R^-1 c_R                       (batch least squares on the reference)
    z       = c_L - M_L theta_R                (the test window's score at theta_R)
    V       = sigma_R^2 (M_L + M_L M_R^-1 M_L)  (its covariance with white equation error)
    g_L     = z' V^-1 z / 4                     (the Chow test's F statistic)

This is the local approach's score test (Benveniste, Basseville & Moustakides 1987) for the
least-squares criterion: the equation-error fit is biased by the remnant, but a change of the
pilot moves its pseudo-true parameter, which is what the test sees. With ``--hac`` the score's
covariance comes from the reference blocks' own scores (robust to a coloured equation error)
instead of ``sigma^2 M``. ``h`` is set for ``--per-hour`` false alarms per hour on the training
seeds' TI1 and TI2 flights and scored on ``--seeds`` as in ``continuous_detection.py``.

    python benchmarks/study_loop_test.py --train-seeds 11 --seeds 12 [--cache /tmp/cc]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from continuous_detection import flight, score, threshold  # noqa: I001  (run from benchmarks/)


def block_stats(e: np.ndarray, u: np.ndarray, nk: int, B: int):
    """Per block of ``B`` samples: ``M`` (nb, 4, 4), ``c`` (nb, 4), ``s`` (nb,), ``n`` (nb,)."""
    T = e.size
    i = np.arange(nk + 1, T)
    phi = np.stack([-u[i - 1], -u[i - 2], e[i - nk], e[i - nk - 1]], axis=1)
    y = u[i]
    nb = T // B
    blk = i // B
    keep = blk < nb
    phi, y, blk = phi[keep], y[keep], blk[keep]
    M = np.zeros((nb, 4, 4))
    np.add.at(M, blk, phi[:, :, None] * phi[:, None, :])
    c = np.zeros((nb, 4))
    np.add.at(c, blk, phi * y[:, None])
    s = np.bincount(blk, y * y, nb)
    n = np.bincount(blk, None, nb).astype(float)
    return M, c, s, n


def run_stream(st, cfg) -> tuple[list, np.ndarray]:
    """Events ``(t_d, t_alarm)`` and the statistic per block for one stream's block stats."""
    M, c, s, n = st
    nb = n.size
    P = lambda a: np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])  # noqa: E731
    PM, Pc, Ps, Pn = P(M), P(c), P(s), P(n)
    bs = cfg["block"]
    nbk = lambda x: max(1, int(round(x / bs)))  # noqa: E731
    Rmax, Rmin, Lmin, Lmax = nbk(cfg["ref"]), nbk(cfg["ref_min"]), nbk(cfg["L_min"]), nbk(cfg["L_max"])
    wait, skip = int(round(cfg["wait"] / bs)), nbk(cfg["skip"])
    armed = skip
    stat = np.zeros(nb)
    events = []
    eye = np.eye(4)
    for k in range(nb):
        since = k + 1 - armed
        if since < Rmin + Lmin:
            continue
        Ls = np.arange(1, min(Lmax, since - Rmin) + 1)
        Rs = np.minimum(Rmax, since - Ls)
        e_ = k + 1
        a = e_ - Ls
        b = a - Rs
        ML, cL = PM[e_] - PM[a], Pc[e_] - Pc[a]
        MR, cR, sR, nR = PM[a] - PM[b], Pc[a] - Pc[b], Ps[a] - Ps[b], Pn[a] - Pn[b]
        th = np.linalg.solve(MR + 1e-12 * eye, cR[:, :, None])[:, :, 0]
        sig2 = (sR - np.einsum("ij,ij->i", cR, th)) / (nR - 4)
        zt = cL - np.einsum("ijk,ik->ij", ML, th)
        if cfg["hac"]:
            # the reference blocks' own scores at theta_R: their covariance per block
            V = np.empty_like(ML)
            for q in range(Ls.size):
                blocks = np.arange(b[q], a[q])
                sc = c[blocks] - np.einsum("ijk,k->ij", M[blocks], th[q])
                Om = sc.T @ sc / max(1, blocks.size - 4)
                MRi = np.linalg.inv(MR[q])
                V[q] = Ls[q] * Om + ML[q] @ MRi @ (Rs[q] * Om) @ MRi @ ML[q]
        else:
            V = sig2[:, None, None] * (ML + ML @ np.linalg.solve(MR, ML))
            if cfg["kappa"]:  # one inflation factor from the reference blocks' own scores
                for q in range(Ls.size):
                    blocks = np.arange(b[q], a[q])
                    sc = c[blocks] - np.einsum("ijk,k->ij", M[blocks], th[q])
                    qf = np.einsum(
                        "ij,ij->i", sc, np.linalg.solve(sig2[q] * M[blocks], sc[:, :, None])[:, :, 0]
                    )
                    V[q] *= max(1.0, qf.mean() / 4.0 * blocks.size / max(1, blocks.size - 4))
        g = np.einsum("ij,ij->i", zt, np.linalg.solve(V, zt[:, :, None])[:, :, 0]) / 4.0
        ok = Ls >= Lmin
        stat[k] = g[ok].max() if ok.any() else 0.0
        if stat[k] > cfg["h"]:
            L = int(Ls[int(np.argmax(g))])  # the onset: the best split over every length
            events.append(((k + 1 - L) * bs, (k + 1) * bs))
            armed = k + 1 + wait
    return events, stat


def flight_stats(path: Path, cfg):
    from scipy.signal import lfilter

    from hoid_fsim.ident.iv import prefilter

    z = np.load(path)
    dt = float(z["dt"])
    B = int(round(cfg["block"] / dt))
    nk = int(round(0.27 / dt)) + 1
    e, u = z["e"], z["u"]
    if cfg["prefilter"]:  # the IV's fixed prefilter L(q): whitens the equation error
        a1, a2, p = prefilter(dt)
        num, den = (1.0 + a1 + a2) * np.array([1.0, -p]), np.array([1.0, a1, a2])
        e, u = lfilter(num, den, e, axis=1), lfilter(num, den, u, axis=1)
    return z, [block_stats(e[j], u[j], nk, B) for j in range(e.shape[0])]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="12")
    ap.add_argument("--train-seeds", default="11")
    ap.add_argument("--scenarios", default="ce-switch-1h")
    ap.add_argument("--cache", default="out/continuous-cache")
    ap.add_argument("--per-hour", default="1")
    ap.add_argument("--within", type=float, default=10.0)
    ap.add_argument("--hac", action="store_true")
    ap.add_argument("--prefilter", action="store_true")
    ap.add_argument("--kappa", action="store_true")
    for k, v in dict(block=1.0, ref=30.0, ref_min=10.0, L_min=6.0, L_max=20.0, wait=5.0, skip=6.0).items():
        ap.add_argument(f"--{k.replace('_', '-')}", dest=k, type=float, default=v)
    a = ap.parse_args()
    cfg = {
        k: getattr(a, k)
        for k in ("block", "ref", "ref_min", "L_min", "L_max", "wait", "skip", "hac", "prefilter", "kappa")
    }
    t0 = time.perf_counter()
    train = [int(x) for x in a.train_seeds.split(",")]
    seeds = [int(x) for x in a.seeds.split(",")]
    if set(train) & set(seeds):
        raise SystemExit("--train-seeds and --seeds overlap: report on unseen seeds")
    pk = []
    for name in ("ti1", "ti2"):
        for sd in train:
            _, sts = flight_stats(flight((name, sd, 1.0, a.cache, None)), cfg)
            for st in sts:
                _, stat = run_stream(st, {**cfg, "h": np.inf})
                seg = int(round(600.0 / cfg["block"]))
                m = stat.size // seg
                pk.append(stat[: m * seg].reshape(m, seg).max(axis=1))
    pk = np.concatenate(pk)
    flights = [
        (name, sd, flight_stats(flight((name, sd, 1.0, a.cache, None)), cfg))
        for name in a.scenarios.split(",")
        for sd in seeds
    ]
    for r in (float(x) for x in a.per_hour.split(",")):
        h = threshold(pk, r)
        print(
            f"\n{r:g} false alarm(s)/h on seeds {a.train_seeds} TI1+TI2 ({pk.size} segments): "
            f"h = {h:.2f}; {cfg}"
        )
        for name, sd, (z, sts) in flights:
            tot = {"changes": 0, "hit": 0, "dup": 0, "late": 0, "fa": 0}
            hit30 = 0
            lat, n_ev = [], 0
            for st in sts:
                ev, _ = run_stream(st, {**cfg, "h": h})
                on = np.array([x[0] for x in ev])
                lat += [x[1] - x[0] for x in ev]
                n_ev += len(ev)
                d = score(z["changes"], on, a.within)
                tot = {k: tot[k] + d[k] for k in tot}
                hit30 += score(z["changes"], on, 3 * a.within)["hit"]
            hours = len(sts) * z["e"].shape[1] * float(z["dt"]) / 3600.0
            share = 100.0 * tot["hit"] / max(1, tot["changes"])
            print(f"{name}-{sd}: alarms/h {n_ev / hours:.2f}, changes {tot['changes']}, in {a.within:g} s "
                  f"{share:.1f} %, dup {tot['dup']}, late {tot['late']}, false {tot['fa']}, "
                  f"in {3 * a.within:g} s {100.0 * hit30 / max(1, tot['changes']):.1f} %, "
                  f"alarm - onset p50 {np.median(lat) if lat else np.nan:.1f} s")  # fmt: skip
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
