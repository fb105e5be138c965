"""The bus with real zenoh sessions on 127.0.0.1: nodes as processes, bad input and faults."""

import json
import math
import signal
import subprocess
import time

import numpy as np
import pytest
from busutil import Hub, Listener, node, short_scenario, status, stop, under_signal_pressure

from hoid_fsim.bus.schema import encode, make
from hoid_fsim.bus.session import open_session
from hoid_fsim.detect.names import DEFAULT_NAMES
from hoid_fsim.experiment.single import run_scenario
from hoid_fsim.monitoring.stream import monitor_factory
from hoid_fsim.nodes.stack import run_stack
from hoid_fsim.recording import columns_from_log, read_log, read_recording
from hoid_fsim.task.scenario import load_scenario

pytestmark = pytest.mark.bus  # real zenoh sessions and node processes on 127.0.0.1


@pytest.mark.slow
@pytest.mark.parametrize("block", [1, 10])
def test_stack_reproduces_run_bit_for_bit(tmp_path, block):
    """``hoid-fsim stack`` (five processes, lockstep) == ``hoid-fsim run``, same seed; with
    ``--block 10`` the sim sends its samples ten at a time (``hoid.loops``) and the monitor, the
    recorder and its recording.csv read them to the same numbers."""
    summ = run_stack("tv12f-t5", tmp_path / "stack", seed=0, subject=1, block=block, log=lambda m: None)
    res = run_scenario(load_scenario("tv12f-t5"), subject=1, seed=0, monitor_factory=monitor_factory())
    got, _ = read_recording(tmp_path / "stack" / "recording.csv")
    for k, v in res.columns.items():
        np.testing.assert_array_equal(got[k], v, err_msg=k)
    assert summ["detections"] == res.summary["detections"]
    assert summ["alarms"] == res.summary["alarms"]
    assert set(summ["detections"]) == set(DEFAULT_NAMES)  # run and stack: the same detectors
    assert summ["detections"]["CUSUM"] is not None and summ["detections"]["PCUSUM"] is not None
    assert summ["monitor_status"]["missing"] == 0
    assert all(c == 0 for c in summ["exit_codes"].values()), summ["exit_codes"]
    # every message the nodes sent, and the monitor's status answer, meet the shipped schemas
    from test_schemas import assert_valid, recorded_messages

    seen = assert_valid([*recorded_messages(tmp_path / "stack" / "bus.jsonl"), summ["monitor_status"]])
    loop = "loop" if block == 1 else "loops"
    sent = {f"hoid.{k}" for k in ("stick", "display", loop, "estimate", "alert", "event", "status")}
    assert set(seen) >= sent, seen
    if block > 1:  # every sample in blocks of ten but the last: no per-sample message
        assert "hoid.loop" not in seen and seen["hoid.loops"] == -(-res.summary["n_samples"] // block)


@pytest.fixture
def hub():
    h = Hub()
    yield h
    h.stop()


def _put(pub, msg):
    pub.put(msg if isinstance(msg, bytes) else encode(msg))


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["per-sample", "batch"])
def test_monitor_survives_bad_input_and_counts_it(hub, mode):
    """Malformed, wrong schema / version, NaN, duplicates, out of order, a gap and a flood."""
    import zenoh

    batch = ["--batch"] if mode == "batch" else []
    mon = node("monitor", "--connect", hub.endpoint, "--detect", "CUSUM,MA-Kedot", *batch)
    s = open_session("client", connect=[hub.endpoint])
    lst = Listener(hub.endpoint, "hoid/fz/estimate")
    try:
        assert Listener.wait(lst, lambda: _alive(s, "monitor"), 20)
        pub = s.declare_publisher("hoid/fz/loop", congestion_control=zenoh.CongestionControl.BLOCK)
        rng = np.random.default_rng(1)
        e, u = rng.standard_normal(30000) * 0.5, rng.standard_normal(30000) * 0.05

        def sample(i, **kw):
            return make("hoid.loop", i, "run-fz", t=i * 0.01, e=float(e[i]), u=float(u[i]), **kw)

        for i in range(200):
            _put(pub, sample(i))
        bad = [
            b"\x00\x01garbage",
            b"{",
            b"[]",
            b'"str"',
            encode({**sample(200), "schema": "hoid.other"}),
            encode({**sample(200), "version": 7}),
            encode({**sample(200), "e": "text"}),
            json.dumps({**sample(200), "seq": -3}).encode(),
        ]
        for b in bad * 10:
            _put(pub, b)
        _put(pub, json.dumps({**sample(200), "e": math.nan}).encode())  # a NaN sample
        _put(pub, encode({**sample(201), "u": None}))  # null
        _put(pub, sample(150))  # duplicate (seen)
        for i in range(222, 300):  # 20 missing: 202..221
            _put(pub, sample(i))
        _put(pub, sample(210))  # out of order: one of the missing ones, too late
        t0 = time.monotonic()
        for i in range(300, 30000):  # a flood: 29 700 samples as fast as the bus takes them
            _put(pub, sample(i))
        t_flood = time.monotonic() - t0
        st = Listener.wait(
            lst, lambda: (lambda x: x if x and x["last_seq"] == 29999 else None)(status(s, "fz")), 60
        )
        assert st is not None, status(s, "fz")
        assert st["received"] == 200 + len(bad) * 10 + 2 + 2 + 78 + 29700
        r = st["rejected"]
        assert r["malformed"] == 40 and r["schema"] == 10 and r["version"] == 10 and r["field"] == 20
        assert r["nonfinite"] == 2 and r["duplicate"] == 1 and r["out_of_order"] == 1
        assert st["missing"] == 20 and st["accepted"] == 200 + 78 + 29700
        assert st["estimator"]["samples"] == 30000
        assert mon.poll() is None  # still running
        # the estimate of the last sample reaches a subscriber (a slow Python subscriber in a
        # flood may lag behind or lose some in between: that is the bus, not the monitor)
        assert lst.wait(lambda: any(m["sample"] == 29999 for _, m in lst.messages("estimate")), 20)
        print(f"flood: 29 700 samples published in {t_flood:.2f} s, all estimated")
    finally:
        lst.close()
        s.close()
        stop(mon)


