"""The GLR detector: any direction, re-arming, noise learned online with the autocorrelation of
the estimate traces accounted for, the same decisions per sample and in batch, dt followed."""

import json
import subprocess
import sys
import warnings
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import lfilter

from hoid_fsim.detect.glr import PARAMS, GlrConfig, GlrDetector, GlrState, features, glr_run
from hoid_fsim.detect.registry import GLR_DEFAULT, make_detector


def rls_like(n_streams, seconds, dt, lam, sd, seed):
    """Log-parameter traces like an RLS estimate's: white noise through the pole ``lam``
    (per sample), scaled to ``sd``; (P, n, T)."""
    rng = np.random.default_rng(seed)
    T = int(round(seconds / dt))
    w = rng.normal(size=(len(PARAMS), n_streams, T))
    y = lfilter([np.sqrt(1 - lam**2)], [1, -lam], w, axis=2)
    return sd * y


def traces(Y):
    return {p: np.exp(Y[j]) for j, p in enumerate(PARAMS)}


CFG = GLR_DEFAULT


@pytest.mark.slow
def test_an_hour_of_autocorrelated_noise_gives_at_most_one_alarm():
    Y = rls_like(4, 3600.0, 0.01, CFG.lam, 0.08, seed=3)  # 4 streams x 1 h
    r = glr_run(traces(Y), CFG)
    assert sum(len(e) for e in r.events) <= 4  # <= 1 per hour per stream
    # without the dead zone and at a lower threshold, the AR(1) model keeps a few alarms, while
    # the same noise read as i.i.d. (rho = 0 in the variance factors) alarms all the time
    bare = CFG.with_(min_change=0.0, h=30.0)
    ar1 = sum(len(e) for e in glr_run(traces(Y), bare).events)
    iid = sum(len(e) for e in glr_run(traces(Y), bare.with_(lam=1e-9)).events)
    assert ar1 <= 16 and iid > 50 * max(ar1, 1), (ar1, iid)


