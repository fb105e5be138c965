import json
import subprocess
import sys

import numpy as np
import pytest

from hoid_fsim.pilot.population import population
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.scenario import ce_scenario_names, load_scenario


@pytest.mark.slow
@pytest.mark.parametrize("name", ce_scenario_names())
def test_closed_loop_stable_in_all_conditions(name):
    sc = load_scenario(name)
    r = simulate([RunSpec(sc, s, seed=5) for s in population(0)])
    rms_f = np.sqrt(sc.forcing.power)
    rms_e = r.rms_e()
    assert np.all(np.isfinite(r["e"]))
    assert np.all(rms_e < rms_f), rms_e  # tracking does better than no control at all
    # no growth: the last 20 s are not worse than twice the window's RMS
    assert np.all(np.sqrt(np.mean(r["e"][:, -2000:] ** 2, axis=1)) < 2 * rms_e)


@pytest.mark.slow
def test_remnant_fraction_is_achieved():
    sc = load_scenario("tv12s-t10")
    subs = population(0)[:3]
    r = simulate([RunSpec(sc, s, seed=2, remnant=f) for s, f in zip(subs, (0.05, 0.15, 0.3))])
    # a TV run: the fraction holds in each phase (H_c1 before M - 10 s, H_c2 after M + 10 s)
    ph = r.extra["remnant_achieved_phases"]
    want = np.array([[0.05] * 2, [0.15] * 2, [0.30] * 2])
    clipped = r.extra["remnant_clipped"]
    assert not clipped[0] and not clipped[1]
    assert np.allclose(ph[~clipped], want[~clipped], rtol=1e-8), ph
    # 30 % is more than this loop can show after M: clipped (and said so), not exceeded
    assert np.all(ph[clipped] <= want[clipped] + 1e-9)
    # so the same pilot is as noisy before M as in a TI1 run (one gain for the whole window put
    # three times the fraction there)
    ti = simulate(
        [RunSpec(load_scenario("ti1"), s, seed=2, remnant=f) for s, f in zip(subs, (0.05, 0.15, 0.3))]
    )
    assert np.allclose(ti.remnant_achieved, [0.05, 0.15, 0.30], rtol=1e-8)
    assert np.all(np.isnan(ti.extra["remnant_achieved_phases"]))
    # the remnant is coloured: first order with a 0.2 s time constant (5 rad/s)
    n = r["n"][2]
    rho = np.corrcoef(n[:-20], n[20:])[0, 1]
    assert rho == pytest.approx(np.exp(-1.0), abs=0.08)


def test_pilot_adapts_after_the_transition_with_lag_and_bounded_rate():
    sc = load_scenario("tv12f-t5")
    sub = population(0)[0]
    r = simulate([RunSpec(sc, sub, seed=1, drift=False)])
    kd = r["Kedot_true"][0]
    t = r.t
    half = t[np.argmax(kd > (sub.Kedot1 + sub.Kedot2) / 2)]
    assert half == pytest.approx(sc.M_abs + sub.lag, abs=0.02)
    rate = np.max(np.diff(kd)) / sc.dt
    assert rate <= sub.G_max * (sub.Kedot2 - sub.Kedot1) / 4 * 1.001


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", *args], capture_output=True, text=True, timeout=300
    )


