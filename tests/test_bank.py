"""The batched monitor (hoid_fsim.monitoring.bank, monitoring.station.StationBank) against the per-sample one:
the same payloads, with every kind of fault, give the same messages, bit for bit."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from busutil import gain_steps

from hoid_fsim.monitoring.bank import MonitorBank
from hoid_fsim.monitoring.station import StationBank, StationMonitor
from hoid_fsim.monitoring.stream import monitor_factory


def loop(seq, t, e, u, run="r1"):
    return json.dumps(
        {"schema": "hoid.loop", "version": 1, "seq": seq, "stamp": 1.0, "run": run, "t": t, "e": e, "u": u}
    ).encode()


def loops(seqs, ts, es, us, run="r1"):
    return json.dumps(
        {"schema": "hoid.loops", "version": 1, "seq": 0, "stamp": 1.0, "run": run,
         "seqs": seqs, "t": ts, "e": es, "u": us}
    ).encode()  # fmt: skip


def faulty_stream(n, seed, start=0):
    """Payloads of one station: a gain-step stream with NaN samples, short and long gaps,
    duplicates, out-of-order samples, garbage, a second run and batched messages."""
    rng = np.random.default_rng(seed)
    e, u = gain_steps(n, seed=seed)
    out, run, i = [], "r1", 0
    while i < n:
        t = round(start + i * 0.01, 10)
        r = rng.random()
        if i == n - 1500:  # a gap too long: the estimator restarts
            i += 600
            continue
        if r < 0.004:  # a short gap
            i += int(rng.integers(1, 40))
            continue
        if r < 0.008:
            out.append(loop(i, t, None, float(u[i]), run))  # NaN e (null)
        elif r < 0.010:
            out.append(b'{"schema": "hoid.loop", "version": 1, "seq": 1, "e": [')  # garbage
        elif r < 0.013 and i > 5:
            out.append(loop(i - 3, t, float(e[i]), float(u[i]), run))  # old or duplicate
        elif r < 0.03:  # several samples in one message, one of them NaN
            k = int(rng.integers(2, 12))
            idx = [j for j in range(i, min(i + k, n))]
            es = [None if rng.random() < 0.1 else float(e[j]) for j in idx]
            out.append(
                loops(idx, [round(start + j * 0.01, 10) for j in idx], es, [float(u[j]) for j in idx], run)
            )
            i += len(idx)
            continue
        else:
            out.append(loop(i, t, float(e[i]), float(u[i]), run))
        if i >= n // 2 and run == "r1":  # a new run from the same station
            run = "r2"
        i += 1
    return out


@pytest.mark.parametrize(
    "names,every,settings",
    [
        (("CUSUM", "MA-Kedot"), 1, ()),
        pytest.param(("GLR", "MA-Ke", "CUSUM"), 10, (), marks=pytest.mark.slow),
        pytest.param(("PCUSUM", "MA-Kedot"), 3, (), marks=pytest.mark.slow),
        pytest.param(("LOOP", "CUSUM"), 1, (), marks=pytest.mark.slow),
        # --set reaches the bank
        pytest.param(
            ("LOOP", "CUSUM"), 1, ("LOOP.h=6", "LOOP.L_min=4", "CUSUM.h=300"), marks=pytest.mark.slow
        ),
        (("LOOP-W", "CUSUM"), 1, ("LOOP-W.h=5",)),  # its null measured in the compiled call too
    ],
)
def test_batched_monitor_gives_the_per_sample_messages(names, every, settings):
    fac = monitor_factory(28, detectors=names, keep=False, settings=settings)
    streams = {f"s{k}": faulty_stream(12000, seed=k, start=100.0 * k) for k in range(3)}
    ref = {}
    for name, payloads in streams.items():
        st = StationMonitor(name, fac, estimate_every=every)
        ref[name] = [m for i, p in enumerate(payloads) for m in st.on_loop(p, now=i * 0.01)]
        ref[name + ":status"] = st.status()
    bank = StationBank(fac, estimate_every=every)
    got: dict = {name: [] for name in streams}
    rng = np.random.default_rng(0)
    pos = {name: 0 for name in streams}
    while any(pos[s] < len(streams[s]) for s in streams):  # ticks of random size, stations interleaved
        for name, payloads in streams.items():
            k = int(rng.integers(0, 30))
            for p in payloads[pos[name] : pos[name] + k]:
                for s, out in bank.feed(name, p, now=pos[name] * 0.01):
                    got[s] += out
                pos[name] += 1
        for s, out in bank.flush():
            got[s] += out
    for name in streams:
        assert got[name] == ref[name]  # every message, estimates and alerts interleaved, in order
        for topic in ("estimate", "alert"):
            a = [f for t, f in ref[name] if t == topic]
            b = [f for t, f in got[name] if t == topic]
            assert len(a) == len(b), (name, topic)
            assert a == b, (name, topic)
        kinds = {f["kind"] for t, f in ref[name] if t == "alert"}
        assert "adaptation" in kinds  # the comparison covered detections
        sa, sb = ref[name + ":status"], bank.stations[name].status()
        assert json.dumps(sa, sort_keys=True) == json.dumps(sb, sort_keys=True)  # NaN == NaN here
    assert sum(sa["rejected"].values()) > 0 and sa["restarts"] >= 1 and sa["runs"] == 2


@pytest.mark.parametrize(
    "names", [("LOOP-W", "CUSUM"), pytest.param(("LOOP", "GLR"), marks=pytest.mark.slow)]
)
def test_a_re_arming_detectors_later_detections_are_alerted_by_the_bank_too(names):
    """Each change of a clean stream (the gain x3 at 40 s, back at 80 s, x3 at 120 s) is one
    raised alert of a re-arming detector, in the bank as in the per-sample monitor: a run's
    second and later detections as well as its first."""
    fac = monitor_factory(28, detectors=names, keep=False)
    e, u = gain_steps(13000, seed=2)
    payloads = [loop(i, i * 0.01, float(e[i]), float(u[i])) for i in range(13000)]
    st = StationMonitor("s1", fac)
    ref = [m for p in payloads for m in st.on_loop(p, now=0.0)]
    bank = StationBank(fac)
    got: list = []
    rng = np.random.default_rng(1)
    i = 0
    while i < len(payloads):
        k = int(rng.integers(1, 40))
        for p in payloads[i : i + k]:
            bank.feed("s1", p, now=0.0)
        i += k
        got += [m for _, out in bank.flush() for m in out]

    def raised(ms):
        return [
            (f["detector"], f["n"], f["t_alarm"])
            for t, f in ms
            if t == "alert" and f.get("state") == "raised"
        ]

    rearming = names[0]
    assert len([r for r in raised(ref) if r[0] == rearming]) >= 3, raised(ref)
    assert raised(got) == raised(ref)
    assert [f for t, f in got if t == "alert"] == [f for t, f in ref if t == "alert"]


def test_slots_are_reused_and_grow():
    fac = monitor_factory(28, detectors=("CUSUM",), keep=False)
    bank = MonitorBank(fac, capacity=2)
    slots = [bank.open() for _ in range(5)]
    assert bank.cap >= 5 and len({s.k for s in slots}) == 5
    e, u = gain_steps(500, seed=1)
    for s in slots:
        for a, b in zip(e, u):
            s.push(0, float(a), float(b))
    blocks = bank.run()
    rows = [blocks[s.k].rows for s in slots]
    for r in rows[1:]:
        np.testing.assert_array_equal(r, rows[0])  # same data, same numbers in every slot
    bank.close(slots[2])
    again = bank.open()
    assert again.k == slots[2].k and again.i == 0  # a reused slot starts fresh
    for a, b in zip(e, u):
        again.push(0, float(a), float(b))
    np.testing.assert_array_equal(bank.run()[again.k].rows, rows[0])


def test_the_bank_refuses_what_it_cannot_batch():
    with pytest.raises(ValueError, match="fixed --nk"):
        MonitorBank(monitor_factory("auto", detectors=("CUSUM",)))
    with pytest.raises(ValueError, match="estimator iv"):
        MonitorBank(monitor_factory(28, detectors=("CUSUM",), estimator="iv"))


def test_a_batch_whose_version_is_not_an_integer_is_refused_by_both_paths():
    """``version: true`` (a bool is an int to Python): refused by the schema check, so by the
    bank's fast path too."""
    fac = monitor_factory(28, detectors=("CUSUM",), keep=False)
    good = [loops(list(range(i, i + 10)), [j * 0.01 for j in range(i, i + 10)], [0.1] * 10, [0.01] * 10)
            for i in range(0, 20, 10)]  # fmt: skip
    bad = good[1].replace(b'"version": 1', b'"version": true')
    assert bad != good[1]
    st, bank = StationMonitor("s", fac), StationBank(fac)
    for p in (good[0], bad):
        st.on_loop(p, 0.0)
        bank.feed("s", p, 0.0)
    bank.flush()
    a, b = st.status(), bank.stations["s"].status()
    assert a["accepted"] == b["accepted"] == 10
    assert a["rejected"] == b["rejected"] and sum(b["rejected"].values()) == 1


