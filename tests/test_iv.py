"""The IV estimator (ident/iv.py): unbiased where the RLS is not, exact without remnant, and the
RLS's contract on bad input, gaps and the delay bank."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hoid_fsim.ident.d2c import Status
from hoid_fsim.ident.estimator import BatchEstimator, DelayBank, OnlineEstimator
from hoid_fsim.ident.iv import IVBatch, forcing_frequencies, paper_frequencies
from hoid_fsim.ident.select import make_estimator
from hoid_fsim.params import PARAMS, TRUTH
from hoid_fsim.pilot.population import nominal_subject, population
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.scenario import load_scenario


def _run(cond="ti1", remnant=0.15, subject=None, drift=True, seed=7):
    sub = subject or population(seed, variant="clean")[0]
    r = simulate(
        [RunSpec(load_scenario(cond), sub, seed=seed, remnant=remnant, drift=drift)], engine="native"
    )
    w = r.window(0)
    return r, w, int(round(np.median(r["tau_true"][0, w]) / 0.01)) + 1


@pytest.mark.parametrize("cond", ["ti1", "ti2"])
def test_without_remnant_the_iv_recovers_the_pilot_exactly(cond):
    """No structural error, and the start's prior (a ridge towards the RLS's theta, fading as
    lam^n) gone by the end of one measurement window."""
    r, w, nk = _run(cond, remnant=0.0, subject=nominal_subject(0), drift=False)
    tr = IVBatch(1, nk=nk).run(r["e"][:, w], r["u"][:, w])
    for k in PARAMS:
        assert tr[k][0, -1] == pytest.approx(r[TRUTH[k]][0, -1], rel=1e-6), k


@pytest.mark.parametrize("cond", ["ti1", "ti2"])
def test_with_remnant_the_iv_removes_the_rls_bias(cond):
    """One pilot at 15 % remnant (training seed 7): the RLS's wnm and zeta_nm are off by more
    than 100 %, the IV's Kedot, wnm and zeta_nm are within 25 % (median over the last 20 s)."""
    r, w, nk = _run(cond, 0.15)
    E, U = r["e"][:, w], r["u"][:, w]
    rls = BatchEstimator(1, nk=nk).run(E, U)
    iv = IVBatch(1, nk=nk).run(E, U)
    truth = {k: np.median(r[TRUTH[k]][0, w][-2000:]) for k in PARAMS}

    def err(tr, k):
        return abs(np.nanmedian(tr[k][0, -2000:]) / truth[k] - 1)

    assert err(rls, "wnm") > 1.0 and err(rls, "zeta_nm") > 1.0
    for k in ("Kedot", "wnm", "zeta_nm"):
        assert err(iv, k) < 0.25, (k, err(iv, k))
    assert np.mean(iv["status"][0, 1000:] == Status.OK) > 0.95


def test_per_sample_and_batch_forms_agree_bit_for_bit():
    r, w, nk = _run(remnant=0.15)
    e, u = r["e"][0, w][:3000], r["u"][0, w][:3000]
    tr = IVBatch(1, nk=nk).run(e[None], u[None])
    one = OnlineEstimator(nk=nk, batch=IVBatch)
    xs = [one.update(a, b) for a, b in zip(e, u)]
    rows = np.array([[x.Kedot, x.a1, x.b0] for x in xs])
    np.testing.assert_array_equal(rows[:, 0], tr["Kedot"][0])
    np.testing.assert_array_equal(rows[:, 1], tr["a1"][0])
    np.testing.assert_array_equal(rows[:, 2], tr["b0"][0])


def test_bad_samples_are_rejected_and_leave_the_state_untouched():
    r, w, nk = _run(remnant=0.15)
    e, u = r["e"][0, w][:2000], r["u"][0, w][:2000]
    est = IVBatch(1, nk=nk)
    est.run(e[None], u[None])
    before = [a.copy() for a in (est.theta, est.P, est.C, est.Pf)]
    for bad_e, bad_u, want in ((np.nan, 0.0, Status.REJECTED_NONFINITE), (1e6, 0.0, Status.REJECTED_RANGE),
                               (0.0, np.inf, Status.REJECTED_NONFINITE)):  # fmt: skip
        out = est.update([bad_e], [bad_u])
        assert int(out[0, 11]) == want.value
    for a, b in zip(before, (est.theta, est.P, est.C, est.Pf)):
        np.testing.assert_array_equal(a, b)
    assert est.rejected == {"REJECTED_NONFINITE": 2, "REJECTED_RANGE": 1}
    # the history refills, then estimates resume
    tr = est.run(e[None, :200], u[None, :200])
    assert tr["status"][0, 0] == Status.WARMUP and tr["status"][0, -1] == Status.OK


