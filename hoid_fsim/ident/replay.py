"""Replay recorded (e, u) through the online estimator (no I/O): ``hoid-fsim identify``."""

from __future__ import annotations

import numpy as np

from ..params import nk_at
from .estimator import BatchEstimator, DelayBank
from .select import batch_class, default_lam
from .summary import summarize_traces

TRACE_COLUMNS = ("t", "Ke", "Kedot", "wnm", "zeta_nm", "tau", "a1", "a2", "b0", "b1", "status")


def identify_arrays(
    t, e, u, nk=None, lam: float | None = None, dt: float | None = None, estimator: str = "rls", freqs=None
) -> tuple[dict, dict]:
    """Run the online estimator over one recording. Returns ``(traces, summary)``.

    ``nk``: the ARX delay in samples, None for the paper's 0.27 s at the recording's rate
    (:func:`~hoid_fsim.params.nk_at`: 28 at 100 Hz, 17 at 60 Hz), ``'auto'`` for the delay bank.
    ``estimator``: ``rls`` or ``iv`` (with the forcing function's frequencies ``freqs`` [rad/s],
    default the paper's); ``lam`` None: its own forgetting factor. Times in the output are those
    of the input.
    """
    t = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(t))) if dt is None else dt
    batch = batch_class(estimator)
    lam = default_lam(estimator, lam)
    kw = {"freqs": freqs} if estimator == "iv" and freqs is not None else {}
    est: DelayBank | BatchEstimator
    if nk is None:
        nk = nk_at(dt)
    if nk == "auto":
        est = DelayBank(1, lam=lam, dt=dt, batch=batch, **kw)
    else:
        est = batch(1, nk=int(nk), lam=lam, dt=dt, **kw)
    tr = est.run(np.asarray(e, float)[None, :], np.asarray(u, float)[None, :])
    tr = {k: v[0] for k, v in tr.items()}
    tr["t"] = t
    s = summarize_traces(t, tr)
    s.update(
        n_samples=int(t.size),
        dt=dt,
        lam=lam,
        estimator=estimator,
        nk="auto" if nk == "auto" else int(nk),
        tau=float(tr["tau"][-1]),
    )
    if nk == "auto":
        s["nk_chosen"] = int(round(tr["tau"][-1] / dt)) + 1
    return tr, s
