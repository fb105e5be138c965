"""Messages and the monitor's per-station core, without the network: every kind of bad input is
rejected or handled, counted, and never reaches (or corrupts) the estimator."""

import json
import math

import numpy as np
import pytest
from busutil import gain_steps
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hoid_fsim.bus import keys
from hoid_fsim.bus.schema import MessageError, decode, encode, make
from hoid_fsim.monitoring.station import StationMonitor
from hoid_fsim.monitoring.stream import Monitor, monitor_factory
from hoid_fsim.pilot.population import population
from hoid_fsim.sim.loop import RunSpec, simulate
from hoid_fsim.task.scenario import load_scenario


def loop_msg(seq, e, u, run="r1", t=None, **kw):
    return encode(make("hoid.loop", seq, run, t=seq * 0.01 if t is None else t, e=e, u=u, **kw))


def new_station(**kw):
    return StationMonitor("s1", monitor_factory(28, detectors=["CUSUM", "MA-Kedot"]), **kw)


@pytest.fixture(scope="module")
def stream():
    sc = load_scenario("tv12f-t5")
    lr = simulate([RunSpec(sc, population(0)[0], seed=3)], engine="native")
    return lr["e"][0], lr["u"][0]


def test_roundtrip_and_strict_json():
    m = make(
        "hoid.estimate",
        3,
        "r",
        sample=3,
        t=0.03,
        status="WARMUP",
        Ke=float("nan"),
        Kedot=np.float64(0.1),
        wnm=None,
        zeta_nm=math.inf,
        tau=0.27,
    )
    b = encode(m)
    assert b"NaN" not in b and b"Infinity" not in b  # strict JSON for any client
    d = decode(b, "hoid.estimate")
    assert d["Ke"] is None and d["zeta_nm"] is None and d["Kedot"] == 0.1 and d["seq"] == 3


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"\xff\xfe", "malformed"),
        (b"{not json", "malformed"),
        (b"[1, 2]", "malformed"),
        (
            b'{"schema": "hoid.alert", "version": 1, "seq": 0, "stamp": 1, "kind": "x", "severity": "info", "text": ""}',  # noqa: E501 (one table row / message)
            "schema",
        ),
        (b'{"schema": "nope", "version": 1}', "schema"),
        (b'{"schema": "hoid.loop", "version": 2, "seq": 0, "stamp": 1, "t": 0, "e": 0, "u": 0}', "version"),
        (b'{"schema": "hoid.loop", "version": 1, "seq": -1, "stamp": 1, "t": 0, "e": 0, "u": 0}', "field"),
        (b'{"schema": "hoid.loop", "version": 1, "seq": 0, "stamp": 1, "t": 0, "e": "1", "u": 0}', "field"),
        (b'{"schema": "hoid.loop", "version": 1, "seq": 0, "stamp": 1, "t": 0, "u": 0}', "field"),
        (
            b'{"schema": "hoid.loop", "version": 1, "seq": 0, "stamp": 1, "t": 0, "e": NaN, "u": 0}',
            "nonfinite",
        ),
        (
            b'{"schema": "hoid.loop", "version": 1, "seq": 0, "stamp": 1, "t": 0, "e": null, "u": 0}',
            "nonfinite",
        ),
        (
            b'{"schema": "hoid.loop", "version": 1, "seq": 0, "stamp": 1, "t": 0, "e": 1, "u": -Infinity}',
            "nonfinite",
        ),
        (b"[" * 100000, "malformed"),
        (
            b'{"schema": "hoid.loop", "version": 1, "seq": 0, "stamp": 1, "t": 0, "e": 1'
            + b"0" * 400
            + b', "u": 0}',
            "nonfinite",
        ),
        (b'{"schema": "hoid.loop", "version": 1, "seq": 0, "stamp": 1e999, "t": 0, "e": 1, "u": 0}', "field"),
        (b'{"schema": "hoid.loop", "version": 1, "seq": 0, "stamp": 1, "t": 0, "e": true, "u": 0}', "field"),
    ],
)
def test_decode_reasons(payload, reason):
    with pytest.raises(MessageError) as ei:
        decode(payload, "hoid.loop")
    assert ei.value.reason == reason


def test_keys():
    assert keys.key("s1", "loop") == "hoid/s1/loop"
    assert keys.split("hoid/s1/monitor/status") == ("s1", "monitor/status")
    for bad in ("", "a/b", "a*", "x" * 65):
        with pytest.raises(ValueError):
            keys.check_station(bad)
    with pytest.raises(ValueError):
        keys.split("other/s1/loop")


