"""Population variants: deterministic per seed, exact without remnant and wander, bounded loops,
the new mechanisms doing what they say; the benchmark's leakage guard."""

import json
import subprocess
import sys

import numpy as np
import pytest

from hoid_fsim.experiment.benchmark import LeakError, check_seeds
from hoid_fsim.ident.estimator import BatchEstimator
from hoid_fsim.pilot.model import PilotTruth, SimulatedPilot
from hoid_fsim.pilot.names import CALIBRATION_SEEDS, VARIANT_NAMES
from hoid_fsim.pilot.population import VARIANTS, population
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.scenario import load_scenario


def test_every_variant_is_registered_and_clean_is_the_first_population():
    assert tuple(VARIANTS) == VARIANT_NAMES
    clean = population(3, variant="clean")
    assert all(s.variant == "clean" and s.lapse_rate == 0 and s.tau_wander == 0 for s in clean)
    assert all(s.variant == "paper" and s.lapse_rate > 0 for s in population(3, variant="paper"))


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANT_NAMES)
def test_variants_are_deterministic_per_seed(variant):
    assert population(5, variant=variant) == population(5, variant=variant)
    assert population(5, variant=variant) != population(6, variant=variant)
    sc = load_scenario("tv12f-t5")
    sub = population(5, variant=variant)[2]
    a, b = (simulate([RunSpec(sc, sub, seed=9, rep=1)]) for _ in range(2))
    for k in ("e", "u", "Ke_true", "Kedot_true", "wnm_true", "tau_true"):
        assert np.array_equal(a[k], b[k]), k
    c = simulate([RunSpec(sc, sub, seed=9, rep=2)])
    assert not np.array_equal(a["u"], c["u"])


@pytest.mark.parametrize("variant", ("paper", "observation-remnant"))
def test_no_remnant_and_no_wander_still_identifies_exactly(variant):
    sub = population(0, variant=variant)[0]
    # Subject.tau is 1-sample-less than the ARX nk (ZOH convention): nk = d + 1
    nk = int(round(sub.tau / 0.01)) + 1
    r = simulate([RunSpec(load_scenario("ti1"), sub, seed=1, remnant=0.0, drift=False)])
    est = BatchEstimator(1, nk=nk).run(r["e"], r["u"])
    last = slice(-500, None)
    for p, truth in (("Ke", sub.Ke1), ("Kedot", sub.Kedot1), ("wnm", sub.wnm), ("zeta_nm", sub.zeta_nm)):
        assert np.allclose(est[p][0, last], truth, rtol=1e-6), p


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANT_NAMES)
def test_every_run_of_the_suite_stays_bounded(variant):
    """One of each condition for all eight subjects of a benchmark seed: no loop is lost."""
    specs = [
        RunSpec(load_scenario(n), s, seed=301, rep=0)
        for s in population(301, variant=variant)
        for n in ("ti1", "ti2", "tv12s-t5", "tv12f-t5")
    ]
    r = simulate(specs)
    assert np.isfinite(r["e"]).all()
    assert np.abs(r["e"]).max() < 30.0, np.abs(r["e"]).max()


def test_observation_remnant_is_a_share_of_the_error_variance():
    sub = population(2, variant="observation-remnant")[1]
    r = simulate([RunSpec(load_scenario("ti1"), sub, seed=4)])
    assert r.truth.observe is not None and r.truth.observe[0]
    w = r.window(0)
    assert r["n"][0, w].var() / r["e"][0, w].var() == pytest.approx(sub.remnant, rel=1e-9)
    assert r.remnant_achieved[0] == pytest.approx(sub.remnant, rel=1e-9)


def test_the_delay_may_change_within_a_run():
    N = 300
    tau = np.full((2, N), 0.10)
    tau[:, 150:] = 0.20  # 10 -> 20 samples at sample 150, for both pilots
    one = np.ones((2, N))
    truth = PilotTruth(
        one * 1.0,
        one * 0.0,
        one * 50.0,
        one * 0.7,
        tau=tau,
        dt=0.01,
        remnant_unit=np.zeros((2, N)),
        Kn=np.zeros(2),
    )
    p = SimulatedPilot(truth, remnant=False)
    e = np.zeros((2, N))
    e[0, 100] = 1.0  # pilot 0 sees an impulse before the delay grows, pilot 1 after
    e[1, 200] = 1.0
    u = np.array([p.act(i, e[:, i]) for i in range(N)]).T
    first = np.argmax(np.abs(u) > 0, axis=1)
    assert first.tolist() == [100 + 10 + 1, 200 + 20 + 1]


