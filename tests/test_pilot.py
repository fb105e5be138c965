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


def _fly_ce(truth, N, Kc=90.0, wc=6.0, dt=0.01):
    """The pilot in the native CE's loop with the paper's forcing function: e (N,)."""
    from hoid_fsim.plant.native import NativeCE
    from hoid_fsim.sim.loop import loop
    from hoid_fsim.task.forcing import Forcing

    f = Forcing()(np.arange(N) * dt)[None]
    e, _, _ = loop(NativeCE(1, dt), SimulatedPilot(truth), f, np.full((1, N), Kc), np.full((1, N), wc))
    return e[0]


def _window_rms(e, dt=0.01, w=10.0):
    n = int(w / dt)
    c = np.r_[0.0, np.cumsum(e**2)]
    ends = np.arange(n, c.size, 100)
    return np.sqrt((c[ends] - c[ends - n]) / n)


def test_crossover_regression_keeps_a_pilot_in_control_whose_gains_climb_past_the_margin():
    # Ke and Kedot x 2.2 on H_c1 leave no phase margin (x 2 already gives -30 deg): the pilot
    # without regression flies a growing oscillation, the regressing one backs off
    from hoid_fsim.pilot.model import Regression

    N = 9000
    ramp = np.clip((np.arange(N) * 0.01 - 20.0) / 10.0, 0.0, 1.0) * 1.2 + 1.0
    rms = {}
    for rule in (None, Regression()):
        tr = const_truth(N)
        tr.Ke, tr.Kedot = tr.Ke * ramp, tr.Kedot * ramp
        tr.regression = rule
        e = _fly_ce(tr, N)
        rms[rule is not None] = _window_rms(e[500:])
        if rule is not None:  # the truth holds the gains flown: below the climbing nominal ones
            g = tr.Ke[0] / (0.09 * ramp)
            assert g[-3000:].mean() < 0.95 and np.all(g <= 1.0 + 1e-12) and g[:2000].min() == 1.0
    assert rms[False].max() > 10 * np.median(rms[False])
    assert rms[True].max() < 3 * np.median(rms[True])


def test_crossover_regression_stays_out_of_normal_tracking():
    from hoid_fsim.pilot.model import Regression, _Regressing

    tr = const_truth(8000)
    tr.regression = Regression()
    p = SimulatedPilot(tr)
    e = _fly_ce(tr, 8000)
    assert np.all(np.isfinite(e))
    reg = _Regressing(Regression(), 1, 0.01)
    for i, x in enumerate(e):
        reg.update(i, x[None])
    assert reg.lowest[0] > 0.9 and p.regressing is not None
    with pytest.raises(ValueError, match="g_min"):
        Regression(g_min=0.0)


def test_the_anchor_keeps_an_oscillation_from_the_first_second_from_becoming_the_norm():
    # gains x 2.2 from t = 0 (no phase margin): the level the pilot is used to is learned from an
    # oscillating loop; unanchored it follows the oscillation up, anchored to the forcing
    # function's own error above 3 rad/s it cannot, and the pilot backs off
    from hoid_fsim.pilot.model import Regression, _Regressing, highpass, highpass_level
    from hoid_fsim.task.forcing import Forcing

    N, dt = 12000, 0.01
    level = highpass_level(Forcing()(np.arange(8192) * dt), dt, Regression().w_high)
    late = {}
    for rule in (Regression(), Regression(task_level=(level,))):
        tr = const_truth(N)
        tr.Ke, tr.Kedot = tr.Ke * 2.2, tr.Kedot * 2.2
        tr.regression = rule
        e = _fly_ce(tr, N)
        late[rule.task_level is not None] = np.mean(highpass(e, dt, rule.w_high)[-3000:] ** 2) / level
    assert late[False] > 100.0  # the oscillation grew with the level it was measured against
    assert late[True] < rule.anchor * rule.ratio**2  # held below the threshold the anchor sets
    # a pilot in control, anchored, never backs off: not even at the start, where the error it
    # sees begins at the forcing function's first value (1.5 deg on the c172), which is no
    # oscillation
    reg = _Regressing(Regression(task_level=(level,)), 1, dt)
    for i, x in enumerate(_fly_ce(const_truth(N), N) + 1.5):
        reg.update(i, np.array([x]))
    assert reg.lowest[0] == 1.0
    with pytest.raises(ValueError, match="task_level"):
        Regression(task_level=(0.1, float("nan")))
    # one level per run, kept as a tuple (hashable); a run with no forcing (level 0) has no anchor;
    # a sub-batch takes its runs' levels
    r = Regression(task_level=np.array([0.1, 0.0, 0.3]))
    assert r.task_level == (0.1, 0.0, 0.3) and hash(r) == hash(Regression(task_level=(0.1, 0.0, 0.3)))
    np.testing.assert_array_equal(r.l_max, [0.2, np.inf, 0.6])
    assert r.take([2, 0]).task_level == (0.3, 0.1) and Regression().take([1]) == Regression()
    with pytest.raises(ValueError, match="2 task levels for 3 pilots"):
        _Regressing(Regression(task_level=(0.1, 0.2)), 3, dt)


def test_a_regressing_pilots_truth_flown_again_gives_the_same_flight():
    # a station's next run flies the same prepared truth again: it starts from the gains before
    # the regression, not from the ones the first flight backed off to
    from hoid_fsim.pilot.model import Regression

    N = 6000
    ramp = np.clip((np.arange(N) * 0.01 - 20.0) / 10.0, 0.0, 1.0) * 1.2 + 1.0
    tr = const_truth(N)
    tr.Ke, tr.Kedot = tr.Ke * ramp, tr.Kedot * ramp
    tr.regression = Regression()
    e1, ke1 = _fly_ce(tr, N), tr.Ke.copy()
    assert ke1[0, -1] < 0.09 * ramp[-1]  # it did back off
    e2 = _fly_ce(tr, N)
    np.testing.assert_array_equal(e1, e2)
    np.testing.assert_array_equal(ke1, tr.Ke)
    np.testing.assert_array_equal(tr.nominal[0][0], 0.09 * ramp)


def test_a_pilot_fed_its_truth_in_chunks_keeps_its_delay_line_when_the_delay_grows():
    """A pilot fed its truth a chunk at a time holds the flight's longest delay (``tau_max``)
    from the first chunk on: the stick is the one fed the whole truth at once, and a delay
    beyond its delay line is refused, not flown with samples it never kept."""
    from hoid_fsim.pilot.model import PilotTruth, SimulatedPilot

    N, dt = 600, 0.01
    tau = np.where(np.arange(N) < 300, 0.1, 0.3)[None, :]  # 10 samples, then 30
    truth = PilotTruth(*(np.full((1, N), v) for v in (0.09, 0.036, 11.25, 0.35)), tau=tau, dt=dt,
                       remnant_unit=np.zeros((1, N)), Kn=np.zeros(1), tau_max=np.array([0.3]))  # fmt: skip
    e = np.sin(0.05 * np.arange(N))[:, None]
    whole = SimulatedPilot(truth)
    u_whole = [whole.act(i, e[i])[0] for i in range(N)]
    part = SimulatedPilot(truth.span(0, 300))
    u_part = [part.act(i, e[i])[0] for i in range(300)]
    part.feed(truth.span(300, N), 300)
    u_part += [part.act(i, e[i])[0] for i in range(300, N)]
    assert part.L == 31 and u_part == u_whole
    truth.tau_max = None
    blind = SimulatedPilot(truth.span(0, 300))
    with pytest.raises(ValueError, match="beyond its delay line"):
        blind.feed(truth.span(300, N), 300)