def _alive(session, name, station=None):
    got = []
    for r in session.liveliness().get(f"hoid/{station or '*'}/node/{name}", timeout=1.0):
        if r.ok is not None:
            got.append(str(r.ok.key_expr))
    return got


def _start_run(hub, tmp_path, scenario="tv12f-t5", recorder=False):
    procs = {"monitor": node("monitor", "--connect", hub.endpoint)}
    if recorder:
        procs["recorder"] = node("recorder", "--connect", hub.endpoint, "--out", tmp_path / "rec")
    procs["pilot"] = node("pilot", scenario, "--connect", hub.endpoint)
    wait = "pilot,monitor" + (",recorder" if recorder else "")
    procs["sim"] = node(
        "sim",
        scenario,
        "--connect",
        hub.endpoint,
        "--engine",
        "native",
        "--wait-for",
        wait,
        "--wait-timeout",
        "60",
    )
    return procs


@pytest.mark.slow
@pytest.mark.parametrize("victim", ["sim", "pilot", "sim-frozen"])
def test_killing_sim_or_pilot_raises_stream_lost_within_1_5_s(hub, tmp_path, victim):
    """SIGKILL: the node's liveliness token goes at once. SIGSTOP (a hung sim, token still
    alive): the monitor's 1 s timeout; SIGCONT then brings a stream_resumed alert."""
    lst = Listener(hub.endpoint, "hoid/s1/**")
    procs = _start_run(hub, tmp_path)
    frozen = victim == "sim-frozen"
    try:
        assert lst.wait(lambda: len(lst.messages("estimate")) > 300, 60), "run did not start"
        t_kill = time.monotonic()
        procs[victim.split("-")[0]].send_signal(signal.SIGSTOP if frozen else signal.SIGKILL)
        got = lst.wait(lambda: lst.messages("alert", "stream_lost"), 5)
        assert got, "no stream_lost alert"
        lag = got[0][0] - t_kill
        print(f"{victim} -> stream_lost alert after {lag * 1e3:.0f} ms: {got[0][1]['text']}")
        assert 0 < lag < 1.5
        if frozen:
            assert lag > 0.9  # the timeout, not a spurious alert
            procs["sim"].send_signal(signal.SIGCONT)
            assert lst.wait(lambda: lst.messages("alert", "stream_resumed"), 5)
    finally:
        lst.close()
        stop(*procs.values())