def test_a_gap_moves_the_phasor_clock_on():
    est = IVBatch(1)
    est.run(np.ones((1, 10)), np.ones((1, 10)))
    est.gap(samples=250)
    assert est.ist[0, 3] == 260 and est.ist[0, 2] == 0
    m = make_estimator(28, estimator="iv")
    m.gap(7)
    assert m.batch.ist[0, 3] == 7


def test_the_delay_bank_runs_the_iv_and_finds_the_delay():
    """The bank of IV models picks the pilot's delay by the whitened residual (the raw one-step
    error of an IV model picked the wrong one in most runs): 8 pilots of training seed 7 at
    15 % remnant, within 10 ms in at least half of them, and more often than the RLS bank."""
    sc = load_scenario("ti1")
    r = simulate([RunSpec(sc, s, seed=7, remnant=0.15) for s in population(7, variant="clean")])
    w = r.window(0)
    true_tau = np.median(r["tau_true"][:, w][:, -2000:], axis=1)
    hits = {}
    for name, batch in (("iv", IVBatch), ("rls", BatchEstimator)):
        tr = DelayBank(r.n, batch=batch).run(r["e"][:, w], r["u"][:, w])
        hits[name] = np.mean(np.abs(np.median(tr["tau"][:, -2000:], axis=1) - true_tau) <= 0.0101)
        if name == "iv":
            assert np.mean(tr["status"][:, -2000:] == Status.OK) > 0.95
    assert hits["iv"] >= 0.5 and hits["iv"] > hits["rls"], hits


@pytest.mark.slow
def test_forcing_frequencies_are_found_in_a_recorded_forcing_function():
    sc = load_scenario("tv12f-t5")
    t = np.arange(sc.n_samples) * sc.dt
    w = forcing_frequencies(t, sc.forcing_at(t))
    np.testing.assert_allclose(w, paper_frequencies(), rtol=2e-3)
    with pytest.raises(ValueError, match="not a sum of at most"):
        forcing_frequencies(t, np.random.default_rng(0).normal(size=t.size))
    with pytest.raises(ValueError, match="constant"):
        forcing_frequencies(t, np.ones(t.size))
    with pytest.raises(ValueError, match="frequencies"):
        IVBatch(1, freqs=[-1.0])


def test_the_monitor_feeds_its_detectors_the_rls_they_were_tuned_on():
    from hoid_fsim.monitoring.stream import Monitor

    m = Monitor(detectors=["CUSUM", "PCUSUM"], estimator="iv")
    assert isinstance(m.est.batch, IVBatch)
    assert sorted(m.det_est) == [0.99609, 0.999]
    assert all(type(e.batch) is BatchEstimator for e in m.det_est.values())
    assert Monitor(detectors=["CUSUM"]).det_est == {}  # the RLS monitor's own estimate serves


def test_the_iv_has_its_own_memory_and_lam_still_sets_it():
    from hoid_fsim.ident.iv import LAMBDA_IV
    from hoid_fsim.monitoring.stream import Monitor, monitor_factory

    assert make_estimator(28, estimator="iv").lam == LAMBDA_IV != 0.99609
    assert make_estimator(28, estimator="rls").lam == 0.99609
    assert make_estimator("auto", 0.997, estimator="iv").lam == 0.997
    assert monitor_factory(28, estimator="iv").lam == LAMBDA_IV
    # a detector with no memory of its own reads the paper's RLS, whatever the IV's lam
    m = Monitor(detectors=["CUSUM"], estimator="iv", lam=0.997)
    assert m.est.lam == 0.997 and sorted(m.det_est) == [0.99609]


def test_the_iv_traces_are_at_most_half_again_as_noisy_as_the_rls():
    """std(log Kedot) over the last 20 s, median over the 8 clean pilots of training seed 7 at
    30 % remnant in TI2 (where the IV at the RLS's memory was 2.4x as noisy)."""
    sc = load_scenario("ti2")
    r = simulate([RunSpec(sc, s, seed=7, remnant=0.30) for s in population(7, variant="clean")])
    w = r.window(0)

    def noise(tr):
        kd = np.where(tr["status"][:, -2000:] == Status.OK, tr["Kedot"][:, -2000:], np.nan)
        return np.nanmedian(np.nanstd(np.log(np.abs(kd)), axis=1))

    rls = noise(BatchEstimator(r.n).run(r["e"][:, w], r["u"][:, w]))
    iv = noise(IVBatch(r.n).run(r["e"][:, w], r["u"][:, w]))
    assert iv < 1.5 * rls, (iv, rls)


