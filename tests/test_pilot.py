import numpy as np
import pytest
from scipy import signal

from hoid_fsim.pilot.model import PilotTruth, SimulatedPilot, pilot_frequency_response
from hoid_fsim.pilot.population import margins, nominal_subject, ou, population


def const_truth(N, Ke=0.09, Kedot=0.036, wnm=11.25, zeta=0.35, tau=0.28, dt=0.01):
    full = lambda v: np.full((1, N), float(v))  # noqa: E731
    return PilotTruth(
        full(Ke), full(Kedot), full(wnm), full(zeta), np.array([tau]), dt, np.zeros((1, N)), np.zeros(1)
    )


@pytest.mark.parametrize("w", [0.23, 1.687, 4.065, 10.661, 17.564])
def test_pilot_frequency_response_matches_eq5(w):
    dt, N = 0.01, 8192 * 3
    Ke, Kd, wnm, z, tau = 0.07, 0.084, 11.25, 0.35, 0.28
    p = SimulatedPilot(const_truth(N, Ke, Kd, wnm, z, tau))
    t = np.arange(N) * dt
    n = round(w * 81.92 / (2 * np.pi))
    wq = n * 2 * np.pi / 81.92  # integer periods in the last 8192 samples
    e = np.sin(wq * t)
    u = np.array([p.act(i, e[i : i + 1])[0] for i in range(N)])
    seg = slice(N - 8192, N)
    H = np.fft.rfft(u[seg])[n] / np.fft.rfft(e[seg])[n]
    # the discrete pilot is exactly the ZOH equivalent of Eq. (5) times z^-d
    num = [Kd * wnm**2, Ke * wnm**2]
    den = [1.0, 2 * z * wnm, wnm**2]
    numd, dend, _ = signal.cont2discrete((num, den), dt, "zoh")
    zz = np.exp(1j * wq * dt)
    Hd = np.polyval(numd[0], zz) / np.polyval(dend, zz) * zz ** -round(tau / dt)
    assert abs(H / Hd - 1) < 1e-6
    # and close to the continuous describing function: ZOH adds a half-sample delay
    Hc = pilot_frequency_response(wq, Ke, Kd, tau, wnm, z) * np.exp(-1j * wq * dt / 2)
    assert abs(abs(H) / abs(Hc) - 1) < 0.02
    assert abs(np.angle(H / Hc)) < np.radians(2.0)


def test_pilot_delay_and_static_gain():
    N = 1500
    p = SimulatedPilot(const_truth(N, tau=0.25))
    u = np.array([p.act(i, np.ones(1))[0] for i in range(N)])
    assert np.all(u[:26] == 0.0) and u[26] > 0.0  # d + 1 samples: nk = d + 1
    assert u[-1] == pytest.approx(0.09, rel=1e-6)


def test_ou_unit_variance_and_correlation():
    z = ou(np.random.default_rng(0), 400_000, 0.01, 0.2)
    assert z.var() == pytest.approx(1.0, rel=0.03)
    assert np.corrcoef(z[:-20], z[20:])[0, 1] == pytest.approx(np.exp(-0.2 / 0.2), abs=0.02)


def test_crossover_and_margins_like_a_human():
    for sub in [nominal_subject()] + population(0):
        m = margins(sub)
        for cond in ("TI1", "TI2"):
            wc, pm = m[cond]
            assert 1.0 <= wc <= 4.0, (sub.id, cond, wc)
            assert 20.0 <= pm <= 90.0, (sub.id, cond, pm)
        # the unadapted pilot has less phase margin on H_c2 than the adapted one
        assert m["unadapted_Hc2"][1] < m["TI2"][1]


def test_population_is_seeded():
    assert population(3) == population(3)
    assert population(3) != population(4)
    assert len({s.tau for s in population(0)}) > 1
