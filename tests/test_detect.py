import json
import subprocess
import sys

import numpy as np
import pytest

from hoid_fsim.detect import projcusum as pc
from hoid_fsim.detect.band import BandDetector, band_run
from hoid_fsim.detect.cusum import CusumConfig, CusumDetector, calibrate_h, cusum_run
from hoid_fsim.detect.metrics import classify, counts, mse

DT = 0.01


def step_trace(n=6000, at=3000, size=0.05, noise=0.002, seed=0):
    rng = np.random.default_rng(seed)
    x = np.full(n, 0.06) + noise * rng.normal(size=n)
    x[at:] += size
    return x


def test_tica_detects_a_step_at_its_start_after_dT():
    x = step_trace()
    r = band_run(x[None], 0.02, 3.0, DT, ref=np.full(x.size, 0.06))
    assert r.i_d[0] == 3000 and r.i_alarm[0] == 3300
    assert r.t_d()[0] == pytest.approx(30.0) and r.t_alarm()[0] == pytest.approx(33.0)
    # three levels: filtered implies unfiltered; step latched from the alarm on
    assert np.all(r.unfiltered[r.filtered])
    assert not r.step[0, 3299] and np.all(r.step[0, 3300:])


def test_excursions_shorter_than_dT_are_not_detections():
    x = np.full(3000, 0.06)
    x[1000:1299] += 0.05  # 2.99 s outside
    r = band_run(x[None], 0.02, 3.0, DT, ref=np.full(x.size, 0.06))
    assert r.i_alarm[0] == -1 and r.unfiltered[0, 1100]


def test_ma_band_follows_the_trace_and_has_a_warmup():
    x = step_trace(size=0.05)
    r = band_run(x[None], 0.012, 3.0, DT, ns=1500)
    assert np.all(np.isnan(r.center[0, :1499])) and np.isfinite(r.center[0, 1499])
    assert r.center[0, 2999] == pytest.approx(0.06, abs=1e-3)
    assert r.i_d[0] == 3000  # the step leaves the band of the old average for > 3 s
    r2 = band_run(x[None], 0.012, 3.0, DT, ns=200)  # a fast average catches up within dT
    assert r2.i_alarm[0] == -1


def test_nan_samples_hold_the_run():
    x = step_trace(noise=0.0)
    x[3100:3200] = np.nan
    r = band_run(x[None], 0.02, 3.0, DT, ref=np.full(x.size, 0.06))
    assert r.i_d[0] == 3000 and r.i_alarm[0] == 3300
    assert np.all(r.level[0, 3100:3200] == -1)


def test_per_sample_detector_equals_batch():
    x = step_trace(seed=3)
    for kw in ({"ns": 1500}, {"ref": np.full(x.size, 0.06)}):
        r = band_run(x[None], 0.012, 3.0, DT, **kw)
        det = BandDetector("Kedot", 0.012, 3.0, DT, **kw)
        for i, v in enumerate(x):
            det.update(i * DT, float(v))
        assert np.array_equal(np.array(det.levels), r.level[0])
        assert det.t_d == pytest.approx(r.t_d()[0])


def test_classification_follows_the_paper():
    M = 40.96
    t_d = np.array([45.0, 40.0, 61.0, np.nan, 10.0, np.nan])
    tv = np.array([True, True, True, True, False, False])
    lab = classify(t_d, tv, M)
    assert lab.tolist() == ["TP", "FP", "FP", "FN", "FP", "TN"]
    c = counts(lab)
    assert (c["TP"], c["FP"], c["FN"], c["TN"], c["sum"]) == (1, 3, 1, 1, 6)
    assert c["acc"] == pytest.approx(100 * 2 / 6)
    # Eq. (14): early or missing detections count as t_d = 0
    assert mse([45.0, 30.0, np.nan], M) == pytest.approx(((M - 45.0) ** 2 + 2 * M**2) / 3)


CFG = CusumConfig(params=("Kedot",), k=0.1, Tb=20.0, scale=1.0, freeze=0.05, log=True)


def ou_traces(n, T, seed, level=0.066, rel=0.1, tau=3.0):
    rng = np.random.default_rng(seed)
    a = np.exp(-DT / tau)
    z = np.zeros((n, T))
    w = rng.normal(size=(n, T)) * np.sqrt(1 - a * a)
    for i in range(1, T):
        z[:, i] = a * z[:, i - 1] + w[:, i]
    return level * np.exp(rel * z)


@pytest.mark.slow
def test_cusum_threshold_gives_the_false_alarm_rate_on_new_no_change_data():
    train = ou_traces(200, 8192, seed=1)
    h = calibrate_h({"Kedot": train}, CFG, 0.05)
    test = ou_traces(400, 8192, seed=2)
    r = cusum_run({"Kedot": test}, CFG.with_(h=h))
    fa = np.mean(r.i_alarm >= 0)
    assert 0.01 <= fa <= 0.12, fa  # the nominal 5 %, within sampling error of 400 runs