def test_a_malformed_batch_is_rejected_whole_and_a_null_sample_alone():
    st = StationMonitor("x", monitor_factory(28, detectors=("CUSUM",), keep=False))
    st.on_loop(loops([0, 1], [0.0], [0.1, 0.2], [0.0, 0.0]), 0.0)  # lengths differ
    st.on_loop(loops([0, "a"], [0.0, 0.01], [0.1, 0.2], [0.0, 0.0]), 0.0)
    st.on_loop(loops([0, 1], [0.0, 0.01], [0.1, "x"], [0.0, 0.0]), 0.0)
    assert st.rejected["field"] == 3 and st.accepted == 0
    st.on_loop(loops([0, 1, 2], [0.0, 0.01, 0.02], [0.1, None, 0.3], [0.0, 0.0, 0.1]), 0.0)
    assert st.accepted == 2 and st.rejected["nonfinite"] == 1 and st.monitor.i == 3


@pytest.mark.bus
@pytest.mark.slow
def test_batched_monitor_node_on_a_real_bus():
    """``hoid-fsim monitor --batch`` on a real hub: one station sends hoid.loop, another
    hoid.loops; each station's estimates are the per-sample monitor's."""
    import zenoh
    from busutil import Hub, Listener, node, status, stop

    from hoid_fsim.bus.session import open_session

    hub = Hub()
    mon = node(
        "monitor", "--connect", hub.endpoint, "--detect", "CUSUM,MA-Kedot", "--batch", "--estimate-every", "5"
    )
    lst = Listener(hub.endpoint, "hoid/*/estimate")
    s = open_session("client", connect=[hub.endpoint])
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end and not [
            r for r in s.liveliness().get("hoid/*/node/monitor", timeout=0.5) if r.ok
        ]:
            time.sleep(0.1)
        e, u = gain_steps(3000, seed=3)
        one = s.declare_publisher("hoid/one/loop", congestion_control=zenoh.CongestionControl.BLOCK)
        many = s.declare_publisher("hoid/many/loops", congestion_control=zenoh.CongestionControl.BLOCK)
        payloads = [loop(i, i * 0.01, float(e[i]), float(u[i])) for i in range(3000)]
        for i in range(0, 3000, 10):
            for p in payloads[i : i + 10]:
                one.put(p)
            idx = list(range(i, i + 10))
            many.put(
                loops(idx, [j * 0.01 for j in idx], [float(e[j]) for j in idx], [float(u[j]) for j in idx])
            )
            time.sleep(0.002)
        for st_name in ("one", "many"):
            assert lst.wait(lambda: (status(s, st_name) or {}).get("last_seq") == 2999, 30), st_name
        ref = StationMonitor(
            "ref", monitor_factory(28, detectors=("CUSUM", "MA-Kedot"), keep=False), estimate_every=5
        )
        want = [f for p in payloads for t, f in ref.on_loop(p, 0.0) if t == "estimate"]
        assert lst.wait(lambda: len(lst.messages("estimate")) >= 2 * len(want), 20)
        for st_name in ("one", "many"):
            got = [m for _, k, m in lst.items if k == f"hoid/{st_name}/estimate"]
            strip = [
                {k: v for k, v in m.items() if k not in ("schema", "version", "seq", "stamp", "run")}
                for m in got
            ]
            assert strip == json.loads(json.dumps(want)), st_name
    finally:
        lst.close()
        s.close()
        stop(mon)
        hub.stop()


