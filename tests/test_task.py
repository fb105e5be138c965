import numpy as np
import pytest

from hoid_fsim.task.forcing import TABLE1_AF, TABLE1_NF, TABLE1_PHI, Forcing, sigmoid
from hoid_fsim.task.scenario import ScenarioError, ce_scenario_names, load_scenario, parse_scenario

# Table 1 of the seed paper, the n_f w_m column as printed (rad/s, 3 decimals)
TABLE1_W = [0.230, 0.384, 0.614, 0.997, 1.687, 2.608, 4.065, 6.596, 10.661, 17.564]


def test_forcing_frequencies_match_table1():
    f = Forcing()
    assert np.allclose(f.omega, TABLE1_W, atol=6e-4)
    assert np.all(np.diff(TABLE1_NF) > 0)
    # every frequency is an integer number of periods in T_m (no leakage in the window)
    assert np.allclose((f.omega * f.T_m / (2 * np.pi)) % 1, 0)


def test_forcing_signal_is_the_shifted_sum_of_sines():
    f = Forcing(shift=10.5)
    t = np.linspace(-15, 81.92, 997)
    ref = sum(
        A * np.sin(n * 2 * np.pi / 81.92 * (t + 10.5) + p)
        for n, A, p in zip(TABLE1_NF, TABLE1_AF, TABLE1_PHI)
    )
    assert np.allclose(f(t), ref, atol=1e-12)
    # backward shift: f_shifted(t) = f_unshifted(t + 10.5)
    assert np.allclose(f(t), Forcing(shift=0.0)(t + 10.5), atol=1e-12)


def test_forcing_power_and_bandwidth():
    f = Forcing()
    assert f.power == pytest.approx(2.25, abs=0.005)  # "power 2.25 deg^2"
    t = np.arange(8192) * 0.01
    assert np.mean(f(t) ** 2) == pytest.approx(f.power, rel=1e-6)  # periodic in the window


def test_forcing_identical_in_window_for_every_run_in():
    ref = None
    for name in ("tv12f-t5", "tv12f-t10", "tv12f-t15", "ti1"):
        sc = load_scenario(name)
        tw = sc.t[sc.i_window : sc.i_window + sc.n_window]
        sig = sc.forcing_at(tw)
        ref = sig if ref is None else ref
        assert np.array_equal(sig, ref)


def test_sigmoid():
    t = np.linspace(0, 80, 8001)
    for G in (0.5, 100.0):
        p = sigmoid(t, 90.0, 30.0, G, 40.0)
        assert np.all(np.isfinite(p))
        assert p[0] == pytest.approx(90.0, abs=1e-6) and p[-1] == pytest.approx(30.0, abs=1e-6)
        assert float(sigmoid(40.0, 90.0, 30.0, G, 40.0)) == pytest.approx(60.0)
        assert np.all(np.diff(p) <= 0)
    # maximum rate of change is G (P2 - P1) / 4, at M
    p = sigmoid(t, 0.0, 1.0, 0.5, 40.0)
    assert np.max(np.gradient(p, t)) == pytest.approx(0.5 / 4, rel=1e-4)


def test_eight_conditions_match_table2():
    expect = {  # name: (run-in, time-varying, G, Kc1, wc1)
        "ti1": (5, False, None, 90, 6),
        "ti2": (5, False, None, 30, 0.2),
        "tv12s-t5": (5, True, 0.5, 90, 6),
        "tv12s-t10": (10, True, 0.5, 90, 6),
        "tv12s-t15": (15, True, 0.5, 90, 6),
        "tv12f-t5": (5, True, 100, 90, 6),
        "tv12f-t10": (10, True, 100, 90, 6),
        "tv12f-t15": (15, True, 100, 90, 6),
    }
    assert set(ce_scenario_names()) == set(expect)
    for name, (ri, tv, G, Kc1, wc1) in expect.items():
        sc = load_scenario(f"scenarios/{name}.toml")
        assert sc.run_in == ri and sc.T_m == 81.92 and sc.dt == 0.01
        assert sc.ce.time_varying == tv and sc.ce.G == G
        assert (sc.ce.Kc1, sc.ce.wc1) == (Kc1, wc1)
        if tv:
            assert (sc.ce.Kc2, sc.ce.wc2, sc.ce.M) == (30, 0.2, 40.96)
            assert sc.M_abs == pytest.approx(ri + 40.96)


GOOD = {"name": "x", "run": {"dt": 0.01, "run_in": 5.0}, "ce": {"Kc1": 90.0, "wc1": 6.0}}


@pytest.mark.parametrize(
    "patch, words",
    [
        ({"run": {"dt": -0.01}}, ["run.dt", "> 0"]),
        ({"run": {"dt": "fast"}}, ["run.dt", "number"]),
        ({"run": {"speed": 1.0}}, ["unknown key", "run.speed"]),
        ({"colour": "red"}, ["unknown key", "colour"]),
        ({"forcng": {"shift": 1.0}}, ["unknown key or table forcng", "tables: [run], [forcing]"]),
        ({"run": {"run_in": 100.0, "duration": 50.0}}, ["run_in", "not shorter"]),
        ({"ce": {"Kc1": 90.0, "wc1": 6.0, "Kc2": 30.0, "wc2": 0.2, "G": 0.0, "M": 40.0}}, ["ce.G", "> 0"]),
        ({"ce": {"Kc1": 90.0, "wc1": 6.0, "Kc2": 30.0, "wc2": 0.2, "G": -1.0, "M": 40.0}}, ["ce.G"]),
        ({"ce": {"Kc1": 90.0, "wc1": 6.0, "Kc2": 30.0}}, ["time-varying", "missing"]),
        ({"ce": {"Kc1": 90.0, "wc1": 6.0, "Kc2": 30.0, "wc2": 0.2, "G": 1.0, "M": 99.0}}, ["ce.M"]),
        ({"ce": {"Kc1": True, "wc1": 6.0}}, ["ce.Kc1", "number"]),
        ({"ce": {"wc1": 6.0}}, ["missing required key ce.Kc1"]),
    ],
)
def test_scenario_validation_names_file_key_reason(patch, words):
    data = {**GOOD, **{k: ({**GOOD.get(k, {}), **v} if isinstance(v, dict) else v) for k, v in patch.items()}}
    if "ce" in patch:
        data["ce"] = patch["ce"]
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(data, "bad.toml")
    msg = str(ei.value)
    assert msg.startswith("bad.toml: ")
    for w in words:
        assert w in msg


def test_scenario_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario(tmp_path / "missing.toml")
    p = tmp_path / "broken.toml"
    p.write_text("name = \n")
    with pytest.raises(ScenarioError, match="broken.toml: not valid TOML"):
        load_scenario(p)
    p.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ScenarioError, match="broken.toml: cannot read"):
        load_scenario(p)
