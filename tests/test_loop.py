"""The loop-data detector (LOOP): the Chow / score test of the ARX regression between windows,
its variance inflation measured on the reference's blocks, re-arming, the same decisions per
sample and in batch, bad samples dropping only their own rows, dt followed."""

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.signal import lfilter

from hoid_fsim.detect.event import LoopSample
from hoid_fsim.detect.loop import LoopConfig, LoopDetector, LoopState, block_stats, loop_run
from hoid_fsim.detect.registry import LOOP_DEFAULT, make_detector

A1, A2, B0 = -1.2, 0.5, 0.05  # an ARX(2,2) "pilot": stable poles, a gain on the delayed error


def arx_pilot(seconds, dt=0.01, gains=((0.0, 1.0),), noise=0.01, colour=0.0, seed=0, delay=0.27):
    """``(e, u)``: a display error through an ARX(2,2) pilot whose gain is ``g`` from each
    ``(t, g)`` on, with equation error ``noise`` (a level, or ``(t, level)`` steps as the
    gains); with ``colour`` the error and the display
    error are both white noise through a first-order filter of that pole (as in a real loop,
    where the display error is low-pass too)."""
    rng = np.random.default_rng(seed)
    T = int(round(seconds / dt))
    nk = int(round(delay / dt)) + 1
    col = lambda x: lfilter([np.sqrt(1 - colour**2)], [1, -colour], x)  # noqa: E731
    e = col(rng.normal(size=T))
    steps = lambda pairs: np.concatenate(  # noqa: E731
        [np.full(int(round(b / dt)) - int(round(a / dt)), v) for (a, v), (b, _) in
         zip(pairs, [*pairs[1:], (seconds, 0.0)])]
    )  # fmt: skip
    w = steps(noise if isinstance(noise, tuple) else ((0.0, noise),)) * col(rng.normal(size=T))
    g = gains if isinstance(gains, np.ndarray) else steps(gains)  # a trace, or (t, g) steps
    u = np.zeros(T)
    for i in range(nk + 2, T):
        u[i] = -A1 * u[i - 1] - A2 * u[i - 2] + g[i] * B0 * (e[i - nk] + 0.5 * e[i - nk - 1]) + w[i]
    return e, u


def per_sample(e, u, cfg, dt=0.01):
    d = LoopDetector(cfg, dt)
    x = LoopSample()
    stats = []
    for i in range(e.size):
        x.e, x.u = e[i], u[i]
        stats.append(d.update(i * dt, x))
    return d, np.array(stats)


def test_a_gain_change_is_found_at_its_onset_and_each_change_once():
    e, u = arx_pilot(300.0, gains=((0.0, 1.0), (80.0, 1.6), (170.0, 0.8), (260.0, 1.6)), noise=0.02)
    r = loop_run(e, u, LOOP_DEFAULT)
    assert len(r.events) == 3, [(ev.t_d, ev.t_alarm) for ev in r.events]
    for ev, t in zip(r.events, (80.0, 170.0, 260.0)):
        assert t - 1.0 <= ev.t_d <= t + 1.0 and ev.t_alarm <= t + 10.0
    # the events carry the pilot before and after (d2c of the two windows' fits): the gain moves
    ratios = [ev.after["Ke"] / ev.before["Ke"] for ev in r.events]
    assert ratios[0] == pytest.approx(1.6, rel=0.1) and ratios[1] == pytest.approx(0.5, rel=0.1)