def test_cusum_detects_a_relative_step_with_a_good_onset():
    x = ou_traces(40, 8192, seed=4, rel=0.05)
    x[:, 4096:] *= 1.6
    h = calibrate_h({"Kedot": ou_traces(200, 8192, seed=5, rel=0.05)}, CFG, 0.05)
    r = cusum_run({"Kedot": x}, CFG.with_(h=h))
    assert np.mean(r.i_alarm > 4096) >= 0.9
    err = np.abs(r.t_d() - 40.96)
    assert np.median(err) < 1.0 and np.mean(err < 3.0) >= 0.9, err


def test_cusum_onset_of_a_ramp_is_near_its_midpoint():
    T = 8192
    t = np.arange(T) * DT
    ramp = 1.0 + 0.6 / (1 + np.exp(-0.5 * (t - 45.0)))  # slow sigmoid centred at 45 s
    x = 0.066 * ramp[None, :] * np.ones((5, 1))
    h = calibrate_h({"Kedot": ou_traces(200, T, seed=6, rel=0.05)}, CFG, 0.05)
    r = cusum_run({"Kedot": x}, CFG.with_(h=h))
    assert np.all(np.abs(r.t_d() - 45.0) < 3.0), r.t_d()
    assert np.all(r.t_alarm() > r.t_d())


def test_cusum_per_sample_equals_batch():
    x = ou_traces(1, 5000, seed=7)[0]
    x[2500:] *= 1.6
    cfg = CFG.with_(h=30.0)
    r = cusum_run({"Kedot": x[None]}, cfg)

    class E:  # an estimate-like object
        pass

    det = CusumDetector(cfg)
    for i, v in enumerate(x):
        e = E()
        e.Kedot = float(v)
        det.update(i * DT, e)
    assert np.allclose(det.stats, r.stat[0], rtol=0, atol=0)
    assert det.t_alarm == pytest.approx(r.t_alarm()[0]) and det.t_d == pytest.approx(r.t_d()[0])


P4 = pc.PARAMS


def ou4(n, T, seed, rel=(0.3, 0.04, 0.06, 0.07), tau=3.0):
    """Four positive no-change estimate traces with slow correlated noise of known log std."""
    return {p: ou_traces(n, T, seed=seed + j, rel=r, tau=tau) for j, (p, r) in enumerate(zip(P4, rel))}


PCFG = pc.ProjCusumConfig(
    scales=(0.3, 0.04, 0.06, 0.07), weights=(-0.3, 0.9, -0.2, -0.2), k=2.0, Tb=40.0, skip=3.0
)


@pytest.mark.slow
def test_pcusum_threshold_gives_the_false_alarm_rate_on_new_no_change_data():
    h = pc.calibrate_h(ou4(200, 8192, 10), PCFG, 0.05)
    r = pc.projcusum_run(ou4(400, 8192, 20), PCFG.with_(h=h))
    fa = np.mean(r.i_alarm >= 0)
    assert 0.01 <= fa <= 0.12, fa


def test_pcusum_detects_a_change_along_its_direction_not_across_it():
    h = pc.calibrate_h(ou4(200, 8192, 30), PCFG, 0.05)
    w = PCFG.direction()
    along = ou4(40, 8192, 40)
    across = ou4(40, 8192, 40)
    for j, p in enumerate(P4):  # 8 noise units along w, at 40.96 s
        along[p][:, 4096:] *= np.exp(8 * w[j] * PCFG.scales[j])
    # the same size, orthogonal to w (a Kedot rise with a Ke rise that cancels it on w)
    v = np.array([w[1], -w[0], 0.0, 0.0]) / np.hypot(w[0], w[1])
    for j, p in enumerate(P4):
        across[p][:, 4096:] *= np.exp(8 * v[j] * PCFG.scales[j])
    ra = pc.projcusum_run(along, PCFG.with_(h=h))
    rx = pc.projcusum_run(across, PCFG.with_(h=h))
    assert np.mean(ra.i_alarm > 4096) >= 0.9
    err = np.abs(ra.t_d() - 40.96)
    assert np.nanmedian(err) < 1.0, err
    assert np.all(ra.t_alarm()[ra.i_alarm >= 0] >= ra.t_d()[ra.i_alarm >= 0])
    assert np.mean(rx.i_alarm >= 0) <= 0.15  # no more than its false-alarm rate


def test_pcusum_learns_scales_and_direction_from_data():
    tr = ou4(50, 8192, 50)
    sc = pc.learn_scales(tr)
    assert np.allclose(sc, PCFG.scales, rtol=0.3), sc  # the OU traces' known log std
    for j, (p, f) in enumerate(zip(P4, (-1.0, 2.0, 0.0, 0.0))):
        tr[p][:, 4500:] *= np.exp(f * sc[j])
    w = pc.learn_direction(tr, PCFG.with_(scales=sc), (10, 30), (50, 65))
    assert np.allclose(w, np.array([-1, 2, 0, 0]) / np.sqrt(5), atol=0.1), w