def test_clean_stream_matches_the_in_process_monitor(stream):
    e, u = stream
    ref = Monitor(nk=28, dt=0.01, detectors=["CUSUM", "MA-Kedot"])
    for a, b in zip(e, u):
        ref.update(a, b)
    st = new_station()
    for i, (a, b) in enumerate(zip(e, u)):
        st.on_loop(loop_msg(i, float(a), float(b)), now=i * 0.01)
    assert st.accepted == e.size and sum(st.rejected.values()) == 0
    np.testing.assert_array_equal(st.monitor.traces()["Kedot"], ref.traces()["Kedot"])
    assert [d.t_alarm for d in st.monitor.detectors] == [d.t_alarm for d in ref.detectors]


GARBAGE = st.one_of(
    st.binary(max_size=64),
    st.text(max_size=64).map(str.encode),
    st.dictionaries(
        st.text(max_size=8), st.one_of(st.integers(), st.floats(), st.text(max_size=5), st.none()), max_size=6
    ).map(lambda d: json.dumps(d).encode()),
    st.builds(
        lambda v: json.dumps(
            {"schema": "hoid.loop", "version": v, "seq": 5, "stamp": 1.0, "t": 0.0, "e": 0.0, "u": 0.0}
        ).encode(),
        st.integers().filter(lambda v: v != 1),
    ),
    # a valid envelope with one field of a wrong type (a list is wrong for every field)
    st.builds(
        lambda f, v: json.dumps(
            {"schema": "hoid.loop", "version": 1, "seq": 5, "stamp": 1.0, "t": 0.0, "e": 0.0, "u": 0.0, f: v}
        ).encode(),
        st.sampled_from(["e", "u", "t", "seq", "stamp", "run", "button", "truth", "ft"]),
        st.lists(st.integers(), max_size=2),
    ),
    st.builds(
        lambda f: json.dumps(
            {
                "schema": "hoid.loop",
                "version": 1,
                "seq": 5,
                "stamp": 1.0,
                "t": 0.0,
                "e": 0.0,
                "u": 0.0,
                f: "x",
            }
        ).encode(),
        st.sampled_from(["e", "u", "t", "seq", "stamp", "button"]),
    ),
    # numbers no float can hold (a naive reader would crash converting them)
    st.builds(
        lambda f, k: json.dumps(
            {
                "schema": "hoid.loop",
                "version": 1,
                "seq": 5,
                "stamp": 1.0,
                "t": 0.0,
                "e": 0.0,
                "u": 0.0,
                f: 10**k,
            }
        ).encode(),
        st.sampled_from(["e", "u", "t", "stamp"]),
        st.integers(309, 2000),
    ),
)


@settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@pytest.mark.slow
@given(garbage=st.lists(st.tuples(st.integers(0, 3000), GARBAGE), min_size=50, max_size=200))
def test_garbage_never_reaches_the_estimator(stream, garbage):
    """Thousands of generated bad messages interleaved with a clean stream: the estimates are
    those of the clean stream alone, every bad message is counted."""
    e, u = stream
    n = 3000
    clean = new_station()
    for i in range(n):
        clean.on_loop(loop_msg(i, float(e[i]), float(u[i])), now=0.0)
    st_ = new_station()
    by_pos: dict[int, list] = {}
    for pos, g in garbage:
        by_pos.setdefault(pos, []).append(g)
    n_bad = 0
    for i in range(n):
        for g in by_pos.get(i, []):
            before = st_.accepted
            st_.on_loop(g, now=0.0)
            n_bad += 1
            assert st_.accepted == before
        st_.on_loop(loop_msg(i, float(e[i]), float(u[i])), now=0.0)
    assert st_.received == n + n_bad
    assert st_.accepted == n and st_.runs == 1
    assert sum(st_.rejected.values()) == n_bad  # each one counted under exactly one reason
    for k in ("Ke", "Kedot", "wnm", "zeta_nm"):
        np.testing.assert_array_equal(st_.monitor.traces()[k], clean.monitor.traces()[k])


def test_sequence_faults_are_counted_and_bridged(stream):
    e, u = stream
    st_ = new_station()
    order = list(range(0, 1000)) + [999, 500] + list(range(1000, 1200)) + list(range(1230, 3000))
    nan_at = {1500, 1501}
    for i in order:
        a = float("nan") if i in nan_at else float(e[i])
        st_.on_loop(loop_msg(i, a, float(u[i])), now=0.0)
    assert st_.rejected["duplicate"] == 1  # 999 again
    assert st_.rejected["out_of_order"] == 1  # 500 long after
    assert st_.rejected["nonfinite"] == 2
    assert st_.missing == 30 and st_.gaps == 1
    m = st_.monitor
    assert m.i == 3000  # the detectors' clock stayed on the stream's
    assert np.all(np.isfinite(m.est.theta)) and np.all(np.isfinite(m.est.P))
    tr = m.traces()
    assert np.all(tr["status"][1200:1230] != 0)  # the gap: no estimate
    assert np.any(tr["status"][1240:1500] == 0) and np.any(tr["status"][1600:] == 0)  # recovered


