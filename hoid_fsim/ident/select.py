"""The online estimators by name (``--estimator``): the one place that knows them all.

>>> batch_class("rls").__name__, batch_class("iv").__name__
('BatchEstimator', 'IVBatch')
"""

from __future__ import annotations

from ..params import ESTIMATORS, LAMBDA
from .estimator import BatchEstimator, OnlineDelayBank, OnlineEstimator
from .iv import LAMBDA_IV, IVBatch

#: each estimator's forgetting factor when none is given: the RLS's is the paper's, the IV's its
#: own (a longer memory: :data:`~hoid_fsim.ident.iv.LAMBDA_IV` says why)
DEFAULT_LAM = {"rls": LAMBDA, "iv": LAMBDA_IV}


def batch_class(estimator: str = "rls"):
    """The many-stream class of the estimator ``estimator`` (``rls`` or ``iv``)."""
    if estimator == "rls":
        return BatchEstimator
    if estimator == "iv":
        return IVBatch
    raise ValueError(f"unknown estimator {estimator!r} (choose from {', '.join(ESTIMATORS)})")


def default_lam(estimator: str = "rls", lam: float | None = None) -> float:
    """``lam``, or estimator ``estimator``'s own forgetting factor when ``lam`` is None.

    >>> default_lam("rls"), default_lam("iv"), default_lam("iv", 0.999)
    (0.99609, 0.998, 0.999)
    """
    batch_class(estimator)  # a clear error for an unknown name
    return DEFAULT_LAM[estimator] if lam is None else float(lam)


def make_estimator(nk=None, lam: float | None = None, dt: float = 0.01, estimator: str = "rls", **kw):
    """The per-sample estimator of one stream: an :class:`OnlineEstimator` with delay ``nk``
    samples (None: the paper's 0.27 s at this ``dt``), or with ``nk = "auto"`` an
    :class:`OnlineDelayBank` (a :class:`~hoid_fsim.contracts.StreamEstimator` either way), of the
    kind ``estimator`` (``kw``: that estimator's options, e.g. the IV's forcing ``freqs``); ``lam``
    None: that estimator's own default (:func:`default_lam`)."""
    batch = batch_class(estimator)
    lam = default_lam(estimator, lam)
    if nk == "auto":
        return OnlineDelayBank(lam=lam, dt=dt, batch=batch, **kw)
    return OnlineEstimator(nk=nk, lam=lam, dt=dt, batch=batch, **kw)