@pytest.mark.slow
def test_monitor_restart_resumes_on_the_next_samples(hub, tmp_path):
    lst = Listener(hub.endpoint, "hoid/s1/**")
    procs = _start_run(hub, tmp_path)
    try:
        assert lst.wait(lambda: len(lst.messages("estimate")) > 300, 60)
        procs["monitor"].send_signal(signal.SIGKILL)
        procs["monitor"].wait()
        last_before = lst.messages("estimate")[-1][1]["sample"]
        n_before = len(lst.messages("estimate"))
        procs["monitor2"] = node("monitor", "--connect", hub.endpoint)
        assert lst.wait(lambda: len(lst.messages("estimate")) > n_before + 500, 30)
        new = [m for _, m in lst.messages("estimate")[n_before:]]
        assert new[0]["sample"] > last_before and new[0]["seq"] == 0  # a new monitor numbering
        samples = [m["sample"] for m in new]
        assert samples == list(range(samples[0], samples[0] + len(samples)))  # no hole after it
        ok = lst.wait(lambda: [m for _, m in lst.messages("estimate")[n_before:] if m["status"] == "OK"], 30)
        assert ok and ok[0]["sample"] > samples[0]  # estimating again, from its own warm-up
    finally:
        lst.close()
        stop(*procs.values())


@pytest.mark.slow
def test_recorder_sigkill_loses_at_most_half_a_second(hub, tmp_path):
    lst = Listener(hub.endpoint, "hoid/s1/loop")
    procs = _start_run(hub, tmp_path, recorder=True)
    try:
        assert lst.wait(lambda: len(lst.messages("loop")) > 2000, 60)
        t_kill = time.time()
        procs["recorder"].send_signal(signal.SIGKILL)
        procs["recorder"].wait()
        entries, bad = read_log(tmp_path / "rec" / "bus.jsonl")
        assert bad <= 1  # at most the line the kill cut
        have = {m["msg"]["seq"] for m in entries if m.get("key") == "hoid/s1/loop"}
        # every sample the listener had 0.5 s before the kill is in the file
        due = [m["seq"] for t, m in lst.messages("loop") if m["stamp"] < t_kill - 0.5]
        assert due and set(due) <= have
        lost = len(set(m["seq"] for _, m in lst.messages("loop") if m["stamp"] < t_kill) - have)
        cols = columns_from_log(entries)
        print(
            f"recorder SIGKILL: {lost} samples of the last instant not in the file; "
            f"{np.count_nonzero(np.isfinite(cols['e']))} samples readable"
        )
        assert np.count_nonzero(np.isfinite(cols["e"])) >= len(due)
    finally:
        lst.close()
        stop(*procs.values())


@pytest.mark.slow
def test_every_node_survives_a_hub_restart(hub, tmp_path):
    lst = Listener(hub.endpoint, "hoid/s1/**")
    procs = _start_run(hub, tmp_path, recorder=True)
    try:
        assert lst.wait(lambda: len(lst.messages("estimate")) > 500, 60)
        hub.kill()
        time.sleep(1.0)
        hub.start()
        n0 = len(lst.messages("estimate"))
        assert lst.wait(lambda: len(lst.messages("estimate")) > n0 + 500, 40), "no estimates after restart"
        out, _ = procs["sim"].communicate(timeout=120)
        stats = json.loads(out.strip().splitlines()[-1])
        assert procs["sim"].returncode == 0 and stats["reason"] == "complete", stats
        assert stats["resent"] >= 1  # the sim re-asked through the outage
        s = open_session("client", connect=[hub.endpoint])
        try:
            st = lst.wait(lambda: (lambda x: x if x and x["ended"] else None)(status(s)), 20)
        finally:
            s.close()
        assert st["last_seq"] == stats["samples"] - 1
        assert procs["pilot"].poll() is None and procs["monitor"].poll() is None
        assert procs["recorder"].poll() is None
        print(
            f"hub restart: sim re-sent {stats['resent']} displays; monitor missed "
            f"{st['missing']} samples in {st['gaps']} gap(s); run completed"
        )
    finally:
        lst.close()
        stop(*procs.values())
    entries, bad = read_log(tmp_path / "rec" / "bus.jsonl")
    seqs = sorted(m["msg"]["seq"] for m in entries if m.get("key") == "hoid/s1/loop")
    assert seqs[-1] == stats["samples"] - 1  # the recorder kept recording after the restart


