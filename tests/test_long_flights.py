"""Flights with several changes: CE transitions in turn, airframe events that undo each other,
the simulated pilot adapting at each, and the ground truth of every change."""

from __future__ import annotations

import numpy as np
import pytest

from hoid_fsim.pilot.population import pick_subject
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.airframe import pilot_schedule
from hoid_fsim.task.expect import change_times
from hoid_fsim.task.forcing import sigmoid
from hoid_fsim.task.scenario import ScenarioError, load_scenario, parse_scenario, with_duration

SWITCH = {
    "name": "SWITCH-TEST",
    "run": {"dt": 0.01, "run_in": 5.0, "duration": 400.0, "engine": "native"},
    "ce": {
        "Kc1": 90.0,
        "wc1": 6.0,
        "transition": [
            {"M": 60.0, "Kc": 30.0, "wc": 0.2, "G": 100.0},
            {"M": 160.0, "Kc": 90.0, "wc": 6.0, "G": 0.5},
            {"M": 270.0, "Kc": 30.0, "wc": 0.2, "G": 100.0},
        ],
    },
}


def test_ce_follows_every_transition_and_one_transition_is_the_papers_sigmoid():
    sc = parse_scenario(SWITCH)
    assert sc.transitions_abs == [65.0, 165.0, 275.0] == change_times(sc)
    Kc, wc = sc.ce_at(np.array([30.0, 120.0, 230.0, 390.0]))
    np.testing.assert_allclose(Kc, [90.0, 30.0, 90.0, 30.0], atol=1e-6)
    np.testing.assert_allclose(wc, [6.0, 0.2, 6.0, 0.2], atol=1e-6)
    one = load_scenario("tv12f-t5")  # the single-transition keys: exactly Eq. (2)
    t = one.t
    assert np.array_equal(one.ce_at(t)[0], sigmoid(one.t_m(t), 90.0, 30.0, 100.0, one.ce.M))


@pytest.mark.parametrize(
    "change, words",
    [
        ({"Kc2": 30.0}, "not both"),
        (
            {
                "transition": [
                    {"M": 60.0, "Kc": 30.0, "wc": 0.2, "G": 1.0},
                    {"M": 50.0, "Kc": 9, "wc": 6, "G": 1},
                ]
            },
            "after the transition before it",
        ),  # fmt: skip
        ({"transition": [{"M": 500.0, "Kc": 30.0, "wc": 0.2, "G": 1.0}]}, "inside the flight"),
        ({"transition": [{"M": 60.0, "Kc": 30.0, "wc": 0.2}]}, "missing required key ce.transition[0].G"),
        ({"transition": [{"M": 60.0, "Kc": 30.0, "wc": 0.2, "G": 1.0, "x": 1}]}, "unknown key"),
        ({"transition": []}, "list of [[ce.transition]]"),
    ],
)
def test_bad_transitions_are_refused_naming_the_key(change, words):
    data = {**SWITCH, "ce": {**SWITCH["ce"], **change}}
    with pytest.raises(ScenarioError, match=None) as exc:
        parse_scenario(data, "x.toml")
    assert words in str(exc.value)


@pytest.mark.slow
def test_the_pilot_adapts_at_each_transition_on_its_own_lag_and_the_remnant_holds_in_both_ces():
    sc = parse_scenario(SWITCH)
    sub = pick_subject(1, 301)
    lr = simulate([RunSpec(sc, sub, seed=301)], engine="native")
    kd = lr["Kedot_true"][0]
    t = lr.t
    # truth: state 2 after the first and third change, state 1 after the second (its own lag;
    # the slow transition, G = 0.5, is followed at the pilot's own rate)
    med = lambda a, b: np.median(kd[(t > a) & (t < b)])  # noqa: E731
    r1, r2, r3, r4 = med(20, 60), med(120, 160), med(230, 270), med(330, 400)
    np.testing.assert_allclose([r1, r3], sub.Kedot1, rtol=0.15)  # H_c1, and back to it
    np.testing.assert_allclose([r2, r4], sub.Kedot2, rtol=0.15)
    lag = t[np.argmax(kd > 0.5 * (sub.Kedot1 + sub.Kedot2))] - 65.0
    assert sub.lag - 0.5 < lag < sub.lag + 3.0
    # the remnant share is the one asked for on each CE (both phases span several stretches)
    target = lr.remnant_target[0]
    phases = lr.extra["remnant_achieved_phases"][0]
    np.testing.assert_allclose(phases, [target, target], rtol=0.1)
    assert np.all(np.isfinite(lr["e"])) and np.abs(lr["e"]).max() < 20.0


def test_airframe_events_that_undo_each_other():
    sc = load_scenario("c172-sas-cycle-1h")
    assert len(change_times(sc)) == len(sc.events) > 30
    sched = pilot_schedule(sc.airframe, sc.events)
    assert [s["Kedot"] for _, s in sched[:4]] == [2.0, 1.0, 2.0, 1.0]
    el = load_scenario("c172-elevator-cycle-1h")  # 40 %, then 100 % again: both are changes
    assert change_times(el) == [ev.t for ev in el.events]
    assert [s["Ke"] for _, s in pilot_schedule(el.airframe, el.events)[:2]] == [2.0, 1.0]
    cg = load_scenario("c172-cg-cycle-1h")  # the way back states the pilot's gains itself
    assert [s["Kedot"] for _, s in pilot_schedule(cg.airframe, cg.events)[:3]] == [3.0, 1.0, 3.0]
    assert change_times(load_scenario("c172-steady")) == []


def test_a_short_sas_cycle_on_jsbsim_changes_the_pilot_twice():
    data = {
        "name": "SAS-TWICE",
        "run": {"dt": 0.01, "run_in": 5.0, "duration": 60.0},
        "airframe": {"sas_kq": 0.3, "sas_ktheta": 0.01, "pilot_Kedot": 2.0},
        "event": [{"t": 20.0, "kind": "sas_off"}, {"t": 40.0, "kind": "sas_on"}],
    }
    sc = parse_scenario(data)
    lr = simulate([RunSpec(sc, pick_subject(1, 301), seed=301)], engine="airframe")
    kd, t = lr["Kedot_true"][0], lr.t
    a, b, c = (np.median(kd[(t > x) & (t < x + 8)]) for x in (10.0, 30.0, 50.0))
    assert b == pytest.approx(2.0 * a, rel=0.15) and c == pytest.approx(a, rel=0.15)
    assert np.abs(lr["e"]).max() < 10.0


def test_a_flight_cut_or_stretched_keeps_its_changes_inside_and_the_forcing_repeats():
    sc = with_duration(load_scenario("ce-switch-1h"), 300.0)
    assert sc.n_samples == 30000 and change_times(sc) == [65.0, 172.01, 274.93]
    long = with_duration(load_scenario("ti1"), 600.0)
    t = long.t[:9000]
    np.testing.assert_allclose(long.forcing_at(t), long.forcing_at(t + 81.92), atol=1e-9)
    af = with_duration(load_scenario("c172-sas-cycle-1h"), 200.0)
    assert [ev.t for ev in af.events] == [60.0, 175.35]
    for bad in (4.0, float("nan")):
        with pytest.raises(ScenarioError, match="not longer than the run-in"):
            with_duration(sc, bad)
    with pytest.raises(ScenarioError, match="ends before the first"):
        with_duration(load_scenario("c172-sas-off"), 30.0)
