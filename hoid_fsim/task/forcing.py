"""Forcing function and sigmoid schedule of the tracking task (seed paper, Sec. II.A and III.B).

The target forcing function is a sum of ten sines (Eq. 15, Table 1)::

    f_t(t_m) = sum_k A_f[k] sin(n_f[k] w_m (t_m + shift) + phi_f[k]),   w_m = 2 pi / T_m

with ``t_m`` the time from the start of the measurement window and the signal shifted backward in
time by ``shift`` = 10.5 s, i.e. ``f(t + 10.5)`` (Fig. 5).  Because the argument is the time from
the start of the measurement window, the signal inside the window is identical for every run-in
time; the run-in simply plays the preceding seconds of the same periodic signal.

The CE parameters follow the sigmoid of Eq. (2)::

    P(t) = P1 + (P2 - P1) / (1 + exp(-G (t - M)))

Examples
--------
>>> import numpy as np
>>> f = Forcing()
>>> round(f.power, 3)           # deg^2, the paper's "power 2.25 deg^2"
2.249
>>> float(sigmoid(40.96, 90.0, 30.0, G=100.0, M=40.96))
60.0
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import expit

T_M = 81.92
"""Measurement time of one run [s] (8192 samples at 100 Hz)."""

#: Table 1 of the seed paper (from Zaal 2016): n_f, A_f [deg], phi_f [rad].
TABLE1_NF = np.array([3, 5, 8, 13, 22, 34, 53, 86, 139, 229])
TABLE1_AF = np.array([1.186, 1.121, 0.991, 0.756, 0.447, 0.245, 0.123, 0.061, 0.036, 0.025])
TABLE1_PHI = np.array([-0.753, 1.564, 0.588, -0.546, 0.674, -1.724, -1.963, -2.189, 0.875, 0.604])


@dataclass(frozen=True)
class Forcing:
    """The multisine target forcing function of Table 1.

    Parameters
    ----------
    shift : float
        Backward time shift [s]: the signal is ``f(t_m + shift)`` (the paper uses 10.5 s).
    T_m : float
        Measurement time [s]; the base frequency is ``w_m = 2 pi / T_m``.
    scale : float
        Multiplies every amplitude (1 = the paper's signal).
    """

    shift: float = 10.5
    T_m: float = T_M
    scale: float = 1.0
    n_f: np.ndarray = field(default_factory=lambda: TABLE1_NF.copy())
    A_f: np.ndarray = field(default_factory=lambda: TABLE1_AF.copy())
    phi_f: np.ndarray = field(default_factory=lambda: TABLE1_PHI.copy())

    @property
    def w_m(self) -> float:
        """Base measurement frequency [rad/s]."""
        return 2.0 * np.pi / self.T_m

    @property
    def omega(self) -> np.ndarray:
        """Sine frequencies n_f * w_m [rad/s]."""
        return self.n_f * self.w_m

    @property
    def amplitude(self) -> np.ndarray:
        return self.scale * self.A_f

    @property
    def phase(self) -> np.ndarray:
        """Phases after the time shift, so that ``f(t_m) = sum A sin(w t_m + phase)``."""
        return self.phi_f + self.omega * self.shift

    @property
    def power(self) -> float:
        """Signal power sum(A^2 / 2) [deg^2]."""
        return float(np.sum(self.amplitude**2) / 2.0)

    def __call__(self, t_m: np.ndarray | float) -> np.ndarray:
        """Evaluate f_t [deg] at times ``t_m`` [s] from the start of the measurement window."""
        t = np.asarray(t_m, dtype=float)
        arg = np.multiply.outer(t, self.omega) + self.phase
        return np.sin(arg) @ self.amplitude

    def derivative(self, t_m: np.ndarray | float) -> np.ndarray:
        """Time derivative of f_t [deg/s]."""
        t = np.asarray(t_m, dtype=float)
        arg = np.multiply.outer(t, self.omega) + self.phase
        return np.cos(arg) @ (self.amplitude * self.omega)


def sigmoid(t, P1, P2, G, M):
    """Sigmoid schedule of Eq. (2): ``P1 + (P2 - P1) / (1 + exp(-G (t - M)))``.

    Evaluated with ``scipy.special.expit`` so that G = 100 1/s does not overflow far from M.
    Works elementwise on arrays (e.g. one row of parameters per run).
    """
    t = np.asarray(t, dtype=float)
    return P1 + (P2 - P1) * expit(G * (t - M))


def transition_time(G: float, fraction: float = 0.99) -> float:
    """Time [s] the sigmoid needs to go from (1-fraction)/2 to (1+fraction)/2 of its change.

    >>> round(transition_time(0.5, 0.98), 1)   # the paper: "approximately ... 15 s"
    18.4
    """
    lo = (1.0 - fraction) / 2.0
    return float(2.0 * np.log((1.0 - lo) / lo) / G)
