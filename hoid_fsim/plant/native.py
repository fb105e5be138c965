"""Native reference engine: the controlled element H_c = Kc / (s^2 + wc s), stepped exactly.

State ``[y, dy/dt]`` (pitch attitude [deg] and its rate), input ``u`` (stick units) held constant
over each step (zero-order hold), ``Kc`` and ``wc`` held at their value at the start of the step.
With ``g1 = (1 - e^(-wc h)) / wc`` and ``g2 = (h - g1) / wc`` the exact step is::

    dy[k+1] = e^(-wc h) dy[k] + Kc g1 u[k]
     y[k+1] = y[k] + g1 dy[k] + Kc g2 u[k]

``g1 -> h`` and ``g2 -> h^2 / 2`` as ``wc -> 0`` (a double integrator); small ``wc h`` uses the
series so that no digits are lost. All arrays have one entry per run (a batch of runs).
"""

from __future__ import annotations

import numpy as np


def ce_zoh_gains(wc, h):
    """Return ``(E, g1, g2)`` of the exact ZOH step for break frequency ``wc`` and step ``h``."""
    wc = np.asarray(wc, dtype=float)
    x = wc * h
    small = np.abs(x) < 1e-3
    safe = np.where(small, 1.0, wc)
    E = np.exp(-x)
    g1 = np.where(small, h * (1 - x / 2 + x * x / 6 - x**3 / 24), -np.expm1(-x) / safe)
    g2 = np.where(small, h * h * (0.5 - x / 6 + x * x / 24 - x**3 / 120), (h - g1) / safe)
    return E, g1, g2


class NativeCE:
    """Exact-ZOH controlled element for a batch of ``n`` runs.

    >>> ce = NativeCE(n=1, dt=0.01)
    >>> ce.step(u=[1.0], Kc=[30.0], wc=[0.0]); float(ce.y[0])   # Kc h^2 / 2
    0.0015
    """

    name = "native"

    def __init__(self, n: int = 1, dt: float = 0.01):
        self.n, self.dt = int(n), float(dt)
        self.y = np.zeros(self.n)
        self.yd = np.zeros(self.n)
        self._wc: np.ndarray | None = None  # gains recomputed only when wc changes (a TI run: never)
        self._gains: tuple = ()

    def reset(self) -> None:
        self.y[:] = 0.0
        self.yd[:] = 0.0

    def step(self, u, Kc, wc) -> None:
        """Advance one step with ``u``, ``Kc``, ``wc`` (arrays of length n) held over it."""
        u = np.asarray(u, dtype=float)
        if self._wc is None or not np.array_equal(wc, self._wc):
            self._wc = np.array(wc, dtype=float)
            self._gains = ce_zoh_gains(self._wc, self.dt)
        E, g1, g2 = self._gains
        Kc = np.asarray(Kc, dtype=float)
        y = self.y + g1 * self.yd + Kc * g2 * u
        self.yd = E * self.yd + Kc * g1 * u
        self.y = y

    def close(self) -> None:
        pass
