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
#: the paper's ARX delay [samples]: tau = (NK - 1) DT = 0.27 s
NK = 28
#: the paper's RLS forgetting factor (a memory of about 2.6 s at 100 Hz)
LAMBDA = 0.99609
#: the engines of the controlled element (``--engine``; an airframe scenario brings its own)
ENGINES = ("jsbsim", "native")
#: the online estimators (``--estimator``): the paper's RLS and the IV of :mod:`hoid_fsim.ident.iv`
ESTIMATORS = ("rls", "iv")
#: the paper's band detectors: persistence dT [s] and the MA window ns [samples]
BAND_DT = 3.0
MA_NS = 1500
