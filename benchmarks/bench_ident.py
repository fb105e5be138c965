"""Benchmark of the online estimator (prints figures; not a test).

    python benchmarks/bench_ident.py

Per-sample cost of OnlineEstimator.update (RLS + d2c + checks), and batch throughput in
stream-samples per second for 1, 100 and 1000 streams, each as a ratio against padasip's
per-sample FilterRLS (RLS only, no d2c) measured in the same run.
"""

from __future__ import annotations

import time

import numpy as np
from scipy import signal


def data(n, T, seed=0):
    rng = np.random.default_rng(seed)
    e = rng.normal(size=(n, T))
    u = signal.lfilter([0, 0.02, 0.01], [1, -1.8, 0.82], e, axis=1) + 1e-3 * rng.normal(size=(n, T))
    return e, u


def best(f, repeat=3):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main():
    import numba
    import padasip

    from hoid_fsim.ident.estimator import BatchEstimator, OnlineEstimator

    print(
        f"numba threads for BatchEstimator.run: {numba.get_num_threads()} "
        "(set NUMBA_NUM_THREADS=1 for a single-core figure)"
    )
    T = 20000
    e, u = data(1, T)
    el, ul = e[0].tolist(), u[0].tolist()
    OnlineEstimator().update(0.0, 0.0)  # compile outside the timing
    BatchEstimator(2).run(e[:, :10].repeat(2, 0), u[:, :10].repeat(2, 0))

    def ours():
        o = OnlineEstimator(nk=28)
        for a, b in zip(el, ul):
            o.update(a, b)

    def peer():
        f = padasip.filters.FilterRLS(4, mu=0.99609, eps=1e-4, w="zeros")
        nk = 28
        for i in range(nk + 1, T):
            f.adapt(ul[i], np.array([-ul[i - 1], -ul[i - 2], el[i - nk], el[i - nk - 1]]))

    t_ours = best(ours) / T
    t_peer = best(peer, 1) / (T - 29)
    print(
        f"per sample, one stream:  ours {t_ours * 1e6:7.2f} us   padasip {t_peer * 1e6:7.2f} us"
        f"   ratio (peer / ours) {t_peer / t_ours:6.1f}x"
    )
    peer_rate = 1.0 / t_peer
    print(f"{'streams':>8s} {'stream-samples/s':>18s} {'vs padasip':>11s}   (BatchEstimator.run)")
    for n in (1, 100, 1000):
        Tn = max(2000, 2_000_000 // n)
        e, u = data(n, Tn, seed=n)
        dt = best(lambda: BatchEstimator(n, nk=28).run(e, u))
        rate = n * Tn / dt
        print(f"{n:8d} {rate:18.3e} {rate / peer_rate:10.0f}x")
    print(
        f"{'streams':>8s} {'stream-samples/s':>18s} {'vs padasip':>11s}   (BatchEstimator.update, one call per sample)"  # noqa: E501 (one table row / message)
    )
    for n in (1, 100, 1000):
        Tn = max(500, 200_000 // n)
        e, u = data(n, Tn, seed=n)
        b = BatchEstimator(n, nk=28)

        def step():
            for i in range(Tn):
                b.update(e[:, i], u[:, i])

        dt = best(step, 2)
        rate = n * Tn / dt
        print(f"{n:8d} {rate:18.3e} {rate / peer_rate:10.0f}x")


if __name__ == "__main__":
    main()
