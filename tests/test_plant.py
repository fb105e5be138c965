import numpy as np
import pytest
from scipy import signal

from hoid_fsim.plant.native import NativeCE


@pytest.mark.parametrize("Kc, wc", [(90.0, 6.0), (30.0, 0.2), (30.0, 0.0), (10.0, 1e-5)])
def test_ce_step_response_matches_analytic(Kc, wc):
    dt, N, u0 = 0.01, 2000, 0.3
    ce = NativeCE(1, dt)
    y = []
    for _ in range(N):
        ce.step([u0], [Kc], [wc])
        y.append(ce.y[0])
    t = np.arange(1, N + 1) * dt
    if wc == 0:
        ref = Kc * u0 * t**2 / 2
    else:
        ref = Kc * u0 * (t / wc + np.expm1(-wc * t) / wc**2)
    assert np.allclose(y, ref, rtol=1e-9, atol=1e-12)


def test_ce_time_varying_matches_scipy_zoh_per_step():
    rng = np.random.default_rng(1)
    dt, N = 0.01, 500
    u = rng.normal(size=N)
    Kc = np.linspace(90, 30, N)
    wc = np.linspace(6, 0.2, N)
    ce = NativeCE(1, dt)
    x = np.zeros(2)
    for k in range(N):
        A = np.array([[0, 1], [0, -wc[k]]])
        B = np.array([[0], [Kc[k]]])
        Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt, "zoh")
        x = Ad @ x + Bd[:, 0] * u[k]
        ce.step([u[k]], [Kc[k]], [wc[k]])
        assert ce.y[0] == pytest.approx(x[0], rel=1e-10, abs=1e-13)
        assert ce.yd[0] == pytest.approx(x[1], rel=1e-10, abs=1e-13)
