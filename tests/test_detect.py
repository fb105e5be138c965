import json
import subprocess
import sys

import numpy as np
import pytest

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


def test_experiment_cli_writes_the_report(tmp_path):
    p = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "experiment", "--out", str(tmp_path),
                        "--json"], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    js = json.loads(p.stdout)
    assert js["runs"] == 192
    assert set(js["table5"]) == {"TICA-Ke", "TICA-Kedot", "MA-Ke", "MA-Kedot"}
    for k in ("TV12F", "TV12S", "TI"):
        s = js["table5"]["MA-Kedot"][k]
        assert s["sum"] == (72 if k != "TI" else 48)
    for f in ("report.md", "summary.json", "fig06_ti_boxplots.png", "fig07_tv12f_traces.png",
              "fig08_tv12s_traces.png", "fig11_tica_example.png", "fig12_ma_example.png",
              "fig13_lags.png", "sensitivity.png"):
        assert (tmp_path / f).stat().st_size > 1000, f


def test_run_and_identify_report_the_same_detections(tmp_path):
    run = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "run", "tv12f-t5", "--engine",
                          "native", "--out", str(tmp_path), "--json"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    s = json.loads(run.stdout)
    assert set(s["detections"]) == {"CUSUM", "MA-Kedot"}
    p = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "identify",
                        str(tmp_path / "recording.csv"), "--detect", "CUSUM,MA-Kedot", "--json"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    for name in ("CUSUM", "MA-Kedot"):
        assert r["detections"][name] == pytest.approx(s["detections"][name], abs=1e-9)
        assert r["alarms"][name] == pytest.approx(s["alarms"][name], abs=1e-9)
    bad = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "identify",
                          str(tmp_path / "recording.csv"), "--detect", "TICA-Kedot"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--reference" in bad.stderr