@pytest.mark.realtime
@pytest.mark.slow
def test_realtime_stack_keeps_the_wall_clock(tmp_path):
    """--realtime: the sim ticks at 100 Hz on the wall clock, the stick is the latest answer."""
    sc = tmp_path / "short.toml"
    sc.write_text(short_scenario())
    t0 = time.monotonic()
    summ = run_stack(str(sc), tmp_path / "rt", engine="native", realtime=True, log=lambda m: None)
    wall = time.monotonic() - t0
    sim = summ["sim"]
    n = load_scenario(str(sc)).n_samples
    assert sim["reason"] == "complete" and sim["samples"] == n
    p = sim["period_ms"]
    print(
        f"realtime: {n} samples, tick period p50 {p['p50']:.3f} ms, p99 {p['p99']:.3f} ms, "
        f"max {p['max']:.2f} ms, {p['late']} late; sim wall {sim['wall_s']:.2f} s"
    )
    assert abs(p["p50"] - 10.0) < 0.5
    assert p["late"] < 0.05 * n
    assert sim["wall_s"] >= 0.99 * n * 0.01  # it did not run faster than the clock
    assert summ["monitor_status"]["accepted"] == n
    rec, _ = read_recording(tmp_path / "rt" / "recording.csv")
    assert np.all(np.isfinite(rec["u"])) and np.count_nonzero(rec["u"]) > 0.9 * n
    assert wall < 60


@pytest.mark.slow
def test_stack_stops_every_node_on_ctrl_c(tmp_path):
    from hoid_fsim.nodes.stack import free_port, wait_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = node("stack", "tv12f-t5", "--engine", "native", "--listen", ep, "--out", tmp_path / "s")
    try:
        assert wait_port("127.0.0.1", port, 30)
        time.sleep(6.0)  # the run is under way
        assert p.poll() is None
        p.send_signal(signal.SIGINT)
        p.wait(30)
    finally:
        stop(p)
    assert p.returncode == 130
    left = subprocess.run(["pgrep", "-f", ep], capture_output=True, text=True).stdout.split()
    assert left == [], f"nodes still running: {left}"
    assert not wait_port("127.0.0.1", port, 0.5)  # the hub is gone


def test_lockstep_sim_stops_while_signals_interrupt_its_wait(hub, tmp_path):
    """The lockstep sim waits for each stick with a timeout (then sends the display again). A
    stop request must end that wait even while signals keep interrupting it (the bridge hung on
    exactly this with ``queue.SimpleQueue``, see tests/test_bridge.py)."""
    from hoid_fsim.nodes.sim import SimNode

    sc = tmp_path / "short.toml"
    sc.write_text(short_scenario())
    s = open_session("client", connect=[hub.endpoint])
    sim = SimNode(s, "s1", load_scenario(str(sc)), engine="native", retry=0.01)
    try:
        n, rescued, msg = under_signal_pressure(
            lambda: sim._await_stick(0, lambda: None),
            sim.stop.set,
            lambda: sim._q.put({"ref": 0, "run": sim.run_id}),
        )
    finally:
        sim.close()
        s.close()
    assert n >= 50 and sim.stats.resent > 0  # it was waiting, and timing out, when stopped
    assert not rescued and msg is None, "the sim did not see the stop request"


def test_sigusr1_prints_a_nodes_stacks_and_it_carries_on(tmp_path):
    """``kill -USR1`` is how to ask a node that will not stop where it is stuck."""
    from hoid_fsim.nodes.stack import free_port, wait_port

    port = free_port()
    with open(tmp_path / "err", "w+") as log:
        p = node("hub", "--listen", f"tcp/127.0.0.1:{port}", log=log)
        try:
            assert wait_port("127.0.0.1", port, 30)
            p.send_signal(signal.SIGUSR1)
            time.sleep(1.0)
            assert p.poll() is None  # still serving
            p.terminate()
            assert p.wait(10) == 0
        finally:
            stop(p)
        log.seek(0)
        err = log.read()
    assert "most recent call first" in err and "cli.py" in err, err[-2000:]  # the main thread