@pytest.mark.slow
def test_run_cli_is_deterministic(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d, seed in ((a, "7"), (b, "7"), (c, "8")):
        p = run_cli("run", "tv12f-t5", "--engine", "native", "--seed", seed, "--out", str(d), "--json")
        assert p.returncode == 0, p.stderr
        s = json.loads(p.stdout)
        for key in ("scenario", "engine", "seed", "subject", "run_in", "M", "rms_e"):
            assert key in s
        assert s["M"] == pytest.approx(45.96)
    assert (a / "recording.csv").read_bytes() == (b / "recording.csv").read_bytes()
    assert (a / "recording.csv").read_bytes() != (c / "recording.csv").read_bytes()
    header = (a / "recording.csv").read_text().splitlines()[0].split(",")
    for col in (
        "t",
        "e",
        "u",
        "ft",
        "y",
        "Kc",
        "wc",
        "Ke_true",
        "Kedot_true",
        "wnm_true",
        "zeta_true",
        "tau_true",
    ):
        assert col in header
    assert (a / "run.png").stat().st_size > 10_000


def test_run_cli_bad_scenario_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[run]\ndt = -1.0\n[ce]\nKc1 = 1.0\nwc1 = 1.0\n')
    p = run_cli("run", str(bad))
    assert p.returncode == 2
    assert "bad.toml: run.dt" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.slow
def test_the_run_figure_shows_every_line_and_every_detection():
    import matplotlib.pyplot as plt

    from hoid_fsim.experiment.plots import run_figure
    from hoid_fsim.experiment.single import run_scenario
    from hoid_fsim.monitoring.stream import monitor_factory
    from hoid_fsim.task.scenario import load_scenario, with_duration

    sc = with_duration(load_scenario("ce-switch-1h"), 400.0)  # three changes: LOOP re-arms
    res = run_scenario(sc, engine="native", monitor_factory=monitor_factory(detectors=["LOOP", "CUSUM"]))
    fig = run_figure(res)
    try:
        ce, gains, nms, lanes = fig.axes[2], fig.axes[3], fig.axes[4], fig.axes[5]
        kc, wc = (line.get_ydata() for line in ce.get_lines()[:2])
        assert np.all(kc != wc)  # on one log axis: Kc and wc never lie on each other
        labels = [t.get_text() for t in nms.get_legend().get_texts()]
        assert "zeta_nm est" in labels and "wnm est" in labels  # the twin axis is in the legend
        assert [t.get_text() for t in lanes.get_yticklabels()] == ["LOOP", "CUSUM"]  # a lane each
        events = res.summary["detection_events"]
        assert len(events["LOOP"]) >= 2
        onsets = [ln for ln in lanes.get_lines() if ln.get_marker() == ">"]
        assert len(onsets) == sum(len(v) for v in events.values())  # every event, not the first
        lo, hi = gains.get_ylim()  # nothing hidden: samples beyond the limits are drawn on the edge
        est = res.extra["estimate_traces"]
        beyond = np.count_nonzero((est["Ke"] > hi) | (est["Ke"] < lo))
        edge = sum(ln.get_xdata().size for ln in gains.get_lines() if ln.get_marker() in ("^", "v"))
        assert beyond == 0 or edge > 0
    finally:
        plt.close(fig)


def test_a_long_trace_is_drawn_as_its_envelope():
    """An hour's trace is drawn as the min and max of 2000 bins: the same extremes, the same
    time span, a gap where a bin holds no finite sample, the same line whether the trace came
    whole or a chunk at a time, and a short trace as it is."""
    from hoid_fsim.experiment.plots import Envelope

    t = np.arange(360_000) * 0.01
    x = np.sin(0.05 * t) + 0.01 * np.random.default_rng(1).normal(size=t.size)
    x[1000:2000] = np.nan
    x[200_000] = 9.0  # one spike
    whole = Envelope(t.size)
    whole.add(0, t, x)
    tt, xx = whole.line()
    assert xx.size == 4000 and tt[0] == 0.0 and tt[-1] <= t[-1]
    assert np.nanmax(xx) == 9.0 and np.nanmin(xx) == np.nanmin(x)
    assert np.isnan(xx).any()  # the gap stays a gap
    chunked = Envelope(t.size)
    for a in range(0, t.size, 32768):  # chunks that do not fall on the bins' edges
        chunked.add(a, t[a : a + 32768], x[a : a + 32768])
    tc, xc = chunked.line()
    assert np.array_equal(tc, tt) and np.array_equal(xc, xx, equal_nan=True)
    short = Envelope(3000)
    short.add(0, t[:3000], x[:3000])
    ts, xs = short.line()
    assert np.array_equal(xs, x[:3000], equal_nan=True) and np.array_equal(ts, t[:3000])
    odd = Envelope(4001)  # more bins than samples fill: the empty ones start at the last time
    odd.add(0, t[:4001], x[:4001])
    assert np.all(np.diff(odd.line()[0]) >= 0) and odd.line()[0][-1] == t[4000]


def test_a_flight_streamed_in_chunks_writes_what_one_held_in_memory_writes(tmp_path, monkeypatch):
    """``run`` streams a flight a chunk at a time, writing recording.csv as it goes and keeping
    nothing per sample: with chunks of 1000 samples (the run-in, the window, M and the last 20 s
    fall in different chunks) it writes the bytes and the summary of the same run kept whole."""
    import json

    from hoid_fsim.experiment.single import run_scenario
    from hoid_fsim.monitoring.stream import monitor_factory
    from hoid_fsim.sim import loop as simloop
    from hoid_fsim.task.scenario import load_scenario

    sc = load_scenario("tv12f-t5")
    fac = monitor_factory(detectors=["LOOP-W", "CUSUM"])
    whole = run_scenario(sc, subject=2, seed=3, engine="native", monitor_factory=fac)
    whole.write(tmp_path / "whole")
    monkeypatch.setattr(simloop, "CHUNK", 1000)
    out = tmp_path / "streamed"
    res = run_scenario(sc, subject=2, seed=3, engine="native", monitor_factory=fac, keep=False,
                       recording=out / "recording.csv")  # fmt: skip
    assert res.columns == {} and "estimate_traces" not in res.extra
    res.write(out)
    assert (out / "recording.csv").read_bytes() == (tmp_path / "whole" / "recording.csv").read_bytes()
    a, b = (json.loads((d / "summary.json").read_text()) for d in (tmp_path / "whole", out))
    for s in (a, b):
        s.pop("wall_time_s")
    fa, fb = a["remnant_fraction"].pop("achieved"), b["remnant_fraction"].pop("achieved")
    assert abs(fa - fb) <= 1e-12 * fa  # the variance of the pieces together, not one array's
    assert a == b
    assert (out / "run.png").stat().st_size > 0
    # and what the summary read of the flight's end and of M's neighbourhood is what the whole
    # traces say (the digest kept enough of them)
    from hoid_fsim.ident.summary import summarize_traces
    from hoid_fsim.monitoring.stream import around

    tr, cols = whole.extra["estimate_traces"], whole.columns
    tr = {**tr, "status": tr["status"].astype(int)}
    full = summarize_traces(tr["t"], tr)
    for k in ("final", "median_last_20s", "status_counts", "fraction_ok_last_20s"):
        assert b["estimates"][k] == full[k], k
    assert b["estimates"]["around_M"] == around(tr, cols, sc.M_abs)