def test_long_gap_restarts_and_new_run_resets(stream):
    e, u = stream
    st_ = new_station(max_gap=100)
    for i in range(500):
        st_.on_loop(loop_msg(i, float(e[i]), float(u[i])), now=0.0)
    st_.on_loop(loop_msg(10_000_000, float(e[500]), float(u[500]), t=5.0), now=0.0)
    assert st_.restarts == 1 and st_.monitor.i == 1
    st_.on_loop(loop_msg(0, float(e[0]), float(u[0]), run="r2"), now=0.0)
    assert st_.runs == 2 and st_.monitor.i == 1 and st_.missing == 10_000_000 - 500


def test_stream_lost_and_resumed(stream):
    e, u = stream
    st_ = new_station(timeout=1.0)
    for i in range(10):
        st_.on_loop(loop_msg(i, float(e[i]), float(u[i])), now=100.0 + i * 0.01)
    assert st_.watchdog(100.5) == []
    out = st_.watchdog(101.2)
    assert [a["kind"] for _, a in out] == ["stream_lost"]
    assert st_.watchdog(105.0) == []  # once
    out = st_.on_loop(loop_msg(10, float(e[10]), float(u[10])), now=106.0)
    assert [a["kind"] for t, a in out if t == "alert"] == ["stream_resumed"]
    st_.on_event({"kind": "end", "run": "r1"})
    assert st_.watchdog(200.0) == []  # a finished run is not a lost stream


def test_the_start_event_gives_the_iv_estimator_its_forcing_frequencies():
    from hoid_fsim.ident.iv import paper_frequencies

    st = StationMonitor("s1", monitor_factory(28, detectors=[], estimator="iv"))
    st.on_event({"kind": "start", "run": "r1", "t": 0.0, "forcing_w": [0.5, 1.5, 4.0]})
    np.testing.assert_array_equal(st.monitor.est.batch.w, [0.5, 1.5, 4.0])
    assert st.monitor.estimator == "iv"
    for bad in ([0.5, -1.0], "fast", [True], None):  # not usable: the IV has no instruments, so the RLS
        st.on_event({"kind": "start", "run": f"r{bad!r}", "t": 0.0, "forcing_w": bad})
        assert st.monitor.estimator == "rls" and not hasattr(st.monitor.est.batch, "w")
    # an IV that may assume the paper's forcing function (needs_freqs False) takes its frequencies
    paper = StationMonitor("s1", monitor_factory(28, detectors=[], estimator="iv").with_(needs_freqs=False))
    paper.on_event({"kind": "start", "run": "r2", "t": 0.0})
    np.testing.assert_array_equal(paper.monitor.est.batch.w, paper_frequencies())


def test_a_run_is_watched_at_the_sample_time_its_start_event_announces():
    from hoid_fsim.monitoring.station import StationBank

    st = StationMonitor("s1", monitor_factory(detectors=["LOOP"]))
    assert st.on_event({"kind": "start", "run": "r60", "t": 0.0, "dt": 1 / 60}) == []
    m = st.monitor
    assert m.dt == 1 / 60 and m.nk == 17  # the paper's 0.27 s delay at 60 Hz
    assert m.detectors[0].B == 60  # LOOP's 1 s blocks
    for i in range(3):
        st.on_loop(loop_msg(i, 0.1 * i, 0.2, run="r60", t=i / 60), now=i / 60)
    st.on_loop(loop_msg(2000, 0.1, 0.2, run="r60", t=2000 / 60), now=1.0)  # a gap too long to bridge
    assert st.restarts == 1 and st.monitor is not m and st.monitor.dt == 1 / 60  # restarted at 60 Hz
    for bad in (None, "fast", True, 0.0, -0.01, 5.0):  # not usable: the monitor's own --dt
        st.on_event({"kind": "start", "run": f"r{bad!r}", "t": 0.0, "dt": bad})
        assert st.monitor.dt == 0.01 and st.monitor.nk == 28
    bank = StationBank(monitor_factory(detectors=["CUSUM"], keep=False))
    b = bank.station("s2")  # the batched monitor takes every station at its own --dt, and says so
    out = b.on_event({"kind": "start", "run": "r60", "t": 0.0, "dt": 1 / 60})
    assert [(t, f["kind"], f["severity"]) for t, f in out] == [("alert", "stream_rate", "warning")]
    assert "60 Hz" in out[0][1]["text"] and "100 Hz" in out[0][1]["text"]
    assert b.on_event({"kind": "start", "run": "r100", "t": 0.0, "dt": 0.01}) == []