def test_block_health_is_the_per_sample_health():
    """StationMonitor._health_block (runs of statuses in array steps) against _health sample by
    sample, on random status sequences cut into random blocks."""
    from hoid_fsim.ident.d2c import Status

    rng = np.random.default_rng(4)
    fac = monitor_factory(28, detectors=(), keep=False)
    for trial in range(200):
        n = int(rng.integers(50, 3000))
        p_bad = rng.choice([0.01, 0.2, 0.6, 0.97])
        codes = np.where(rng.random(n) < p_bad, rng.choice([1, 4, 6], n), rng.choice([0, 8], n))
        # long bad stretches too (health_after = 2 s = 200 samples)
        for _ in range(int(rng.integers(0, 3))):
            a = int(rng.integers(0, n))
            codes[a : a + int(rng.integers(50, 400))] = 4
        ts = [round(0.01 * i, 10) for i in range(n)]
        one, blk = StationMonitor("a", fac), StationMonitor("b", fac)
        want, got = [], []
        for c, t in zip(codes.tolist(), ts):
            one._health(want, Status(c), t)
        i = 0
        while i < n:
            k = int(rng.integers(1, 120))
            tagged: list = []
            blk._health_block(codes[i : i + k], ts[i : i + k], list(range(i, i + k)), tagged)
            got += [m for _, _, m in tagged]
            i += k
        assert want == got, trial
        assert (one.seen_ok, one.bad_since, one.health_alerted) == (
            blk.seen_ok,
            blk.bad_since,
            blk.health_alerted,
        )


