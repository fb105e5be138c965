"""The real airframe (JSBSim c172r) with damage / mode-switch events, in the loop."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hoid_fsim.pilot.population import population
from hoid_fsim.plant.airframe import AirframeEngine, AirframeSpec
from hoid_fsim.plant.jsbsim_ce import EngineError
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.scenario import ScenarioError, load_scenario, parse_scenario

SCENARIOS = ["c172-elevator-loss", "c172-aft-cg", "c172-sas-off"]


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_damage_scenarios_run_to_the_end_and_stay_stable(name):
    sc = load_scenario(name)
    assert sc.engine == "airframe" and sc.M_abs == pytest.approx(45.0)
    r = simulate([RunSpec(sc, population(0)[k], seed=1) for k in (0, 4)], engine="airframe")
    e, t = r["e"], r.t
    assert np.all(np.isfinite(e))
    rms_f = np.sqrt(sc.forcing.power)
    after = np.sqrt(np.mean(e[:, t > 50] ** 2, axis=1))
    assert np.all(after < rms_f), after  # still tracking after the event, not diverging
    assert np.all(np.abs(e[:, t > 50]).max(axis=1) < 6.0)


def test_events_are_applied_at_their_time():
    sc = load_scenario("c172-sas-off")
    eng = AirframeEngine(1, sc.dt, sc.airframe, sc.events)
    for _ in range(5000):
        eng.step(np.zeros(1))
    assert eng.applied == [(pytest.approx(45.0), "sas_off")] and not eng.sas
    eng.close()


def test_elevator_effectiveness_scales_the_response():
    spec = AirframeSpec()
    ys = []
    for eff in (1.0, 0.4):
        eng = AirframeEngine(1, 0.01, spec, ())
        eng.eff = eff
        for _ in range(100):
            eng.step(np.array([0.05]))
        ys.append(eng.y[0])
        eng.close()
    assert ys[0] > 0 and ys[1] / ys[0] == pytest.approx(0.4, rel=0.05)


def test_the_stick_sas_and_leveller_are_jsbsim_flight_control():
    """JSBSim's FCS, not Python, computes the elevator and roll commands: after a step, the
    aircraft's own command properties hold the task system's laws of the state it ran on, and
    an event changes only the properties it names."""
    import jsbsim

    from hoid_fsim.plant.airframe import derived_aircraft

    sc = load_scenario("c172-sas-off")
    sp = sc.airframe
    eng = AirframeEngine(1, sc.dt, sp, sc.events)
    fdm = eng.fdms[0]
    assert fdm.get_model_name() == "c172r-hoid"
    for _ in range(50):
        eng.step(np.array([0.3]))
        # the FCS runs after the frame's state propagation, on the state it leaves
        th, q, phi, p = (fdm[k] for k in ("attitude/theta-deg", "velocities/q-rad_sec", "attitude/phi-deg",
                                          "velocities/p-rad_sec"))  # fmt: skip
        sas = sp.sas_kq * q + sp.sas_ktheta * (th - eng.theta0[0])
        assert fdm["fcs/elevator-cmd-norm"] == pytest.approx(-sp.stick_gain * 0.3 + sas, abs=1e-12)
        assert fdm["fcs/roll-trim-cmd-norm"] == pytest.approx(-(sp.kphi * phi + sp.kp * p), abs=1e-12)
    eng.sas, eng.eff = False, 0.5
    eng.step(np.array([0.3]))
    assert fdm["fcs/elevator-cmd-norm"] == pytest.approx(-sp.stick_gain * 0.5 * 0.3, abs=1e-12)
    eng.close()
    # the derived aircraft is the stock file and one line
    stock = (Path(jsbsim.get_default_root_dir()) / "aircraft/c172r/c172r.xml").read_text()
    derived = (derived_aircraft("c172r") / "c172r-hoid/c172r-hoid.xml").read_text()
    assert derived.replace('<system file="hoid_pitch_task"/>\n    ', "", 1) == stock
    with pytest.raises(EngineError, match="JSBSim has no aircraft 'nosuch'"):
        derived_aircraft("nosuch")


def test_trim_failure_is_a_clear_error():
    with pytest.raises(EngineError, match="could not trim c172r at 5.0 kts"):
        AirframeEngine(1, 0.01, AirframeSpec(speed_kts=5.0), ())


@pytest.mark.parametrize(
    "patch, words",
    [
        ({"event": [{"t": 45.0, "kind": "wing_off"}]}, ["event[0].kind"]),
        ({"event": [{"t": 500.0, "kind": "sas_off"}]}, ["event[0].t", "inside the run"]),
        ({"event": [{"t": 45.0, "kind": "elevator_effectiveness", "value": 1.5}]}, ["event[0].value"]),
        ({"event": []}, ["at least one [[event]]"]),
        ({"airframe": {"model": "c172r", "wing": 1.0}}, ["unknown key airframe.wing"]),
        ({"run": {"engine": "native"}}, ["own engine"]),
        ({"airframe": {"model": "c172r", "pilot_adapt": "guess"}}, ["airframe.pilot_adapt"]),
        ({"airframe": {"model": "c172r", "cg_weight": -3.0}}, ["airframe.cg_weight"]),
    ],
)
def test_airframe_scenario_validation(patch, words):
    data = {"name": "x", "airframe": {"model": "c172r"}, "event": [{"t": 45.0, "kind": "sas_off"}]}
    data.update(patch)
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(data, "af.toml")
    for w in words:
        assert w in str(ei.value)


@pytest.mark.slow
def test_run_cli_reports_what_the_monitor_saw_around_the_event(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "run", "c172-elevator-loss", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    ar = s["estimates"]["around_M"]
    assert s["engine"] == "airframe" and s["M"] == pytest.approx(45.0)
    # the pilot doubles its gain after the elevator loss, and the estimate sees it
    assert ar["after"]["Ke_true"] / ar["before"]["Ke_true"] > 1.7
    assert ar["after"]["Ke"] / ar["before"]["Ke"] > 1.4
    # strict JSON: on the c172 a fit often has no continuous equivalent (Kedot, wnm, zeta_nm NaN),
    # e.g. LOOP's reference window for subject 3; those parameters are null, never a NaN token
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "run",
            "c172-elevator-loss",
            "--subject",
            "3",
            "--json",
            "--detect",
            "LOOP",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout, parse_constant=lambda c: pytest.fail(f"{c} in the summary"))
    assert None in s["detection_events"]["LOOP"][0]["before"].values()
    bad = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "run", "c172-sas-off", "--engine", "native"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "its own engine" in bad.stderr


@pytest.mark.parametrize("sas", [True, False])
def test_the_linear_model_predicts_the_jsbsim_airframe(sas):
    # a random stick held 0.25 s at a time, 30 s open loop: JSBSim against the linearisation
    from hoid_fsim.plant.airframe import linear_vehicle

    sc = load_scenario("c172-sas-off")
    v = linear_vehicle(sc.airframe, (1.0, sas, ()), sc.dt)
    eng = AirframeEngine(1, sc.dt, sc.airframe, ())
    eng.sas = sas
    N = 3000
    u = np.repeat(np.random.default_rng(0).standard_normal(N // 25) * 0.3, 25)
    y, yl, x = np.empty(N), np.empty(N), np.zeros(v.B.size)
    for i in range(N):
        y[i], yl[i] = eng.y[0], v.C @ x
        eng.step(u[i : i + 1])
        x = v.A @ x + v.B * u[i]
    eng.close()
    assert y.std() > 1.0  # the stick moved the aircraft by degrees
    assert np.std(y - yl) < 0.1 * y.std(), (np.std(y - yl), y.std())
    assert np.all(np.abs(v.poles()) < 1.0) or not sas  # the augmented aircraft is stable


def test_the_bound_of_an_airframe_scenario_names_its_events():
    from hoid_fsim.experiment.bound import scenario_bounds

    sub = population(301)[0]
    (b,) = scenario_bounds(load_scenario("c172-elevator-loss"), [sub])
    assert b.direction == "elevator 0.4" and b.rate == b.rate_equal > 0 and np.isfinite(b.delay)
    steady = scenario_bounds(load_scenario("c172-steady"), [sub])
    assert steady == []  # no change of the vehicle: nothing to bound


@pytest.mark.slow
def test_the_spectral_rate_of_an_airframe_event_agrees_with_its_jsbsim_flight():
    # the spectra come from JSBSim's linearisation; the measured rate from JSBSim itself flown
    # by the post-change pilot: they agree when the linear model and the formula both hold
    from hoid_fsim.experiment.bound import changes, information, information_mc

    sc = load_scenario("c172-elevator-loss")
    (ch,) = changes(sc, population(301)[0])
    spectral = information(ch.pre, ch.post, ch.after, sc.forcing, sc.dt)["rate"]
    measured = information_mc(
        ch.pre, ch.post, ch.after, sc.forcing, sc.dt, seconds=120.0, seed=4, engine=ch.engine
    )
    assert measured == pytest.approx(spectral, rel=0.15)


@pytest.mark.slow
def test_the_scenario_list_gives_each_scenarios_bound():
    p = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "scenarios", "--bound", "--json"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    rows = {r["name"]: r for r in map(json.loads, p.stdout.splitlines())}
    assert rows["c172-steady"]["bound"] is None and rows["ti1"]["bound_equal"] is None
    for name in ("c172-elevator-loss", "c172-sas-off", "tv12f-t5", "ce-switch-1h"):
        assert 0 < rows[name]["bound"] <= rows[name]["bound_equal"] < np.inf, rows[name]
    # the airframe keeps one remnant gain per flight: both figures are the same there
    assert rows["c172-sas-off"]["bound"] == rows["c172-sas-off"]["bound_equal"]


def test_on_the_relaxed_stability_airframe_the_pilot_needs_lead_when_the_sas_fails():
    # the crossover model's gains: pure gain on the attitude-command SAS, lead on direct law
    from hoid_fsim.sim.loop import pilot_changes

    sc = load_scenario("c172-rss-sas-off")
    for sub in population(0)[:3]:
        initial, ((t, _, after),) = pilot_changes(sub, sc)
        assert t == 45.0 and initial["Kedot"] == 0.0
        assert after["Kedot"] / after["Ke"] > 0.3 and after["Ke"] < 0.6 * initial["Ke"]
