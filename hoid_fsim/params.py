"""Names and constants every layer shares (no numerics, cheap to import: the CLI's argument
parser, the report's prose and the bus read them).

The paper's estimator and detector hyperparameters (Sec. IV) live here once; a command-line
default, a report sentence and a kernel all read the same value.
"""

from __future__ import annotations

#: the pilot's four parameters (Eq. 2): visual gain, lead gain, neuromuscular frequency, damping
PARAMS = ("Ke", "Kedot", "wnm", "zeta_nm")
#: the published estimate: the four parameters and the delay
ESTIMATED = PARAMS + ("tau",)
#: estimate -> ground-truth column of a recording (a simulated pilot's truth)
TRUTH_COLUMNS = (
    ("Ke", "Ke_true"),
    ("Kedot", "Kedot_true"),
    ("wnm", "wnm_true"),
    ("zeta_nm", "zeta_true"),
    ("tau", "tau_true"),
)
TRUTH = dict(TRUTH_COLUMNS)

#: sample time [s] (100 Hz, the paper's)
DT = 0.01
#: the paper's ARX dead time [s]: nk = 28 samples at 100 Hz
DELAY = 0.27
#: the delays the delay bank (``--nk auto``) chooses from [s]: nk = 21 .. 39 at 100 Hz
DELAY_RANGE = (0.20, 0.38)


def nk_at(dt: float, delay: float = DELAY) -> int:
    """The ARX delay in samples for a dead time ``delay`` [s] at sample time ``dt``: the
    continuous delay is ``(nk - 1) dt``, so the pilot's delay stays the same at any rate.

    >>> nk_at(0.01), nk_at(1 / 60), nk_at(0.01, 0.20)
    (28, 17, 21)
    """
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt}")
    return int(round(delay / dt)) + 1


#: the paper's ARX delay [samples] at 100 Hz: tau = (NK - 1) DT = 0.27 s
NK = nk_at(DT)
#: the paper's RLS forgetting factor (a memory of about 2.6 s at 100 Hz)
LAMBDA = 0.99609
#: the estimators' bounds on a sample: a larger |e| [deg] or |u| is absurd and is dropped
E_MAX, U_MAX = 180.0, 100.0
#: the engines of the controlled element (``--engine``; an airframe scenario brings its own)
ENGINES = ("jsbsim", "native")
#: the online estimators (``--estimator``): the paper's RLS and the IV of :mod:`hoid_fsim.ident.iv`
ESTIMATORS = ("rls", "iv")
#: the paper's band detectors: persistence dT [s] and the MA window ns [samples]
BAND_DT = 3.0
MA_NS = 1500
