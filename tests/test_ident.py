import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
from scipy import signal

from hoid_fsim.ident.d2c import Status, c2d_arx, d2c
from hoid_fsim.ident.estimator import BatchEstimator, DelayBank, OnlineEstimator
from hoid_fsim.ident.replay import identify_arrays
from hoid_fsim.params import nk_at
from hoid_fsim.pilot.population import nominal_subject
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.scenario import load_scenario

DT = 0.01


def random_systems(n, seed=0):
    """Continuous (b0c, b1c, a1c, a2c): underdamped, overdamped, nearly repeated, slow, fast."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        kind = k % 4
        if kind == 0:  # underdamped
            wn, z = rng.uniform(0.5, 60), rng.uniform(0.01, 0.99)
            a1c, a2c = 2 * z * wn, wn**2
        elif kind == 1:  # overdamped, distinct real poles
            p1, p2 = rng.uniform(0.2, 80, 2)
            a1c, a2c = p1 + p2, p1 * p2
        elif kind == 2:  # nearly repeated real poles
            p = rng.uniform(0.5, 50)
            d = p * 10 ** rng.uniform(-9, -3)
            a1c, a2c = 2 * p + d, p * (p + d)
        else:  # exactly critically damped
            p = rng.uniform(0.5, 50)
            a1c, a2c = 2 * p, p * p
        b0c, b1c = rng.normal(0, 1, 2) * [1.0, a2c]
        out.append((b0c, b1c, a1c, a2c))
    return np.array(out)


def test_d2c_round_trips_scipy_cont2discrete():
    worst = 0.0
    for b0c, b1c, a1c, a2c in random_systems(400):
        num, den, _ = signal.cont2discrete(([b0c, b1c], [1.0, a1c, a2c]), DT, "zoh")
        num = num[0]
        assert abs(num[0]) < 1e-12  # strictly proper: ZOH numerator is n1 z^-1 + n2 z^-2
        Ke, Kd, wnm, zeta, st = d2c(den[1], den[2], num[1], num[2], DT)
        assert st == Status.OK
        got = np.array([Kd * wnm**2, Ke * wnm**2, 2 * zeta * wnm, wnm**2])
        ref = np.array([b0c, b1c, a1c, a2c])
        err = np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1e-3 * np.abs(ref).max()))
        worst = max(worst, err)
    assert worst < 1e-10, worst


def test_d2c_matches_logm_oracle():
    # the matrix-log route: expm([[A, B], [0, 0]] dt) = [[Phi, Gamma], [0, 1]]
    for b0c, b1c, a1c, a2c in random_systems(60, seed=3)[::4]:  # underdamped ones
        A = np.array([[0, 1], [-a2c, -a1c]])
        M = np.zeros((3, 3))
        M[:2, :2], M[:2, 2] = A, [0, 1]
        E = scipy.linalg.expm(M * DT)
        L = scipy.linalg.logm(E).real / DT
        a1, a2 = -np.trace(E[:2, :2]), np.linalg.det(E[:2, :2])
        Phi, G = E[:2, :2], E[:2, 2]
        Cm = np.array([b1c, b0c])
        b0 = Cm @ G
        b1 = Cm @ (Phi - np.trace(Phi) * np.eye(2)) @ G
        Ke, Kd, wnm, zeta, st = d2c(a1, a2, b0, b1, DT)
        assert np.allclose([-L[1, 1], -L[1, 0]], [2 * zeta * wnm, wnm**2], rtol=1e-8)


def test_d2c_statuses():
    # negative real pole: (z + 0.5)(z - 0.9)
    a1, a2 = 0.5 - 0.9, -0.45
    Ke, Kd, wnm, zeta, st = d2c(a1, a2, 0.01, 0.01)
    assert st == Status.NEG_REAL_POLE and np.isnan(Kd) and np.isnan(wnm)
    assert Ke == pytest.approx(0.02 / (1 + a1 + a2))  # the DC gain still exists
    assert d2c(-2.2, 1.21, 0.01, 0.01)[4] == Status.UNSTABLE  # double pole at 1.1
    assert d2c(-1.0, 1.2, 0.01, 0.01)[4] == Status.UNSTABLE  # complex, |z|^2 = 1.2
    assert d2c(-0.5, 0.0, 0.01, 0.01)[4] == Status.ZERO_POLE
    assert d2c(np.nan, 0.5, 0.01, 0.01)[4] == Status.DEGENERATE


def test_c2d_arx_matches_scipy():
    a1, a2, b0, b1 = c2d_arx(0.07, 0.084, 11.25, 0.35, DT)
    w = 11.25
    num, den, _ = signal.cont2discrete(([0.084 * w * w, 0.07 * w * w], [1, 2 * 0.35 * w, w * w]), DT, "zoh")
    assert np.allclose([a1, a2, b0, b1], [den[1], den[2], num[0][1], num[0][2]], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("cond", ["ti1", "ti2"])
def test_estimator_recovers_the_pilot_exactly_without_remnant(cond):
    sc = load_scenario(cond)
    sub = nominal_subject(0, tau=0.27)  # d = 27 samples -> nk = 28 in the model class
    r = simulate([RunSpec(sc, sub, seed=1, remnant=0.0, drift=False)])
    tr = BatchEstimator(1, nk=28).run(r["e"], r["u"])
    last = slice(-1000, None)  # the last 10 s
    for k, truth in (
        ("Ke", "Ke_true"),
        ("Kedot", "Kedot_true"),
        ("wnm", "wnm_true"),
        ("zeta_nm", "zeta_true"),
    ):
        rel = np.abs(tr[k][0, last] / r[truth][0, last] - 1)
        assert np.all(tr["status"][0, last] == Status.OK)
        assert rel.max() < 1e-6, (k, rel.max())
    assert np.allclose(tr["tau"][0, -1], 0.27)


def test_wrong_delay_is_not_exact():
    # the test above can fail: with nk off by one the estimates are not exact
    sc = load_scenario("ti1")
    r = simulate([RunSpec(sc, nominal_subject(0, tau=0.27), seed=1, remnant=0.0, drift=False)])
    tr = BatchEstimator(1, nk=30).run(r["e"], r["u"])
    assert abs(tr["Kedot"][0, -1] / 0.036 - 1) > 1e-3


def test_per_sample_batch_and_run_forms_agree_bitwise():
    rng = np.random.default_rng(7)
    T = 3000
    e = rng.normal(size=(3, T))
    u = np.stack([signal.lfilter([0, 0.01, 0.008], [1, -1.8, 0.82], e[k]) for k in range(3)])
    u += 0.01 * rng.normal(size=u.shape)
    ref = BatchEstimator(3, nk=[5, 10, 28]).run(e, u)
    b = BatchEstimator(3, nk=[5, 10, 28])
    ups = np.stack([b.update(e[:, i], u[:, i]).copy() for i in range(T)], axis=1)
    o = OnlineEstimator(nk=10)
    xs = [o.update(e[1, i], u[1, i]) for i in range(T)]
    for j, k in enumerate(("Ke", "Kedot", "wnm", "zeta_nm", "a1", "a2", "b0", "b1")):
        assert np.array_equal(ups[..., j], ref[k], equal_nan=True)
        assert np.array_equal(np.array([getattr(x, k) for x in xs]), ref[k][1], equal_nan=True)


def test_rls_matches_padasip():
    padasip = pytest.importorskip("padasip")
    rng = np.random.default_rng(1)
    T, nk, lam, p0 = 3000, 4, 0.99609, 100.0
    e = rng.normal(size=T)
    u = signal.lfilter([0, 0.02, 0.01], [1, -1.7, 0.75], e) + 0.005 * rng.normal(size=T)
    b = BatchEstimator(1, nk=nk, lam=lam, p0=p0, p_max=1e12)
    tr = b.run(e[None], u[None])
    f = padasip.filters.FilterRLS(4, mu=lam, eps=1.0 / p0, w="zeros")
    ws = []
    for i in range(T):
        if i >= nk + 1:
            x = np.array([-u[i - 1], -u[i - 2], e[i - nk], e[i - nk - 1]])
            f.adapt(u[i], x)
        ws.append(f.w.copy())
    ws = np.array(ws)
    ours = np.stack([tr["a1"][0], tr["a2"][0], tr["b0"][0], tr["b1"][0]], axis=1)
    assert np.max(np.abs(ours - ws)) < 1e-10
    assert np.max(np.abs(b.P[0] - f.R)) < 1e-10 * np.abs(f.R).max()


def test_covariance_stays_symmetric_bounded_and_recovers_after_no_input():
    """One hour at 100 Hz with 60 s of no stick input in the middle."""
    rng = np.random.default_rng(2)
    T = 360_000
    t = np.arange(T) * DT
    from hoid_fsim.task.forcing import Forcing

    e = Forcing()(t) + 0.05 * rng.normal(size=T)
    # a minute of poor excitation: a single sine leaves two directions of theta unexcited,
    # so P grows along them until the trace bound stops it
    poor = (t >= 2400) & (t < 2460)
    e[poor] = np.sin(1.0 * t[poor])
    a1, a2, b0, b1 = c2d_arx(0.07, 0.084, 11.25, 0.35, DT)
    nk = 28
    ed = np.r_[np.zeros(nk - 1), e[: T - nk + 1]]
    u = signal.lfilter([0, b0, b1], [1, a1, a2], ed) + 1e-4 * rng.normal(size=T)
    quiet = (t >= 1800) & (t < 1860)
    u[quiet] = 0.0  # the pilot lets go of the stick for a minute
    b = BatchEstimator(1, nk=nk)
    tr_, traces = [], []
    for chunk in np.array_split(np.arange(T), 720):  # check P every 5 s
        tr_.append(b.run(e[None, chunk], u[None, chunk]))
        assert np.all(np.isfinite(b.P)) and np.array_equal(b.P[0], b.P[0].T)
        traces.append(np.trace(b.P[0]))
        assert traces[-1] <= b.p_max * (1 + 1e-12)
    assert max(traces) > 0.9 * b.p_max  # the bound was reached (the test exercises it)
    tr = {k: np.concatenate([x[k] for x in tr_], axis=1) for k in tr_[0]}
    assert np.all(tr["status"][0][quiet][3:] == Status.IDLE)
    ok = tr["status"][0] == Status.OK
    assert np.all(np.isfinite(tr["Ke"][0][ok]))
    for t_back in (1860, 2460):
        after = (t >= t_back + 10) & (t < t_back + 40)  # from 10 s after the excitation returns
        assert np.all(np.abs(tr["Kedot"][0][after] / 0.084 - 1) < 0.02), t_back
        assert np.all(np.abs(tr["Ke"][0][after] / 0.07 - 1) < 0.05), t_back


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e9])
def test_bad_sample_is_rejected_without_changing_state(bad):
    rng = np.random.default_rng(3)
    o = OnlineEstimator(nk=5)
    e = rng.normal(size=520)
    u = signal.lfilter([0, 0.02, 0.01], [1, -1.7, 0.75], e) + 1e-3 * rng.normal(size=e.size)
    for i in range(500):
        o.update(e[i], u[i])
    theta, P = o.theta.copy(), o.P.copy()
    for args in ((bad, 0.1), (0.1, bad)):
        est = o.update(*args)
        assert est.status in (Status.REJECTED_NONFINITE, Status.REJECTED_RANGE)
        assert np.array_equal(o.theta, theta) and np.array_equal(o.P, P)
    assert sum(o.rejected.values()) == 2
    # history refills (WARMUP) and updates resume
    sts = [o.update(e[i], u[i]).status for i in range(500, 520)]
    assert sts[0] == Status.WARMUP and sts[-1] == Status.OK


def test_delay_bank_finds_the_delay_without_remnant():
    sc = load_scenario("ti1")
    taus = [0.24, 0.29, 0.34]
    r = simulate([RunSpec(sc, nominal_subject(0, tau=tau), seed=4, remnant=0.0, drift=False) for tau in taus])
    tr = DelayBank(3, nks=range(21, 40)).run(r["e"], r["u"])
    # the delay convention: pilot delay d samples <-> nk = d + 1 <-> tau = (nk - 1) dt
    assert np.allclose(tr["tau"][:, -1], taus)
    assert np.allclose(tr["Kedot"][:, -1], 0.036, rtol=1e-6)


def sixty_hz(taus, remnant=0.0, seed=1):
    """TI1 flown at 60 Hz by the nominal pilot with each delay in ``taus``."""
    sc = dataclasses.replace(load_scenario("ti1"), dt=1 / 60)
    return simulate(
        [RunSpec(sc, nominal_subject(0, tau=tau), seed=seed, remnant=remnant, drift=False) for tau in taus]
    )


def test_the_default_delay_follows_the_sample_rate():
    # the paper's nk = 28 is 0.27 s at 100 Hz; at 60 Hz the default is the same 0.27 s (17 samples),
    # not 28 samples (0.45 s), and the delay bank searches the same delays in seconds
    r = sixty_hz([16 / 60, 14 / 60])
    tr, s = identify_arrays(r.t, r["e"][0], r["u"][0], dt=1 / 60)
    assert s["nk"] == 17
    for k in ("Ke", "Kedot", "wnm"):
        assert abs(tr[k][-1] / r[k + "_true"][0, -1] - 1) < 1e-6, k
    bank = DelayBank(1, dt=1 / 60)
    assert bank.nks[0] == nk_at(1 / 60, 0.20) and bank.nks[-1] == nk_at(1 / 60, 0.38)
    tr = bank.run(r["e"][1:], r["u"][1:])
    assert np.isclose(tr["tau"][0, -1], 14 / 60)  # below the 100 Hz bank's 21 samples at 60 Hz


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", *args], capture_output=True, text=True, timeout=300
    )


@pytest.mark.slow
def test_identify_cli_reproduces_online_estimates_and_reports_bad_files(tmp_path):
    p = run_cli("run", "tv12f-t5", "--engine", "native", "--out", str(tmp_path / "run"), "--json",
                "--estimator", "rls")  # fmt: skip
    assert p.returncode == 0, p.stderr
    s_run = json.loads(p.stdout)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,e,u\n0,1,2\n0.01,abc,3\n0.02,1,1\n")
    rec = str(tmp_path / "run" / "recording.csv")
    p = run_cli("identify", rec, str(bad), "--json", "--out", str(tmp_path / "id"), "--estimator", "rls")
    assert p.returncode == 1  # one bad file
    lines = [json.loads(x) for x in p.stdout.splitlines()]
    assert "row 3" in lines[1]["error"] and "bad.csv" in lines[1]["error"]
    s = lines[0]
    assert s["n_samples"] == s_run["n_samples"] and s["nk"] == 28
    # the replay reproduces the online monitor's numbers exactly
    assert s["median_last_20s"] == s_run["estimates"]["median_last_20s"]
    est = (tmp_path / "id" / "recording.estimates.csv").read_text().splitlines()[0].split(",")
    assert est == ["t", "Ke", "Kedot", "wnm", "zeta_nm", "tau", "a1", "a2", "b0", "b1", "status"]
    # by default the IV, its instruments' frequencies found in the ft column: close to the truth
    js = json.loads(run_cli("identify", str(tmp_path / "run" / "recording.csv"), "--json").stdout)
    truth = s_run["estimates"]["truth_last_20s"]
    assert js["estimator"] == "iv"
    for k in ("wnm", "zeta_nm", "Kedot"):
        assert abs(js["median_last_20s"][k] / truth[k] - 1) < 0.3, k
    # a NaN and an absurd value are dropped alike, sample by sample, and named in the terminal
    rows = (tmp_path / "run" / "recording.csv").read_text().splitlines()
    for r, v in ((500, "nan"), (900, "1e300")):
        f = rows[r].split(",")
        f[1] = v  # e
        rows[r] = ",".join(f)
    holes = tmp_path / "holes.csv"
    holes.write_text("\n".join(rows) + "\n")
    p = run_cli("identify", str(holes), "--detect", "LOOP")
    assert p.returncode == 0, p.stderr
    assert "dropped 1 sample(s), not a finite number: row 501 (e = nan)" in p.stdout
    assert "dropped 1 sample(s), out of range (|e| > 180 deg or |u| > 100): row 901 (e = 1e+300)" in p.stdout
    assert "LOOP       1 detection(s): t_d 50.00 s" in p.stdout  # detections without --json too
    js = json.loads(run_cli("identify", str(holes), "--json").stdout)
    assert js["rejected_rows"] == {"REJECTED_NONFINITE": [501], "REJECTED_RANGE": [901]}
    # a file with nothing to identify says why, and is a failure
    idle = tmp_path / "idle.csv"
    idle.write_text("t,e,u\n" + "".join(f"{i * 0.01:.2f},0.5,0\n" for i in range(2000)))
    p = run_cli("identify", str(idle))
    assert p.returncode == 1 and "no estimate: the stick or the display error never moved" in p.stdout


def test_identify_cli_at_60_hz_uses_the_papers_delay_and_lists_every_detection(tmp_path):
    r = sixty_hz([16 / 60], remnant=0.15, seed=3)
    csv = tmp_path / "trial60.csv"
    rows = "\n".join(f"{t:.6f},{e:.9g},{u:.9g}" for t, e, u in zip(r.t, r["e"][0], r["u"][0]))
    csv.write_text("t,e,u\n" + rows + "\n")
    p = run_cli("identify", str(csv), "--json", "--detect", "LOOP,MA-Kedot")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["nk"] == 17 and abs(s["tau"] - 16 / 60) < 1e-9
    assert abs(s["median_last_20s"]["Ke"] / 0.09 - 1) < 0.5  # a remnant: near, not exact
    for name in ("LOOP", "MA-Kedot"):
        evs = s["detection_events"][name]
        assert isinstance(evs, list)
        assert s["detections"][name] == (evs[0]["t_d"] if evs else None)


def test_a_recording_with_rounded_time_stamps_is_read_and_one_with_a_missing_sample_is_not(tmp_path):
    from hoid_fsim.recording import RecordingError, read_recording

    t = np.arange(600) / 60
    rounded = tmp_path / "ms.csv"  # time stamps written to the millisecond: steps of 16 or 17 ms
    rounded.write_text("t,e,u\n" + "".join(f"{x:.3f},{np.sin(x)},{np.cos(x)}\n" for x in t))
    cols, dt = read_recording(rounded)
    assert cols["t"].size == 600 and abs(dt - 1 / 60) < 1e-5
    gap = tmp_path / "gap.csv"
    gap.write_text("t,e,u\n" + "".join(f"{x:.3f},1,2\n" for i, x in enumerate(t) if i != 300))
    with pytest.raises(RecordingError, match="row 302: non-uniform time"):
        read_recording(gap)