def test_lapses_and_wander_are_in_the_ground_truth():
    sub = population(1, variant="high-wander")[0]
    r = simulate([RunSpec(load_scenario("ti1"), sub, seed=2)])
    ke = r["Ke_true"][0]
    assert ke.std() / ke.mean() > 0.1  # wanders a lot more than the clean 3-7 %
    assert np.unique(r["wnm_true"][0]).size > 100
    assert r["tau_true"][0].min() >= 0.1


def test_benchmark_refuses_tuning_and_calibration_seeds():
    with pytest.raises(LeakError, match="seed 0 tuned PCUSUM"):
        check_seeds([301, 0], ["PCUSUM", "MA-Kedot"])
    with pytest.raises(LeakError, match="paper population variant"):
        check_seeds([CALIBRATION_SEEDS[0]], ["MA-Kedot"])
    assert check_seeds([301, 302], ["PCUSUM", "CUSUM", "MA-Kedot"]) == {}
    assert 0 in check_seeds([0], ["CUSUM"], allow=True)


@pytest.mark.slow
def test_benchmark_cli_writes_its_files_and_flags_tuned_seeds(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "hoid_fsim.cli",
        "benchmark",
        "--variants",
        "clean",
        "--detect",
        "CUSUM,MA-Kedot",
        "--jobs",
        "1",
        "--no-flights",
    ]
    p = subprocess.run(cmd + ["--seeds", "0"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "refusing to score on tuning seeds" in p.stderr, p.stderr
    p = subprocess.run(
        cmd + ["--seeds", "0", "--allow-tuned-seeds", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    assert "WARNING: scored on seeds that tuned" in p.stdout
    js = json.loads((tmp_path / "benchmark.json").read_text())["per_run"]
    assert js["tuned_seeds_scored"] == {"0": [js["tuned_seeds_scored"]["0"][0]]}
    s = js["table"]["CUSUM"]["clean"]
    assert s["runs"] == 192 and s["TP"] + s["FP"] + s["FN"] + s["TN"] == 192
    assert s["ti_runs"] == 48 and s["fp_before"] + s["fp_after"] <= s["FP"] - s["ti_false_alarms"]
    assert "WARNING" in (tmp_path / "benchmark.md").read_text()
    assert (tmp_path / "benchmark.png").stat().st_size > 10_000


def test_the_sweep_points_vary_one_mechanism_and_stay_in_control():
    from hoid_fsim.pilot.names import SWEEP_NAMES, SWEEP_TRAIN_NAMES
    from hoid_fsim.pilot.population import SWEEP, get_variant

    assert tuple(SWEEP) == SWEEP_NAMES + SWEEP_TRAIN_NAMES and not set(SWEEP) & set(VARIANTS)
    none, ind = population(301, variant="sweep-none"), population(301, variant="sweep-ind-20-T10")
    assert all(s.drift == 0 and s.common_wander == 0 and s.lapse_rate == 0 and s.Ke_wander == 0 for s in none)
    assert all(s.drift == 0.2 and s.drift_T == 10.0 and s.common_wander == 0 for s in ind)
    assert [s.Ke1 for s in none] == [s.Ke1 for s in ind]  # the same pilots, only the wander differs
    with pytest.raises(ValueError, match="or a sweep point"):
        get_variant("sweep-nope")


def test_a_second_order_remnant_has_unit_variance_and_a_smoother_spectrum():
    from hoid_fsim.pilot.population import ou, remnant_unit

    r1 = ou(np.random.default_rng(0), 200_000, 0.01, 0.3)
    r2 = remnant_unit(r1, 0.01, 0.3, 2)
    assert r2.var() == pytest.approx(1.0, rel=0.05)
    lag = 30  # 0.3 s: the second-order noise is more correlated there
    c1, c2 = (np.corrcoef(x[:-lag], x[lag:])[0, 1] for x in (r1, r2))
    assert c2 > c1 > 0
    assert remnant_unit(r1, 0.01, 0.3, 1) is r1


@pytest.mark.slow
def test_a_constant_remnant_level_does_not_follow_the_adaptation():
    from hoid_fsim.experiment.flights import switching_scenario

    sc = switching_scenario(11)
    sub_c = population(11, variant="sweep-level-constant")[0]
    sub_p = population(11, variant="sweep-ind-10-T5")[0]
    r = simulate([RunSpec(sc, sub_c, seed=11), RunSpec(sc, sub_p, seed=11)])
    kn = r.truth.Kn
    assert np.ptp(kn[0]) == 0.0  # one level in both CEs
    assert kn[1].max() > 1.2 * kn[1].min()  # the phase rule: a larger level in H_c2
    # in H_c1 both give the share asked for (the constant one in closed form, within sampling)
    assert kn[0, 2000] == pytest.approx(kn[1, 2000], rel=0.15)


@pytest.mark.parametrize("variant", ["paper", "sweep-rem-tau04-o2", "observation-remnant", "high-wander"])
def test_a_flights_truth_a_chunk_at_a_time_is_the_whole_flights(variant):
    """A long flight makes its pilot's truth a chunk at a time: every random stream replayed
    from its saved state and every filter carried on, so the chunks hold exactly the whole
    flight's values (drifts, wanders, lapses, the delay, a second-order remnant)."""
    from hoid_fsim.sim.loop import TruthChunks
    from hoid_fsim.task.scenario import load_scenario, with_duration

    sc = with_duration(load_scenario("ce-switch-1h"), 300.0)  # three changes
    specs = [RunSpec(sc, s, seed=5) for s in population(5, variant=variant)[:3]]
    N = sc.n_samples
    whole = next(iter(TruthChunks(specs, N, sc.dt, [(0, N)])))[2]
    bounds = [(0, 777), (777, 1000), (1000, 20_000), (20_000, N)]  # uneven, one shorter than a delay
    parts = [tr for _, _, tr in TruthChunks(specs, N, sc.dt, bounds)]
    for k in ("Ke", "Kedot", "wnm", "zeta_nm", "remnant_unit"):
        np.testing.assert_array_equal(
            np.concatenate([getattr(p, k) for p in parts], axis=1), getattr(whole, k), k
        )
    tau = [np.broadcast_to(p.tau if p.tau.ndim == 2 else p.tau[:, None], p.Ke.shape) for p in parts]
    np.testing.assert_array_equal(np.concatenate(tau, axis=1), whole.tau_trace(N))


def test_a_pilot_flown_a_chunk_at_a_time_flies_as_one_flown_whole(monkeypatch):
    """The loop and the bus pilot node (:class:`PilotCursor`) feed the pilot its truth a chunk
    at a time, its state (delay line, neuromuscular state) carried on: with chunks of 1000
    samples the stick is the one-chunk flight's, bit for bit, and so is the remnant gain."""
    from hoid_fsim.plant.native import NativeCE
    from hoid_fsim.sim import loop as simloop

    sc = load_scenario("tv12f-t5")
    spec = RunSpec(sc, population(4)[2], seed=4)
    one = simulate([spec])
    monkeypatch.setattr(simloop, "CHUNK", 1000)
    chunked = simulate([spec])
    np.testing.assert_array_equal(chunked["u"], one["u"])
    np.testing.assert_array_equal(chunked.truth.Kn, one.truth.Kn)
    prep = simloop.prepare([spec])
    cursor, ce = simloop.PilotCursor(prep), NativeCE(1, sc.dt)
    u = np.empty(prep.N)
    for ch in prep.chunks():
        for i in range(ch.a, ch.b):
            u[i] = cursor.act(i, ch.f[:, i - ch.a] - ce.y)[0]
            ce.step(u[i : i + 1], ch.Kc[:, i - ch.a], ch.wc[:, i - ch.a])
    np.testing.assert_array_equal(u, one["u"][0])
    assert cursor.truth_at(prep.N - 1)["Ke"] == one.truth.Ke[0, -1]