@pytest.mark.parametrize("colour", [0.0, 0.9])
def test_no_change_gives_no_alarm_and_kappa_measures_a_coloured_error(colour):
    """White or coloured equation error, no change, 20 minutes: no alarm at the registry's
    threshold; the inflation kappa is 1 for the white error and large for the coloured one
    (without it the coloured error alarms all the time)."""
    e, u = arx_pilot(1200.0, noise=0.03, colour=colour, seed=4)
    st = LoopState(LOOP_DEFAULT.with_(h=np.inf), 0.01)
    h = st.nk + 1
    ep, up = np.r_[np.full(h, np.nan), e], np.r_[np.full(h, np.nan), u]
    kappas, stats = [], []
    for b in range(e.size // st.B):
        sl = slice(b * st.B, (b + 1) * st.B + h)
        stats.append(st.block(*block_stats(ep[sl], up[sl], st.nk, h), (b + 1) * st.B - 1))
        kappas.append(st.kappa)
    k = np.median(kappas[100:])
    assert (k < 1.2) if colour == 0.0 else (k > 2.0), k
    assert max(stats) < LOOP_DEFAULT.h
    raw = np.array(stats) * np.array(kappas)  # the same statistic without the inflation
    assert (raw.max() > 1.5 * LOOP_DEFAULT.h) if colour else True


def test_a_change_towards_less_equation_error_is_found():
    """A pilot who goes back to less gain and, with it, a third of the equation error (as the
    simulated pilots going back from H_c2 to H_c1): the test at the test window's own noise
    level finds it (at the reference's level alone it is missed on this seed)."""
    e, u = arx_pilot(200.0, gains=((0.0, 1.2), (120.0, 1.0)), noise=((0.0, 0.09), (120.0, 0.03)), seed=3)
    r = loop_run(e, u, LOOP_DEFAULT)
    assert [round(ev.t_d) for ev in r.events] == [120], [(ev.t_d, ev.t_alarm) for ev in r.events]
    assert r.events[0].t_alarm <= 130.0


def test_the_scan_is_the_chow_statistic_of_every_window_pair():
    """One block end against the definition: batch least squares on explicit regression rows
    of each reference and test window, the score, its covariance at the smaller of the two
    windows' residual variances and kappa from each reference block's own fit."""
    e, u = arx_pilot(70.0, gains=((0.0, 1.0), (50.0, 1.3)), noise=0.03, colour=0.5, seed=2)
    cfg = LOOP_DEFAULT.with_(h=np.inf, ref=30.0, L_max=15.0)
    st = LoopState(cfg, 0.01)
    nk, B = st.nk, st.B
    r = loop_run(e, u, cfg)
    i = np.arange(nk + 1, e.size)
    phi = np.stack([-u[i - 1], -u[i - 2], e[i - nk], e[i - nk - 1]], axis=1)
    y = u[i]
    blk = i // B
    k = e.size // B  # blocks stepped
    since = k - st.n_skip
    best = -1.0
    for L in range(st.L_min, min(st.L_max, since - st.R_min) + 1):
        R = min(st.R, since - L)
        test = (blk >= k - L) & (blk < k)
        ref = (blk >= k - L - R) & (blk < k - L)
        thR = np.linalg.lstsq(phi[ref], y[ref], rcond=None)[0]
        res = y - phi @ thR
        sig2 = res[ref] @ res[ref] / (ref.sum() - 4)
        q = 0.0
        for b in range(k - L - R, k - L):
            m = blk == b
            zb = phi[m].T @ res[m]
            q += zb @ np.linalg.solve(sig2 * phi[m].T @ phi[m], zb)
        kappa = max(1.0, q / (4 * (R - 1)))
        ML, MR = phi[test].T @ phi[test], phi[ref].T @ phi[ref]
        z = phi[test].T @ (y[test] - phi[test] @ thR)
        own = y[test] - phi[test] @ np.linalg.lstsq(phi[test], y[test], rcond=None)[0]
        sig2 = min(sig2, own @ own / (test.sum() - 4))
        V = kappa * sig2 * (ML + ML @ np.linalg.solve(MR, ML))
        best = max(best, z @ np.linalg.solve(V, z) / 4.0)
    assert r.stat[k - 1] == pytest.approx(best, rel=1e-7)


def test_per_sample_and_batch_give_the_same_events_and_statistic():
    e, u = arx_pilot(200.0, gains=((0.0, 1.0), (90.0, 1.7)), noise=0.03, seed=6)
    e[5000:5040] = np.nan  # a gap
    u[12000] = 1e6  # an absurd stick sample (beyond the estimator's bound)
    r = loop_run(e, u, LOOP_DEFAULT)
    d, stats = per_sample(e, u, LOOP_DEFAULT)
    assert [(x.t_d, x.t_alarm, x.stat) for x in d.events] == [(x.t_d, x.t_alarm, x.stat) for x in r.events]
    assert len(r.events) == 1
    np.testing.assert_array_equal(stats[r.block_end], r.stat)


def test_a_bad_sample_removes_only_the_rows_that_use_it():
    e, u = arx_pilot(3.0, noise=0.03, seed=8)
    nk, h = 28, 29
    clean = block_stats(e, u, nk, h)
    bad_e, bad_u = e.copy(), u.copy()
    bad_e[150], bad_u[200] = np.nan, np.inf
    got = block_stats(bad_e, bad_u, nk, h)
    # e[150] is in rows 150 + nk - 1 .. 150 + nk + 1 (the delayed pair and the idle check);
    # u[200] in rows 200 .. 202
    drop = set(range(150 + nk - 1, 150 + nk + 2)) | {200, 201, 202}
    # (row 29 is idle: the pilot's output starts at sample 30)
    keep = np.array([r for r in range(h + 1, e.size) if r not in drop])
    phi = np.stack([-u[keep - 1], -u[keep - 2], e[keep - nk], e[keep - nk - 1]], axis=1)
    np.testing.assert_allclose(got[0], phi.T @ phi, rtol=1e-12)
    np.testing.assert_allclose(got[1], phi.T @ u[keep], rtol=1e-12)
    assert got[3] == clean[3] - len(drop)
    # an idle stick (held) says nothing about the pilot: its rows are not counted
    held = u.copy()
    held[100:200] = held[100]
    assert block_stats(e, held, nk, h)[3] == clean[3] - 98


def test_dt_is_followed():
    """At 60 Hz the blocks, windows and delay are the same seconds: the same change is found."""
    e, u = arx_pilot(150.0, dt=1 / 60, gains=((0.0, 1.0), (70.0, 1.6)), noise=0.02, seed=9)
    b = LOOP_DEFAULT.blocks(1 / 60)
    assert b["B"] == 60 and b["nk"] == 17
    r = loop_run(e, u, LOOP_DEFAULT, dt=1 / 60)
    assert len(r.events) == 1 and 69.0 <= r.events[0].t_d <= 71.0


def test_bad_configurations_and_inputs_are_refused():
    with pytest.raises(ValueError, match="L_min <= L_max"):
        LoopConfig(L_min=10.0, L_max=5.0).blocks(0.01)
    with pytest.raises(ValueError, match="one length"):
        loop_run(np.zeros(10), np.zeros(11), LOOP_DEFAULT)


@pytest.mark.slow
def test_the_monitor_runs_it_in_a_closed_loop_run():
    """``run --detect LOOP``: the monitor feeds it the loop's samples (no estimator of its
    own), and it finds the adaptation of TV12F-T5 with the pilot's Kedot going up."""
    d = make_detector("LOOP")
    assert d.loop and d.lam is None
    p = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "run", "tv12f-t5", "--engine", "native",
         "--detect", "LOOP,CUSUM", "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    ev = s["detection_events"]["LOOP"]
    assert ev and ev[0]["t_d"] == s["detections"]["LOOP"]
    assert s["M"] < ev[0]["t_d"] <= s["M"] + 10.0, (s["M"], ev)
    assert ev[0]["after"]["Kedot"] > 1.3 * ev[0]["before"]["Kedot"]


def test_a_broken_loop_restarts_the_reference_without_an_alarm():
    """A stick held for 3 s (a stalled transport) and a 2 s gap: each block with too few
    regression rows restarts the reference after it, so nothing is tested across the break
    until a new reference and test window have filled; a change after it is still found."""
    e, u = arx_pilot(240.0, gains=((0.0, 1.0), (180.0, 1.6)), noise=0.02, seed=11)
    u[8000:8300] = u[8000]  # held from 80 to 83 s
    e[12000:12200] = np.nan  # nothing from 120 to 122 s
    r = loop_run(e, u, LOOP_DEFAULT)
    t_end = (r.block_end + 1) * 0.01
    refill = LOOP_DEFAULT.ref_min + LOOP_DEFAULT.L_min
    for t0, t1 in ((80.0, 83.0), (120.0, 122.0)):
        quiet = (t_end > t0) & (t_end < t1 + refill - 0.5)
        assert np.all(r.stat[quiet] == 0.0), (t0, r.stat[quiet].max())
        assert r.stat[(t_end > t1 + refill + 0.5) & (t_end < t1 + refill + 5.0)].max() > 0.0
    assert [round(ev.t_d) for ev in r.events] == [180]


def test_settings_from_the_command_line_change_the_detector_and_bad_ones_are_refused():
    from hoid_fsim.detect.registry import check_settings, run_on_traces
    from hoid_fsim.ident.replay import identify_arrays

    e, u = arx_pilot(200.0, gains=((0.0, 1.0), (100.0, 1.6)), noise=0.02)
    tr, _ = identify_arrays(np.arange(e.size) * 0.01, e, u, dt=0.01)
    names = ["LOOP", "CUSUM"]

    def loop_events(items):
        return run_on_traces(tr, names, 0.01, signals=(e, u), settings=check_settings(items, names))[0].events

    found = loop_events([])
    assert len(found) == 1 and 100.0 <= found[0].t_d <= 103.0
    assert loop_events(["LOOP.h=1e9"]) == []  # the setting reaches the detector
    late = loop_events(["LOOP.skip=120"])  # nothing is tested before 120 + 16 s: the change is old
    assert all(ev.t_d > 120.0 for ev in late)
    for bad, why in (
        ("LOOP.skip", "expected DETECTOR.FIELD=VALUE"),
        ("skip=15", "expected DETECTOR.FIELD=VALUE"),
        ("MA-Kedot.delta=1", "has no settings"),
        ("LOOP.skp=15", "has no setting 'skp'"),
        ("LOOP.h=abc", "not a number"),
        ("LOOP.h=nan", "not a setting"),
        ("LOOP.h=inf", "not a setting"),
        ("LOOP.h=-1", "LOOP refuses it: h = -1 must be > 0"),  # alarms before any change otherwise
        ("LOOP.min_rows=2", "must be in \\(0, 1\\]"),
        ("CUSUM.Tb=0", "CUSUM refuses it: Tb = 0 must be > 0"),
        ("GLR.n_init=2.5", "whole number"),
        ("GLR.h=30", "not among the detectors run"),
        ("LOOP.block=0.01", "LOOP refuses it: block must be"),
    ):
        with pytest.raises(ValueError, match=why):
            check_settings([bad], names)


@pytest.mark.slow
def test_run_records_its_detector_settings():
    p = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "run", "tv12f-t5", "--engine", "native", "--json",
         "--detect", "LOOP", "--set", "LOOP.h=1e9"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["detector_settings"] == {"LOOP": {"h": 1e9}}
    assert s["detections"] == {"LOOP": None}  # the README's run finds the change at 50.0 s by default
    text = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "run", "tv12f-t5", "--engine", "native", "--no-monitor"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert "settings" not in text.stdout  # only a changed setting is named
    bad = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "run", "tv12f-t5", "--set", "LOOP-W.h=-1"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert bad.returncode == 2 and "h = -1 must be > 0" in bad.stderr


def wandering_pilot(seconds, sigma, T, seed=0):
    """``arx_pilot`` whose gain wanders as exp(sigma z), z unit Ornstein-Uhlenbeck of time
    constant ``T``: no change of its mean."""
    from hoid_fsim.pilot.population import ou

    z = ou(np.random.default_rng(seed + 100), int(round(seconds / 0.01)), 0.01, T)
    return arx_pilot(seconds, gains=np.exp(sigma * z), noise=0.01, colour=0.9, seed=seed)


def test_loop_w_takes_the_pilots_own_wander_as_its_null():
    from hoid_fsim.detect.registry import LOOP_DEFAULT, LOOP_W_DEFAULT

    # a gain wandering 30 % (T = 8 s) around a constant mean for 20 minutes: LOOP alarms on it,
    # LOOP-W, whose null is that variation measured on its reference, far less often
    e, u = wandering_pilot(1200.0, 0.3, 8.0)
    n_loop = len(loop_run(e, u, LOOP_DEFAULT).events)
    n_w = len(loop_run(e, u, LOOP_W_DEFAULT).events)
    assert n_loop >= 3 and n_w <= n_loop // 3, (n_loop, n_w)
    # and it still finds a real change of the mean (the gain x1.6 at 150 s)
    e2, u2 = arx_pilot(300.0, gains=((0.0, 1.0), (150.0, 1.6)), noise=0.01, colour=0.9)
    found = loop_run(e2, u2, LOOP_W_DEFAULT).events
    assert found and 148.0 <= found[0].t_d <= 156.0 and found[0].t_alarm < 162.0


def test_loop_w_sees_the_equation_errors_level_and_runs_alike_per_sample():
    from hoid_fsim.detect.registry import LOOP_DEFAULT, LOOP_W_DEFAULT

    e, u = arx_pilot(240.0, noise=((0.0, 0.01), (120.0, 0.03)), colour=0.5)  # the level x3 at 120 s
    ev = loop_run(e, u, LOOP_W_DEFAULT).events
    assert ev and 118.0 <= ev[0].t_d <= 124.0 and ev[0].t_alarm <= 128.0
    # the per-sample detector makes the same decisions, bit for bit, as the recorded run
    d, stats = per_sample(e, u, LOOP_W_DEFAULT)
    r = loop_run(e, u, LOOP_W_DEFAULT)
    assert [(x.t_d, x.t_alarm) for x in d.events] == [(x.t_d, x.t_alarm) for x in r.events]
    np.testing.assert_array_equal(stats[r.block_end], r.stat)
    # without wander and level it is LOOP
    same = LOOP_W_DEFAULT.with_(wander=False, level=False, wait=LOOP_DEFAULT.wait, h=LOOP_DEFAULT.h)
    np.testing.assert_array_equal(loop_run(e, u, same).stat, loop_run(e, u, LOOP_DEFAULT).stat)
