"""A detector registered by a user runs wherever a shipped one does, the benchmark's scoring
included: its per-sample form over every run (analysis.per_sample, flights.per_sample_flight)
gives what the batch form of a shipped detector gives for it."""

from __future__ import annotations

import numpy as np
import pytest
from busutil import gain_steps

from hoid_fsim.detect import registry
from hoid_fsim.experiment.analysis import per_sample, registered
from hoid_fsim.experiment.protocol import ExperimentData
from hoid_fsim.ident.estimator import BatchEstimator
from hoid_fsim.params import NK


def two_runs() -> ExperimentData:
    """Two streams whose gain is x3 from 40 s (and back at 80 s), identified by the paper's RLS."""
    (e0, u0), (e1, u1) = gain_steps(8000, seed=5), gain_steps(8000, seed=6)
    e, u = np.stack([e0, e1]), np.stack([u0, u1])
    est = BatchEstimator(2, nk=NK).run(e, u)
    meta = [dict(subject=k, scenario="steps", condition="TV12F", rep=0, run_in=0.0, tv=True) for k in (1, 2)]
    return ExperimentData([], meta, np.arange(8000) * 0.01, est, {}, {"e": e, "u": u}, np.ones(2), 40.0, 0.01)


def _again(shipped: str, name: str):
    """The shipped detector ``shipped`` registered again as a user's ``name``, with no batch
    form; taken back out after the test."""
    from hoid_fsim.detect import names

    spec = registry.DetectorSpec(
        name, lambda dt, t0=0.0, keep=True: registry.make_detector(shipped, dt, t0=t0, keep=keep)
    )
    registry.register(spec)
    yield name
    registry.EXTRA.pop(name)
    names.REGISTERED.remove(name)
    registry.TUNED_ON.pop(name)


@pytest.fixture
def own_cusum():
    yield from _again("CUSUM", "MY-CUSUM")


@pytest.fixture
def own_loop_w():
    yield from _again("LOOP-W", "MY-LOOP-W")


def test_a_registered_detector_is_scored_per_run_like_the_batch_form(own_cusum):
    d = two_runs()
    t_d, t_alarm = registered(d, own_cusum)  # per sample: the user's detector has no batch form
    b_d, b_alarm = registered(d, "CUSUM")  # the shipped batch form of the same detector
    assert np.isfinite(b_alarm).all() and (b_alarm > 40.0).all()  # the step was found
    np.testing.assert_allclose(t_d, b_d, atol=1e-9)
    np.testing.assert_allclose(t_alarm, b_alarm, atol=1e-9)
    # and the shipped one, run per sample, agrees with its batch form too
    np.testing.assert_allclose(per_sample(d, "CUSUM")[1], b_alarm, atol=1e-9)


def test_an_unknown_detector_is_refused_by_name():
    with pytest.raises(ValueError, match="NOPE"):
        registered(two_runs(), "NOPE")


def test_a_registered_detector_is_scored_over_whole_flights_like_the_batch_form(own_loop_w):
    from hoid_fsim.experiment.flights import Flight, detector_events, score

    (e0, u0), (e1, u1) = gain_steps(12000, seed=5), gain_steps(12000, seed=6)
    fl = Flight(
        "switching", np.stack([e0, e1]), np.stack([u0, u1]), 0.01, np.array([40.0, 80.0]),
        np.array([True, True]), [], np.ones(2),
    )  # fmt: skip
    mine, shipped = detector_events(own_loop_w, fl), detector_events("LOOP-W", fl)
    assert all(len(p) >= 2 for p in shipped)  # both changes of both streams
    np.testing.assert_allclose(np.array(mine, float), np.array(shipped, float), atol=1e-9)
    assert score(fl, mine).hit == score(fl, shipped).hit


def test_the_shipped_specs_are_the_names_the_command_line_offers():
    """names.NAMES is a literal (the CLI reads it without importing numba); it must list the
    shipped specs, in their order, and each spec must build its detector."""
    from hoid_fsim.detect.names import NAMES

    assert NAMES == tuple(s.name for s in registry.SHIPPED)
    assert set(registry.TUNED_ON) >= set(NAMES)
    for s in registry.SHIPPED:
        if s.band is not None and s.band[0] == "TICA":
            continue  # needs reference runs
        assert registry.make_detector(s.name).name == s.name


def test_the_benchmark_takes_a_registered_detector_and_refuses_its_tuning_seeds():
    """run_benchmark accepts a user's detector by name and refuses, before any work, the seeds
    its Tuning names (as for a shipped one)."""
    from hoid_fsim.experiment.benchmark import LeakError, run_benchmark

    spec = registry.DetectorSpec(
        "MY-TUNED",
        lambda dt, t0=0.0, keep=True: registry.make_detector("CUSUM", dt, t0=t0, keep=keep),
        registry.Tuning("a user's tuning run", "paper", (777,)),
    )
    registry.register(spec)
    try:
        with pytest.raises(LeakError, match="seed 777 tuned MY-TUNED"):
            run_benchmark(("paper",), (777,), ("MY-TUNED",))
        with pytest.raises(ValueError, match="unknown detector 'NOT-REGISTERED'"):
            run_benchmark(("paper",), (778,), ("NOT-REGISTERED",))
    finally:
        from hoid_fsim.detect import names

        registry.EXTRA.pop(spec.name)
        names.REGISTERED.remove(spec.name)
        registry.TUNED_ON.pop(spec.name)


def test_a_spec_without_a_factory_is_refused_when_registered():
    with pytest.raises(ValueError, match="needs a factory"):
        registry.register(registry.DetectorSpec("NO-FACTORY"))
    assert "NO-FACTORY" not in registry.EXTRA
