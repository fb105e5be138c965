"""Real JSBSim in the loop: the CE airframe against the native exact-ZOH engine."""

import os
import subprocess
import sys

import numpy as np
import pytest

from hoid_fsim.pilot.population import population
from hoid_fsim.plant.jsbsim_ce import EngineError, JSBSimCE, new_fdm
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.scenario import ce_scenario_names, load_scenario


@pytest.mark.slow
@pytest.mark.parametrize("name", ce_scenario_names())
def test_jsbsim_and_native_agree_sample_by_sample(name):
    sc = load_scenario(name)
    specs = [RunSpec(sc, s, seed=11) for s in population(0)[:2]]
    a = simulate(specs, engine="native")
    b = simulate(specs, engine="jsbsim")
    for key in ("e", "u", "y"):
        rms = np.sqrt(np.mean(a[key] ** 2))
        assert np.max(np.abs(a[key] - b[key])) / rms < 1e-9, key


def test_jsbsim_ce_step_response():
    ce = JSBSimCE(1, 0.01)
    y = []
    for _ in range(300):
        ce.step([0.5], [30.0], [0.2])
        y.append(ce.y[0])
    t = np.arange(1, 301) * 0.01
    ref = 30 * 0.5 * (t / 0.2 + np.expm1(-0.2 * t) / 0.04)
    assert np.allclose(y, ref, rtol=1e-10)
    ce.close()


def test_missing_and_broken_aircraft_give_clear_errors(tmp_path):
    with pytest.raises(EngineError, match="aircraft file not found"):
        new_fdm("nothere", 0.01, tmp_path)
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "broken.xml").write_text("<fdm_config name='broken'><metrics>")
    with pytest.raises(EngineError, match="could not load aircraft 'broken'"):
        new_fdm("broken", 0.01, tmp_path)


@pytest.mark.slow
def test_jsbsim_run_is_silent_and_leaves_no_files(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "run", "ti1", "--engine", "jsbsim", "--json", "--no-monitor"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().startswith("{") and p.stdout.count("\n") == 1  # only the JSON line
    assert list(tmp_path.iterdir()) == []