def test_identify_runs_the_detectors_on_the_rls_also_with_the_iv():
    """``identify --estimator iv --detect`` detects as the monitor does: each detector on the
    RLS it was tuned on, so the detections are the RLS run's."""
    from hoid_fsim.detect.registry import detect_on_traces

    r = simulate([RunSpec(load_scenario("tv12f-t5"), population(7)[0], seed=7)])
    w = r.window(0)
    e, u = r["e"][0, w], r["u"][0, w]
    one = lambda tr: {k: v[0] for k, v in tr.items()}  # noqa: E731
    rls = one(BatchEstimator(1).run(e[None], u[None]))
    iv = one(IVBatch(1).run(e[None], u[None]))
    names = ["CUSUM", "PCUSUM", "MA-Kedot"]
    want = detect_on_traces(rls, names, 0.01, signals=(e, u))
    assert detect_on_traces(iv, names, 0.01, signals=(e, u), estimator="iv") == want
    # the IV's own traces would give other detections (what identify did before)
    assert detect_on_traces(iv, names, 0.01, signals=(e, u)) != want


@pytest.mark.slow
def test_identify_with_the_iv_needs_the_forcing_function_column(tmp_path):
    r, w, _ = _run(remnant=0.15)
    full = tmp_path / "full.csv"
    bare = tmp_path / "bare.csv"
    t = r.t[w] - r.t[w][0]
    cols = {"t": t, "e": r["e"][0, w], "u": r["u"][0, w], "ft": r["ft"][0, w]}
    from hoid_fsim.recording import write_columns

    write_columns(full, cols)
    write_columns(bare, {k: v for k, v in cols.items() if k != "ft"})
    cmd = [sys.executable, "-m", "hoid_fsim.cli", "identify", "--estimator", "iv", "--json"]
    p = subprocess.run([*cmd, str(full), str(bare)], capture_output=True, text=True, timeout=300)
    lines = [json.loads(x) for x in p.stdout.splitlines()]
    assert p.returncode == 1
    assert lines[0]["estimator"] == "iv" and lines[0]["median_last_20s"]["wnm"] == pytest.approx(
        np.median(r["wnm_true"][0, w][-2000:]), rel=0.3
    )
    assert "needs the forcing function, a column ft" in lines[1]["error"]
    # not asked for by name, the IV falls back to the RLS on a file without the forcing function
    p = subprocess.run([*cmd[:-3], "--json", str(bare)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and json.loads(p.stdout)["estimator"] == "rls"


def test_the_run_summary_names_the_estimator_and_the_rls_bias():
    from hoid_fsim.experiment.single import format_summary

    base = {"scenario": "ti1", "engine": "native", "subject": 1, "seed": 0, "duration": 1.0,
            "n_samples": 100, "run_in": 0.0, "rms_e": 0.5, "rms_u": 0.1, "wall_time_s": 1.0,
            "remnant_fraction": {"achieved": 0.15}}  # fmt: skip
    for name in ("rls", "iv"):
        est = {"estimator": {"name": name}, "median_last_20s": {"Ke": 0.05}, "truth_last_20s": {"Ke": 0.06}}
        text = format_summary({**base, "estimates": est})
        assert f"{name.upper()} estimates" in text
        assert ("biased by the remnant" in text) == (name == "rls")


def test_the_run_summary_shows_a_missing_estimate_and_counts_the_later_detections():
    from hoid_fsim.experiment.single import format_summary

    s = {"scenario": "ce-switch-1h", "engine": "native", "subject": 1, "seed": 0, "duration": 3600.0,
         "n_samples": 360000, "run_in": 5.0, "rms_e": 0.5, "rms_u": 0.1, "wall_time_s": 80.0,
         "remnant_fraction": {"achieved": 0.15},
         "estimates": {"estimator": {"name": "rls"}, "median_last_20s": {"Ke": 0.05, "Kedot": None},
                       "truth_last_20s": {"Ke": 0.06, "Kedot": 0.02}},
         "detections": {"LOOP": 67.0, "CUSUM": None}, "alarms": {"LOOP": 70.0, "CUSUM": None},
         "detection_events": {"LOOP": [{"t_d": 67.0}, {"t_d": 160.0}, {"t_d": 250.0}],
                              "CUSUM": []}}  # fmt: skip
    lines = format_summary(s).splitlines()
    assert any(ln.split()[:2] == ["Kedot", "-"] for ln in lines)  # no usable estimate: a dash
    loop = next(ln for ln in lines if ln.strip().startswith("LOOP"))
    assert "and 2 more" in loop
    assert "more" not in next(ln for ln in lines if ln.strip().startswith("CUSUM"))
