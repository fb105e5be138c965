"""The online estimators by name (``--estimator``): the one place that knows them all.

>>> batch_class("rls").__name__, batch_class("iv").__name__
('BatchEstimator', 'IVBatch')
"""

from __future__ import annotations

from ..params import ESTIMATORS, LAMBDA, NK
from .estimator import BatchEstimator, OnlineDelayBank, OnlineEstimator
from .iv import IVBatch


def batch_class(estimator: str = "rls"):
    """The many-stream class of the estimator ``estimator`` (``rls`` or ``iv``)."""
    if estimator == "rls":
        return BatchEstimator
    if estimator == "iv":
        return IVBatch
    raise ValueError(f"unknown estimator {estimator!r} (choose from {', '.join(ESTIMATORS)})")


def make_estimator(nk=NK, lam: float = LAMBDA, dt: float = 0.01, estimator: str = "rls", **kw):
    """The per-sample estimator of one stream: an :class:`OnlineEstimator` with delay ``nk``
    samples, or with ``nk = "auto"`` an :class:`OnlineDelayBank` (a
    :class:`~hoid_fsim.contracts.StreamEstimator` either way), of the kind ``estimator``
    (``kw``: that estimator's options, e.g. the IV's forcing ``freqs``)."""
    batch = batch_class(estimator)
    if nk == "auto":
        return OnlineDelayBank(lam=lam, dt=dt, batch=batch, **kw)
    return OnlineEstimator(nk=nk, lam=lam, dt=dt, batch=batch, **kw)