def test_a_released_station_is_freed_by_reference_counting_alone():
    """The monitor node freezes what survives each tick (nodes.base.steady_gc): a reference
    cycle that outlives a tick is never collected. So a station's state, once released, must
    go with no help from the cycle collector."""
    import gc
    import weakref

    fac = monitor_factory(28, detectors=("LOOP-W", "CUSUM", "MA-Kedot"), keep=False)
    bank = StationBank(fac, estimate_every=10)
    e, u = gain_steps(5000, seed=3)
    gc.collect()
    gc.disable()
    try:
        for i in range(0, 5000, 10):  # long enough for alerts to be raised and settled
            seqs = list(range(i, i + 10))
            es, us = [float(x) for x in e[i : i + 10]], [float(x) for x in u[i : i + 10]]
            bank.feed("b0", loops(seqs, [j * 0.01 for j in seqs], es, us), 0.0)
            bank.flush()
        st = bank.stations["b0"]
        assert st.book.alerts  # the alert book was used
        refs = [weakref.ref(x) for x in (st, st.book, st.monitor)]
        del st
        bank.release("b0")
        assert [r() is None for r in refs] == [True] * 3
    finally:
        gc.enable()


def test_the_monitor_nodes_frozen_objects_are_collected_once_a_period():
    """nodes.base.freeze_survivors: a reference cycle frozen at a tick is not collected then,
    but is by the next full collection, once RECLAIM_S has passed."""
    import gc
    import weakref

    from hoid_fsim.nodes import base

    class Cycle:
        pass

    old = gc.get_threshold()
    try:
        base.steady_gc()
        c = Cycle()
        c.me = c
        w = weakref.ref(c)
        del c
        base.freeze_survivors(base._reclaimed + 1.0)
        gc.collect()
        assert w() is not None  # frozen: no collection sees it
        # a second past RECLAIM_S: (t + RECLAIM_S) - t can round below RECLAIM_S (1 % of clock values)
        base.freeze_survivors(base._reclaimed + base.RECLAIM_S + 1.0)
        assert w() is None
    finally:
        base._steady = False
        gc.unfreeze()
        gc.set_threshold(*old)