def test_the_window_scan_is_the_statistic_of_every_window_pair():
    """The scan's best window against the definition, one window pair at a time: the masked,
    dead-zoned difference of NaN-aware means, in the inverse covariance, over v(L, R)."""
    Y = rls_like(2, 120.0, 0.01, CFG.lam, 0.08, seed=5)
    Y[1, 0, 3000:7000] = np.nan  # stream 0 without Kedot from 30 to 70 s
    Y[1, 0, 9000:] += 0.6
    st = GlrState(2, CFG.with_(h=np.inf), 0.01)
    X = features(traces(Y), st.cfg)
    X[:, :, : st.n_skip] = np.nan
    checked = 0
    for b in range(X.shape[2] // st.B):
        st.block(X[:, :, b * st.B : (b + 1) * st.B], (b + 1) * st.B - 1)
        for j in range(2):
            since = int(st.k - st.armed_at[j])
            if since < st.R_min + st.L_min:
                continue
            want, last = (-1.0, 0), st.k - 1
            for L in range(st.L_min, min(st.L_max, since - st.R_min) + 1):
                R = min(st.R, since - L)
                test, ref = st._window(j, last - L + 1, last), st._window(j, last - L - R + 1, last - L)
                m = (st.n_diff[j] >= st.cfg.n_init) & (np.isfinite(test).sum(0) * 2 >= L)
                m &= np.isfinite(ref).sum(0) * 2 >= R
                if not m.any():
                    continue
                with np.errstate(invalid="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # a parameter with no value
                    D = (np.nanmean(test, 0) - np.nanmean(ref, 0))[m]
                D = np.sign(D) * np.maximum(np.abs(D) - st.cfg.min_change, 0.0)
                g = D @ st._cov_inv(j, m) @ D / st.vf[L, R]
                if g > want[0]:
                    want = (g, L)
            got = st._scan(j, since, st.L_min)
            assert got[1] == want[1] and got[0] == pytest.approx(want[0], rel=1e-9, abs=1e-12)
            checked += 1
    assert checked > 100


@pytest.mark.parametrize("delta", [(0.7, 0.7, 0, 0), (-0.5, 0.8, 0, 0), (0, 0, 0.6, 0), (0, -0.7, 0, 0)])
def test_a_change_in_any_direction_is_detected_with_its_onset(delta):
    Y = rls_like(3, 120.0, 0.01, CFG.lam, 0.05, seed=1)
    i = int(60.0 / 0.01)
    Y[:, :, i:] += np.array(delta)[:, None, None]
    r = glr_run(traces(Y), CFG)
    for ev in r.events:
        assert len(ev) == 1
        assert 55.0 <= ev[0].t_d <= 61.0 and ev[0].t_d < ev[0].t_alarm < 70.0
        for j, p in enumerate(PARAMS):  # parameters before / after the change
            assert np.log(ev[0].after[p] / ev[0].before[p]) == pytest.approx(delta[j], abs=0.25)


def test_it_rearms_and_reports_each_change_once():
    Y = rls_like(2, 300.0, 0.01, CFG.lam, 0.05, seed=2)
    for t0, d in ((60.0, 0.8), (160.0, -0.8), (250.0, 0.8)):  # up, back, up again
        Y[1, :, int(t0 / 0.01) :] += d
    r = glr_run(traces(Y), CFG)
    for ev in r.events:
        assert [round(e.t_d / 10) for e in ev] == [6, 16, 25], [e.t_d for e in ev]


def test_per_sample_and_batch_give_the_same_events_and_statistic():
    Y = rls_like(1, 100.0, 0.01, CFG.lam, 0.05, seed=5)
    Y[:2, :, 5000:] += 0.6
    Y[1, 0, ::3] = np.nan  # Kedot missing every third sample
    tr = traces(Y)
    r = glr_run(tr, CFG)
    det = GlrDetector(CFG, 0.01, t0=2.0)
    stats = [
        det.update(i * 0.01, SimpleNamespace(**{p: tr[p][0, i] for p in PARAMS})) for i in range(Y.shape[2])
    ]
    ends = r.block_end
    assert np.array_equal(np.array(stats)[ends], r.stat[0])
    assert [(e.t_d, e.t_alarm, e.before, e.after) for e in det.events] == [
        (e.t_d + 2.0, e.t_alarm + 2.0, e.before, e.after) for e in r.events[0]
    ]
    assert det.t_d == r.events[0][0].t_d + 2.0 and det.t_alarm == r.events[0][0].t_alarm + 2.0


@pytest.mark.slow
def test_the_noise_model_and_windows_follow_dt():
    """At 60 Hz (the estimator's pole per sample as at 100 Hz) the same seconds-based
    configuration gives few false alarms and the onset in seconds."""
    dt = 1 / 60
    Y = rls_like(4, 1800.0, dt, CFG.lam, 0.08, seed=7)
    assert sum(len(e) for e in glr_run(traces(Y), CFG, dt).events) <= 2
    Z = rls_like(2, 120.0, dt, CFG.lam, 0.05, seed=8)
    Z[:2, :, int(60.0 / dt) :] += 0.7
    for ev in glr_run(traces(Z), CFG, dt).events:
        assert len(ev) == 1 and 55.0 <= ev[0].t_d <= 61.0


def test_missing_estimates_and_bad_values_do_not_break_it():
    Y = rls_like(1, 120.0, 0.01, CFG.lam, 0.05, seed=9)
    Y[0, :, 6000:] += 0.8  # a Ke change; Ke is the one parameter that always has an estimate
    Y[1:, :, :] = np.where(np.random.default_rng(0).random(Y[1:].shape) < 0.6, np.nan, Y[1:])
    Y[:, :, 3000:3500] = np.nan  # 5 s without any estimate
    tr = traces(Y)
    tr["wnm"][0, 100] = np.inf
    tr["zeta_nm"][0, 200] = -1.0  # abs() is taken; 0 and non-finite values are missing
    tr["Kedot"][0, 300] = 0.0
    ev = glr_run(tr, CFG).events[0]
    assert len(ev) == 1 and 55.0 <= ev[0].t_d <= 61.0


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError, match="L_min <= L_max"):
        GlrConfig(L_min=10.0, L_max=5.0).blocks(0.01)


@pytest.mark.slow
def test_the_monitor_runs_it_in_a_closed_loop_run():
    assert make_detector("GLR").lam == GLR_DEFAULT.lam
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "run",
            "tv12f-t5",
            "--engine",
            "native",
            "--population",
            "clean",
            "--detect",
            "GLR,CUSUM",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert set(s["detections"]) == {"GLR", "CUSUM"}
    ev = s["detection_events"]
    for name in ("GLR", "CUSUM"):  # the first event is the per-run detection
        assert (ev[name][0]["t_d"] if ev[name] else None) == s["detections"][name]
    assert all(set(e) == {"t_d", "t_alarm", "before", "after", "stat"} for e in ev["GLR"])