def test_a_re_arming_detector_alerts_every_change_raised_then_settled():
    """GLR re-arms: each of its detections is an adaptation alert with its own id, raised with
    the parameters before and settled 10 s later with the parameters after; a latching detector
    still alerts once. The status lists the flight's alerts in their latest state."""
    st = StationMonitor("s1", monitor_factory(28, detectors=["GLR", "CUSUM"]))
    e, u = gain_steps()  # the gain x3 at 40 s, back at 80 s
    n = e.size
    alerts = []
    for i in range(n):
        alerts += [f for topic, f in st.on_loop(loop_msg(i, float(e[i]), float(u[i])), now=i * 0.01)
                   if topic == "alert" and f["kind"] == "adaptation"]  # fmt: skip
    glr = [a for a in alerts if a["detector"] == "GLR" and a["state"] == "raised"]
    assert len(glr) >= 2, [a["text"] for a in alerts]
    assert [a["id"] for a in glr] == [f"r1:GLR:{k}" for k in range(1, len(glr) + 1)]
    assert "(#2)" in glr[1]["text"]
    settled = {a["id"]: a for a in alerts if a["state"] == "settled"}
    assert all(a["id"] in settled for a in glr if a["t"] < n * 0.01 - 10.0)
    for a in glr:
        if a["id"] not in settled:  # raised in the run's last 10 s: stays raised
            assert a["t"] >= n * 0.01 - 10.0
            continue
        s = settled[a["id"]]  # every raised alert settles once, 10 s after it was raised
        assert s["t_settled"] == pytest.approx(a["t"] + 10.0, abs=0.011) and s["severity"] == "info"
    # the first change (gain x3 at 40 s): the estimates' DC gain before and after it, as medians
    first = settled[glr[0]["id"]]
    assert first["after"]["Ke"] / first["before"]["Ke"] == pytest.approx(3.0, rel=0.1)
    assert len([a for a in alerts if a["detector"] == "CUSUM" and a["state"] == "raised"]) <= 1
    listed = st.status()["adaptations"]
    assert [a["id"] for a in listed] == [a["id"] for a in alerts if a["state"] == "raised"]
    assert all(a["state"] == "settled" for a in listed if a["t"] < n * 0.01 - 10.0)
    msg = make("hoid.alert", 0, run="r1", **settled[glr[0]["id"]])
    assert decode(encode(msg), "hoid.alert")["version"] == 2  # the v2 schema holds it


def test_alert_versions_v1_is_still_read_and_an_unknown_one_is_refused_naming_both():
    v1 = (b'{"schema":"hoid.alert","version":1,"seq":0,"stamp":1,"kind":"adaptation",'
          b'"severity":"warning","text":"x"}')  # fmt: skip
    assert decode(v1, "hoid.alert")["text"] == "x"
    with pytest.raises(MessageError, match="version 3 not supported .this reader: 1, 2") as exc:
        decode(v1.replace(b'"version":1', b'"version":3'), "hoid.alert")
    assert exc.value.reason == "version"
    with pytest.raises(MessageError, match="version 2 not supported .this reader: 1"):
        decode(b'{"schema":"hoid.loop","version":2,"seq":0,"stamp":1,"t":0,"e":0,"u":0}')
    with pytest.raises(MessageError, match="hoid.alert.state must be a string"):
        decode(v1.replace(b'"text":"x"', b'"text":"x","state":3'), "hoid.alert")


def test_the_monitor_spec_carries_every_setting_and_refuses_a_bad_one():
    import dataclasses

    spec = monitor_factory(28, detectors=["CUSUM"], timeout=2.5, estimate_every=10)
    st = StationMonitor("s1", spec)
    assert (st.timeout, st.estimate_every, st.max_gap) == (2.5, 10, 500)
    assert StationMonitor("s2", spec, timeout=0.5).timeout == 0.5  # one station's change
    assert spec.timeout == 2.5  # the spec itself is a value: never changed
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.timeout = 3.0  # type: ignore[misc]
    for bad in (dict(timeout=0), dict(timeout=float("nan")), dict(estimate_every=1.5), dict(max_gap=True)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            monitor_factory(28, **bad)
    with pytest.raises(TypeError, match="timout"):
        monitor_factory(28, timout=1.0)
    with pytest.raises(ValueError, match="timeout"):  # a change is checked as well
        spec.with_(timeout=-1.0)
    with pytest.raises(ValueError, match="health_after"):
        StationMonitor("s3", spec, health_after=0)