def test_pcusum_per_sample_equals_batch_and_skips_missing_estimates():
    tr = {p: v[:1] for p, v in ou4(1, 5000, 60).items()}
    tr["Kedot"][0, 2500:] *= 1.5
    tr["wnm"][0, 1200:1300] = np.nan  # no estimate: the sample is skipped
    cfg = PCFG.with_(h=300.0)
    r = pc.projcusum_run(tr, cfg)

    class E:
        pass

    det = pc.ProjCusumDetector(cfg)
    assert det.lam == cfg.lam
    for i in range(5000):
        e = E()
        for p in P4:
            setattr(e, p, float(tr[p][0, i]))
        det.update(i * DT, e)
    assert np.array_equal(det.stats, r.stat[0])
    assert list(det.stats[1200:1300]) == [det.stats[1199]] * 100  # held through the gap
    assert det.t_alarm == pytest.approx(r.t_alarm()[0]) and det.t_d == pytest.approx(r.t_d()[0])
    assert 25.0 <= det.t_d <= det.t_alarm < 30.0


def test_pcusum_refuses_a_bad_direction():
    with pytest.raises(ValueError, match="one entry per parameter"):
        pc.ProjCusumConfig(weights=(1.0, 0.0)).direction()
    with pytest.raises(ValueError):
        pc.ProjCusumConfig(weights=(0.0, 0.0, 0.0, 0.0)).direction()


@pytest.mark.slow
def test_experiment_cli_writes_the_report(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "experiment", "--out", str(tmp_path), "--json"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert p.returncode == 0, p.stderr
    js = json.loads(p.stdout)
    assert js["runs"] == 192
    assert set(js["table5"]) == {"TICA-Ke", "TICA-Kedot", "MA-Ke", "MA-Kedot"}
    for k in ("TV12F", "TV12S", "TI"):
        s = js["table5"]["MA-Kedot"][k]
        assert s["sum"] == (72 if k != "TI" else 48)
    # the registry's defaults are what this tuning chose (on training subjects only)
    from hoid_fsim.detect.registry import CUSUM_DEFAULT, PCUSUM_DEFAULT

    pj = js["pcusum_config"]
    for key in ("k", "Tb", "skip", "lam", "phi"):
        assert pj[key] == getattr(PCUSUM_DEFAULT, key), key
    assert np.allclose(pj["scales"], PCUSUM_DEFAULT.scales, rtol=1e-3)
    assert np.allclose(pj["weights"], PCUSUM_DEFAULT.weights, rtol=1e-3, atol=1e-4)
    assert pj["h"] == pytest.approx(PCUSUM_DEFAULT.h, rel=1e-3)
    cj = js["cusum_config"]
    assert (cj["k"], cj["Tb"]) == (CUSUM_DEFAULT.k, CUSUM_DEFAULT.Tb)
    assert cj["h"] == pytest.approx(CUSUM_DEFAULT.h, rel=1e-3)
    for f in (
        "report.md",
        "summary.json",
        "fig06_ti_boxplots.png",
        "fig07_tv12f_traces.png",
        "fig08_tv12s_traces.png",
        "fig11_tica_example.png",
        "fig12_ma_example.png",
        "fig13_lags.png",
        "sensitivity.png",
    ):
        assert (tmp_path / f).stat().st_size > 1000, f


@pytest.mark.slow
def test_run_and_identify_report_the_same_detections(tmp_path):
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "run",
            "tv12f-t5",
            "--engine",
            "native",
            "--out",
            str(tmp_path),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    s = json.loads(run.stdout)
    assert set(s["detections"]) == {"LOOP-W", "PCUSUM", "CUSUM", "MA-Kedot"}
    assert s["detections"]["PCUSUM"] is not None  # a TV12F run: the change is detected
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "identify",
            str(tmp_path / "recording.csv"),
            "--detect",
            "LOOP-W,PCUSUM,CUSUM,MA-Kedot",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    for name in ("LOOP-W", "PCUSUM", "CUSUM", "MA-Kedot"):  # LOOP-W from the recorded e, u
        assert r["detections"][name] == pytest.approx(s["detections"][name], abs=1e-9)
        assert r["alarms"][name] == pytest.approx(s["alarms"][name], abs=1e-9)
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "identify",
            str(tmp_path / "recording.csv"),
            "--detect",
            "TICA-Kedot",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "--reference" in bad.stderr


def test_monitor_runs_a_detection_estimator_for_pcusum_and_gaps_it():
    from hoid_fsim.monitoring.stream import Monitor

    m = Monitor(detectors=["PCUSUM", "MA-Kedot"])
    assert list(m.det_est) == [0.999]  # one extra estimator; MA reads the paper's
    rng = np.random.default_rng(0)
    e = rng.normal(size=600)
    for v in e[:300]:
        m.update(float(v), 0.1 * float(v))
    m.skip(5)
    for v in e[300:]:
        m.update(float(v), 0.1 * float(v))
    assert m.i == 605 and len(m.detectors[0].stats) == 605
    assert m.det_est[0.999].batch.samples == 600  # the gap reached it too (no samples fed)
